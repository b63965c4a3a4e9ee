"""Sweep files: parsing, validation and expansion into cases.

A sweep file (TOML) names a base scenario and the axes to vary::

    scenario = "case1_line.toml"     # relative to the sweep file
    variant = "proposed"             # optional: the variant of every case
    seed = 7                         # seeds the random axes
    samples = 1                      # random draws per grid point (Monte Carlo)
    no_worker_timeout = 60.0         # optional (default 60): seconds the Dask cluster may be
                                     # without a worker before the sweep gives up

    [set]                            # overrides applied to every case
    stop_time = 60.0

    [[axis]]                         # grid over the scenario's variants
    variant = ["proposed", "method_I"]

    [[axis]]                         # grid of absolute values
    parameter = "plant.dist_v_amp"
    values = [0.0, 1.0, 2.0]

    [[axis]]                         # factors on the nominal values, linked
    name = "mass_factor"
    parameters = ["plant.m11", "plant.m22", "plant.m33"]
    scale = "factor"
    values = [0.8, 1.0, 1.25]

    [[axis]]                         # seeded random sample
    parameter = "plant.y0"
    uniform = [-2.0, 2.0]            # or normal = [mean, std]

    [summary]                        # optional: what the summary plots show
    group = "variant"                # column that names the method
    amplitude = "plant.dist_v_amp"   # column of the disturbance amplitude (plotted first;
                                     # the other numeric grid axes follow, a panel each)
    metric = "rms_position_error"    # error metric plotted
    success_below = 0.25             # a case succeeds if ok and metric < this

Parameters are `"<instance>.<parameter>"` of the scenario's FMUs, or `step_size`,
`start_time`, `stop_time`, `t_settle` (the overrides of `orchestrator.runner.run_scenario`).
The sweep's cases run through `orchestrator.sweep`.
A `scale = "factor"` axis multiplies the nominal value: the scenario's own value, else
the FMU's start value; only that FMU's parameter changes, so a factor on a plant mass is
a plant-model mismatch (the controller keeps its nominal model).

Cases are the Cartesian product of the grid axes (first axis slowest) times `samples`
random draws. Draw s of every grid point uses the same generator,
numpy `default_rng([seed, s])`, so that grid points (e.g. methods) are compared on the
same random conditions (common random numbers). A case is keyed by a hash of its
variant and overrides: the key is what resume compares.

`no_worker_timeout` (s, default NO_WORKER_TIMEOUT = 60; the option `--no-worker-timeout` of
`usv-cosim sweep` overrides it) bounds every wait for a Dask worker. A worker process of the
local cluster must start within it (at the sweep's start, else an error before any case runs;
when its nanny restarts it, else it stays away). A cluster with no worker for that long (all
of them lost, or none ever joined the scheduler of `--scheduler`) ends the sweep: the cases
not yet ended are recorded as failed ("no Dask worker for 60 s: ..."), the finished ones are
kept, the table and summary written; `--retry-failed` runs them again.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.errors import UsvCosimError, require_file
from orchestrator.spec import checks, shipped

SIMULATION_KEYS = ("step_size", "start_time", "stop_time", "t_settle")
TOP_KEYS = {"scenario", "variant", "seed", "samples", "no_worker_timeout", "set", "axis", "summary"}
AXIS_KEYS = {"name", "variant", "parameter", "parameters", "scale", "values", "uniform", "normal"}
SUMMARY_KEYS = {"group", "amplitude", "metric", "success_below"}
DEFAULT_METRIC = "rms_position_error"
DEFAULT_SUCCESS_BELOW = 0.25
TABLE_COLUMNS = ("case", "key", "variant", "sample", "status", "error", "case_wall_time", "worker_pid")
MAX_CASES = 100_000  # cases of one sweep (at a few seconds a case on a few workers: days)
NO_WORKER_TIMEOUT = 60.0  # s a sweep waits for a Dask worker: a wide margin over a worker start (a few seconds)

Value = float | int | str | bool


class SweepError(UsvCosimError, ValueError):
    """A sweep file that cannot be run; the message names the problem and the fix."""


@dataclass(frozen=True)
class Axis:
    """One swept dimension.

    kind: "variant", "grid", "uniform" or "normal"; parameters: the overrides it sets
    (empty for a variant axis); values: grid values, or the two distribution numbers
    ([low, high] or [mean, std]); factor: values multiply the nominal values.
    """

    name: str
    kind: str
    parameters: tuple[str, ...]
    values: tuple[Value, ...]
    factor: bool = False

    @property
    def is_random(self) -> bool:
        return self.kind in ("uniform", "normal")


@dataclass(frozen=True)
class Summary:
    """What the summary plots show: column names of the result table and the metric."""

    group: str | None
    amplitude: str | None
    metric: str = DEFAULT_METRIC
    success_below: float = DEFAULT_SUCCESS_BELOW
    against: tuple[str, ...] = ()  # the columns the metric is plotted against: amplitude, then the numeric grid axes
    scattered: tuple[str, ...] = ()  # the random axes: the metric of every case against its drawn value


@dataclass(frozen=True)
class Case:
    """One co-simulation of the sweep.

    index: position in the sweep; variant: scenario variant (None: the scenario's
    default); overrides: run_scenario overrides; labels: axis name -> axis value (the
    factor for a factor axis), the columns of the result table; sample: random draw.
    """

    index: int
    variant: str | None
    overrides: dict[str, Value]
    labels: dict[str, Value]
    sample: int = 0

    @property
    def key(self) -> str:
        """16 hex digits of the SHA-256 of the variant and overrides (order-free)."""
        return case_key(self.variant, self.overrides)


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file. path: the sweep file; scenario: the base scenario file;
    no_worker_timeout: seconds the cluster may be without a worker (module docstring)."""

    path: Path
    scenario: Path
    variant: str | None
    seed: int
    samples: int
    fixed: dict[str, Value]
    axes: list[Axis]
    summary: Summary = field(default_factory=lambda: Summary(None, None))
    no_worker_timeout: float = NO_WORKER_TIMEOUT

    @property
    def parameters(self) -> list[str]:
        """Every parameter the sweep sets: fixed ones, then the axes' ones."""
        return list(self.fixed) + [p for a in self.axes for p in a.parameters]

    @property
    def columns(self) -> list[str]:
        """The table columns that describe a case: the axis names."""
        return [a.name for a in self.axes]


def case_key(variant: str | None, overrides: dict[str, Value]) -> str:
    """Hash of a case's parameters; floats enter with their full repr."""
    text = json.dumps({"variant": variant, "overrides": overrides}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; raise SweepError naming the problem and the fix."""
    path = shipped.find(path)
    require_file(path, f"sweep file {path}", "give the path of a .toml sweep file or the name of a shipped "
                 "sweep (`usv-cosim scenarios` lists them)", SweepError)
    return parse_sweep(checks.load_toml(path, str(path), SweepError), path)


def parse_sweep(data: dict, path: Path) -> Sweep:
    """Validate the TOML table of a sweep file read from `path` (for relative paths)."""
    where = str(path)
    checks.reject_unknown_keys(data, sorted(TOP_KEYS), where, SweepError)
    if "scenario" not in data:
        raise SweepError(f"{where}: missing 'scenario = \"<file>.toml\"' (the base scenario, relative to the sweep file)")
    scenario = (path.parent / _typed(data, "scenario", str, where)).resolve()
    require_file(scenario, f"{where}: scenario {scenario}", "give its path relative to the sweep file", SweepError)
    variant = _typed(data, "variant", str, where) if "variant" in data else None
    seed = checks.seed(data["seed"], SweepError, where) if "seed" in data else 0
    samples = _typed(data, "samples", int, where) if "samples" in data else 1
    if samples < 1:
        raise SweepError(f"{where}: samples = {samples}: give a positive number of random draws per grid point")
    no_worker_timeout = (check_no_worker_timeout(data["no_worker_timeout"], f"{where}: no_worker_timeout")
                         if "no_worker_timeout" in data else NO_WORKER_TIMEOUT)
    fixed = _typed(data, "set", dict, where) if "set" in data else {}
    for name, value in fixed.items():
        _check_parameter(name, f"{where} [set]")
        checks.scalar(value, f"{where} [set] {name}", SweepError)
    raw_axes = _typed(data, "axis", list, where) if "axis" in data else []
    axes = [_parse_axis(raw, f"{where} axis {i + 1}") for i, raw in enumerate(raw_axes)]
    if not axes:
        raise SweepError(f"{where}: no [[axis]] table: add at least one axis to sweep over")
    _check_distinct(fixed, axes, where)
    count = samples * math.prod(len(a.values) for a in axes if not a.is_random)
    if count > MAX_CASES:
        raise SweepError(f"{where}: the sweep has {count:,} cases (grid points x samples); the limit is "
                         f"{MAX_CASES:,}: use fewer axis values or samples, or split the sweep into several files")
    if samples > 1 and not any(a.is_random for a in axes):
        raise SweepError(f"{where}: samples = {samples} but no random axis: every draw would repeat the same case; "
                         "add a 'uniform' or 'normal' axis or set samples = 1")
    summary = _parse_summary(data.get("summary", {}), axes, where)
    return Sweep(path, scenario, variant, seed, samples, fixed, axes, summary, no_worker_timeout)


def check_no_worker_timeout(value: object, where: str) -> float:
    """`value` as seconds if it is a finite number > 0 (a sweep never waits forever for a worker);
    SweepError naming `where` otherwise."""
    if not checks.is_number(value) or not 0 < value < math.inf:
        raise SweepError(f"{where} = {value!r}: give the seconds a sweep waits for a Dask worker, a finite "
                         f"number > 0 (default {NO_WORKER_TIMEOUT:g})")
    return float(value)


def _parse_axis(raw: dict, where: str) -> Axis:
    if not isinstance(raw, dict):
        raise SweepError(f"{where}: an axis is a table ([[axis]]), got {raw!r}")
    checks.reject_unknown_keys(raw, sorted(AXIS_KEYS), where, SweepError)
    if "variant" in raw:
        extra = sorted(set(raw) - {"variant", "name"})
        if extra:
            raise SweepError(f"{where}: a variant axis takes only 'variant' (and 'name'), not {extra}")
        variants = _typed(raw, "variant", list, where)
        if not variants or not all(isinstance(v, str) for v in variants):
            raise SweepError(f"{where}: variant = {variants!r}: give a non-empty list of variant names")
        name = _typed(raw, "name", str, where) if "name" in raw else "variant"
        return Axis(name, "variant", (), tuple(variants))
    if ("parameter" in raw) == ("parameters" in raw):
        raise SweepError(f"{where}: give exactly one of 'parameter = \"fmu.param\"', 'parameters = [...]' or 'variant = [...]'")
    if "parameter" in raw:
        parameters = (_typed(raw, "parameter", str, where),)
    else:
        parameters = tuple(_typed(raw, "parameters", list, where))
        if not parameters:
            raise SweepError(f"{where}: parameters = []: name at least one parameter")
    for p in parameters:
        _check_parameter(p, where)
    scale = _typed(raw, "scale", str, where) if "scale" in raw else "absolute"
    if scale not in ("absolute", "factor"):
        raise SweepError(f"{where}: scale = {scale!r}: use \"absolute\" (the values are set) or \"factor\" (they multiply the nominal value)")
    factor = scale == "factor"
    kinds = [k for k in ("values", "uniform", "normal") if k in raw]
    if len(kinds) != 1:
        raise SweepError(f"{where}: give exactly one of 'values = [...]' (grid), 'uniform = [low, high]' or 'normal = [mean, std]'")
    kind = kinds[0]
    values = _typed(raw, kind, list, where)
    if kind == "values":
        if not values:
            raise SweepError(f"{where}: values = []: give at least one value")
        for v in values:
            checks.scalar(v, where, SweepError)
            if factor and not checks.is_number(v):
                raise SweepError(f"{where}: factor {v!r} is not a number")
        kind = "grid"
    else:
        if (len(values) != 2 or not all(checks.is_number(v) and math.isfinite(v) for v in values)
                or not math.isfinite(values[1] - values[0])):
            raise SweepError(f"{where}: {kind} = {values!r}: give two finite numbers (whose difference "
                             f"is finite too, below {sys.float_info.max:.3g})")
        if kind == "uniform" and not values[0] < values[1]:
            raise SweepError(f"{where}: uniform = {values!r}: low must be below high")
        if kind == "normal" and not values[1] > 0:
            raise SweepError(f"{where}: normal = {values!r}: the standard deviation must be positive")
        values = [float(v) for v in values]
    default_name = parameters[0] + (" factor" if factor else "") if len(parameters) == 1 else None
    if "name" in raw:
        name = _typed(raw, "name", str, where)
    elif default_name is None:
        raise SweepError(f"{where}: an axis over several parameters needs a 'name' for its table column")
    else:
        name = default_name
    return Axis(name, kind, parameters, tuple(values), factor)


def _parse_summary(raw: dict, axes: list[Axis], where: str) -> Summary:
    if not isinstance(raw, dict):
        raise SweepError(f"{where}: [summary] must be a table")
    checks.reject_unknown_keys(raw, sorted(SUMMARY_KEYS), f"{where} [summary]", SweepError)
    names = [a.name for a in axes]
    group = raw.get("group")
    if group is None:
        group = next((a.name for a in axes if a.kind == "variant"), None) or next(
            (a.name for a in axes if "controller.method" in a.parameters), None)
    amplitude = raw.get("amplitude")
    if amplitude is None:
        amplitude = next((a.name for a in axes if a.name != group and any("_amp" in p for p in a.parameters)), None)
    for key, column in (("group", group), ("amplitude", amplitude)):
        if column is not None and column not in names:
            raise SweepError(f"{where} [summary]: {key} = {column!r} is not an axis name; axis names: {names}")
    metric = raw.get("metric", DEFAULT_METRIC)
    success = raw.get("success_below", DEFAULT_SUCCESS_BELOW)
    if not isinstance(metric, str):
        raise SweepError(f"{where} [summary]: metric must be the name of a metric (a string)")
    if not checks.is_number(success):
        raise SweepError(f"{where} [summary]: success_below must be a number")
    grid = [a.name for a in axes if a.kind == "grid" and a.name not in (group, amplitude) and len(a.values) > 1
            and all(checks.is_number(v) for v in a.values)]
    random = tuple(a.name for a in axes if a.is_random and a.name != group)
    against = tuple([amplitude] if amplitude and amplitude not in random else []) + tuple(grid)
    return Summary(group, amplitude, metric, float(success), against, random)


def expand(sweep: Sweep, nominal: Callable[[str, str | None], float]) -> list[Case]:
    """The cases of a sweep, in order.

    nominal(parameter, variant) gives the nominal value a factor multiplies (called only
    for factor axes). Raises SweepError if two cases have the same parameters.
    """
    grid_axes = [a for a in sweep.axes if not a.is_random]
    random_axes = [a for a in sweep.axes if a.is_random]
    cases: list[Case] = []
    seen: dict[str, int] = {}
    for point in itertools.product(*(a.values for a in grid_axes)):
        for s in range(sweep.samples):
            rng = np.random.default_rng([sweep.seed, s])
            draws = [_draw(a, rng) for a in random_axes]
            variant = sweep.variant
            overrides = dict(sweep.fixed)
            labels: dict[str, Value] = {}
            for axis, value in zip(grid_axes + random_axes, list(point) + draws):
                labels[axis.name] = value
                if axis.kind == "variant":
                    variant = value
            for axis in grid_axes + random_axes:
                for p in axis.parameters:
                    value = labels[axis.name]
                    overrides[p] = float(value * nominal(p, variant)) if axis.factor else value
            case = Case(len(cases), variant, overrides, {a.name: labels[a.name] for a in sweep.axes}, s)
            if case.key in seen:
                raise SweepError(f"{sweep.path}: cases {seen[case.key]} and {case.index} have the same parameters "
                                 f"({variant}, {overrides}): remove the repeated axis value")
            seen[case.key] = case.index
            cases.append(case)
    return cases


def _draw(axis: Axis, rng: np.random.Generator) -> float:
    a, b = axis.values
    return float(rng.uniform(a, b) if axis.kind == "uniform" else rng.normal(a, b))


def _check_distinct(fixed: dict, axes: list[Axis], where: str) -> None:
    owner: dict[str, str] = {p: "[set]" for p in fixed}
    names: set[str] = set()
    for axis in axes:
        if axis.name in TABLE_COLUMNS and not (axis.name == "variant" and axis.kind == "variant"):
            raise SweepError(f"{where}: an axis is named {axis.name!r}, a column the result table fills itself "
                             f"({', '.join(TABLE_COLUMNS)}): give the axis another 'name'")
        if axis.name in names:
            raise SweepError(f"{where}: two axes are named {axis.name!r}: give each a distinct 'name'")
        names.add(axis.name)
        for p in axis.parameters:
            if p in owner:
                raise SweepError(f"{where}: {p} is set by both {owner[p]} and axis {axis.name!r}: set it in one place")
            owner[p] = f"axis {axis.name!r}"
    if sum(a.kind == "variant" for a in axes) > 1:
        raise SweepError(f"{where}: more than one variant axis: a case has one variant")


def _check_parameter(name: object, where: str) -> None:
    if not isinstance(name, str) or not (name in SIMULATION_KEYS or _is_instance_parameter(name)):
        raise SweepError(f"{where}: {name!r} is not a parameter: use \"<instance>.<parameter>\" "
                         f"(e.g. \"plant.m11\") or one of {list(SIMULATION_KEYS)}")


def _is_instance_parameter(name: str) -> bool:
    instance, dot, parameter = name.partition(".")
    return bool(instance and dot and parameter)


def _typed(table: dict, key: str, kind: type, where: str):
    value = table[key]
    if kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise SweepError(f"{where}: '{key}' must be a {kind.__name__}, got {value!r}")
    return value
