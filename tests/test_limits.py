"""The Python and the C controller refuse the same parameter values (a differential test).

The fields are every numeric (Real, Integer) parameter of the controller's declaration
(fmus/models/usv_controller.py) that is a ControllerConfig or VesselParams field. The values per field come from its start value and the table's constants
(`controller_table.library_constants()`: the limits both languages read): the start, zero,
negative, NaN, +-inf, and at, just inside and just beyond each limit. Each set of parameters
is given to the Python controller (a ControllerConfig of the "proposed" preset with the value
overridden, as the Python FMU's `_make_config` builds it, and a TrackingController, as the FMU
creates at initialisation) and to the C core (`usvc_create` through ctypes,
fmus/build/controller_core.py): both accept it, or both refuse it with the same message naming
the field (the single-field limits are the metadata of the fields, controller/limits.py, and
the C validator is generated from it). A value the checks admit may still be refused by the terminal-cost design
(weights far apart leave no kappa in eq. 21's window): both languages then give the same
message, which names kappa, the value to change.
"""
import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from controller import tracking
from controller import trajectory as tr
from controller.tracking import ControllerConfig, TrackingController, preset
from controller.vessel import VesselParams
from fmus.build import controller_table
from fmus.build import controller_core as nc
from fmus.models import usv_controller as declaration

CHI0 = (-1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
INT_MAX = 2**31 - 1
VESSEL_FIELDS = {f.name for f in dataclasses.fields(VesselParams)}
CONFIG_FIELDS = {f.name for f in dataclasses.fields(ControllerConfig)}
LIMITS = controller_table.library_constants()
DEFAULTS = ControllerConfig()
WINDOW = re.compile(r"kappa = \S+: eq\. 21 has no positive-definite solution")  # terminal.py's and terminal.c's


def _field(variable) -> tuple[str, int | None]:
    """(ControllerConfig field, tuple index or None) of a parameter of the table ("params" for the vessel's)."""
    base, _, index = variable.member.partition("[")
    return ("params" if base in VESSEL_FIELDS else base), (int(index[:-1]) if index else None)


TABLE = controller_table.variables()
NUMERIC = [v for v in TABLE
           if v.causality == "parameter" and v.type in ("Real", "Integer")
           and (v.member in VESSEL_FIELDS or _field(v)[0] in CONFIG_FIELDS)]


def _edges(limit: float, integer: bool) -> list:
    """At `limit`, one step (an integer, the next double) below and above it."""
    if integer:
        return [int(limit) - 1, int(limit), int(limit) + 1]
    return [math.nextafter(limit, -math.inf), limit, math.nextafter(limit, math.inf)]


def _limits(variable) -> list[float]:
    """The limits the table's constants (and the other fields' defaults) put on this parameter."""
    field, index = _field(variable)
    d = DEFAULTS
    if field == "Np":
        return [tracking.MAX_HORIZON, d.Nc]
    if field == "Nc":
        return [d.Np]
    if field == "osqp_max_iter":
        return [tracking.MAX_OSQP_ITERATIONS]
    if field == "osqp_eps":
        return [tracking.MIN_OSQP_EPS]
    if field == "speed_floor":
        return [LIMITS["USVC_MAX_REFERENCE_SPEED"]]
    if field in ("measurement_delay", "actuation_delay"):
        return [LIMITS["USVC_MAX_DELAY_SAMPLES"] * d.sample_time]
    if field in ("Q", "R"):  # the span of all weights
        others = list(d.Q + d.R)
        others.pop(index if field == "Q" else 6 + index)
        ratio = LIMITS["USVC_MAX_WEIGHT_RATIO"]
        return [ratio * min(others), max(others) / ratio]
    if field == "kappa":  # 1e300: kappa**2 overflowed in Python (an OverflowError, not the window's message)
        return [1.0, 1e300]
    if field == "sample_time":  # the wave model's frequencies below pi / (2 sample_time)
        return [math.pi / (2.0 * d.wave_frequency_max)]
    if field == "wave_frequency":
        return [d.wave_frequency_min, d.wave_frequency_max]
    if field == "wave_frequency_min":
        return [d.wave_frequency]
    if field == "wave_frequency_max":
        return [d.wave_frequency, math.pi / (2.0 * d.sample_time)]
    return []


def cases(variable) -> list:
    """The values one parameter is given: generic ones for its type, and the edges of its limits."""
    integer = variable.type == "Integer"
    start = variable.start
    if integer:
        values = [start, 0, 1, -1, INT_MAX]
    else:
        values = [start, 0.0, -abs(start) if start else -1.0, math.nan, math.inf, -math.inf]
    for limit in _limits(variable):
        values += _edges(limit, integer)
    return list(dict.fromkeys(values))  # NaN stays once: dict keys compare by identity first


def _python(name: str, value) -> str | None:
    """None if the Python controller accepts `name` = value, else its message."""
    v = next(v for v in NUMERIC if v.name == name)
    field, index = _field(v)
    try:
        if field == "params":
            override = {"params": VesselParams(**{**dataclasses.asdict(DEFAULTS.params), name: value})}
        elif index is None:
            override = {field: value}
        else:
            entries = list(getattr(DEFAULTS, field))
            entries[index] = value
            override = {field: tuple(entries)}
        TrackingController(tr.sine(0.5, 10.0, 0.1, 2.0), preset("proposed", **override), np.array(CHI0))
    except ValueError as exc:
        return str(exc)
    return None


def _native(core, name: str, value) -> str | None:
    """None if the C controller accepts `name` = value, else its message."""
    try:
        core.controller({**SINE, name: value}, CHI0).close()
    except nc.CoreError as exc:
        return str(exc)
    return None


def _names(message: str, variable) -> bool:
    """The message names the parameter's field (m11, Q for Q_x, Np, ...)."""
    field, _ = _field(variable)
    word = variable.name if field == "params" else field
    return re.search(rf"\b{re.escape(word)}\b", message) is not None


def test_every_shared_constant_is_generated_and_has_no_copy_in_the_c_sources():
    header = controller_table.c_files()["usvc_parameters.h"]
    python_names = {**{c: name for c, (_, name) in declaration.LIBRARY_CONSTANTS.items()},
                    **{c: c[len("USVC_"):] for c in declaration.FMU_CONSTANTS}}
    assert set(LIMITS) == set(python_names)
    for c_name, value in LIMITS.items():
        assert f"#define {c_name} {controller_table._c_number(value)}\n" in header
    sources = Path(nc.MODEL_DIR).glob("*.[ch]")
    copies = [f"{path.name}: {line.strip()}" for path in sources for line in path.read_text().splitlines()
              if (m := re.match(r"\s*#define\s+(\w+)\s+[-+.\d]", line))
              and m.group(1) in {*LIMITS, *python_names.values(), *(c[len("USVC_"):] for c in LIMITS)}]
    print(f"{len(LIMITS)} constants generated into usvc_parameters.h")
    assert not copies, "constants defined again in the C sources (use the generated USVC_ name):\n" + "\n".join(copies)


@pytest.mark.parametrize("override, message", [
    ({"sample_time": "0.1"}, "sample_time = '0.1' is not a number: must be a finite number > 0"),
    ({"Np": 10.5}, r"Np = 10.5: must be an integer in \[1, 200\]"),
    ({"Np": True}, "Np = True is not a number: must be an integer"),
    ({"R": (1.0,)}, "R = \\(1.0,\\): must hold 2 numbers, one per entry of u, r"),
    ({"Q": ("a",) * 6}, "Q = .*: must hold 6 numbers"),
    ({"reference_model": "flat"}, "reference_model = 'flat' is unknown; use one of paper, sway_consistent"),
])
def test_the_check_loop_refuses_what_no_fmu_can_give_naming_the_field(override, message):
    """A wrong type or length, a non-integral integer: only a Python caller can give them."""
    with pytest.raises(ValueError, match=message):
        ControllerConfig(**override)


def test_the_check_loop_normalises_what_it_accepts():
    config = ControllerConfig(Np=12.0, Nc=np.int64(5), R=np.array([2.0, 3.0]))
    assert (type(config.Np), type(config.Nc), config.R) == (int, int, (2.0, 3.0))


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    return nc.Core(nc.ensure_shared_library(tmp_path_factory.getbasetemp().parent / "native-core"))


def test_the_cases_cover_every_numeric_field():
    fields = {_field(v)[0] for v in NUMERIC}
    numeric = {name for name in CONFIG_FIELDS - {"params"}
               if isinstance(value := getattr(DEFAULTS, name), (int, float, tuple)) and not isinstance(value, bool)}
    assert fields == numeric | {"params"}
    counts = [len(cases(v)) for v in NUMERIC]
    print(f"{len(NUMERIC)} parameters ({len(fields)} ControllerConfig fields) x {min(counts)}..{max(counts)} cases = "
          f"{sum(counts)} values")
    assert min(counts) >= 5 and sum(counts) >= 7 * len(NUMERIC)


@pytest.mark.parametrize("variable", NUMERIC, ids=[v.name for v in NUMERIC])
def test_python_and_c_accept_and_refuse_the_same_values_naming_the_field(core, variable):
    accepted = refused = identical = window = 0
    disagreements = []
    for value in cases(variable):
        python, native = _python(variable.name, value), _native(core, variable.name, value)
        if (python is None) != (native is None):
            disagreements.append(f"{variable.name} = {value!r}: Python {python or 'accepts'}; C {native or 'accepts'}")
        elif python is None:
            accepted += 1
        else:
            refused += 1
            identical += python == native
            if python != native:
                disagreements.append(f"{variable.name} = {value!r}: Python says {python!r}; C says {native!r}")
            if python == native and WINDOW.match(python):
                window += 1
                continue
            for side, message in (("Python", python), ("C", native)):
                if not _names(message, variable):
                    disagreements.append(f"{variable.name} = {value!r}: the {side} message does not name it: {message}")
    print(f"{variable.name}: {accepted} accepted by both, {refused} refused by both ({identical} with the same "
          f"message, {window} of them by eq. 21's kappa window)")
    assert not disagreements, "\n".join(disagreements)
    assert accepted >= 1 and refused >= 1  # the cases reach both sides of the field's limits


# -- the two controller FMUs on random parameter sets ------------------------------------------
SETS = 300  # random parameter sets, each of 1 to 4 parameters
KINDS = ("in", "in", "edge", "out", "nonfinite", "type")  # how a value is drawn (in range twice as often)
SKIPPED = {"trajectory_file"}  # a file name: tests/test_native_controller.py's waypoint tests


@pytest.fixture(scope="module")
def both_fmus():
    from fmpy import extract

    from fmus.build.python import ensure_built as ensure_python
    from fmus.build.native import ensure_built as ensure_native
    build = Path(__file__).resolve().parents[1] / "build" / "fmus"
    python = ensure_python(build, ["USVController"])["USVController"]
    native = ensure_native(build / "native", ["USVController"])["USVController", 2]
    return [(path, extract(str(path))) for path in (python, native)]


def _draw(rng, v) -> tuple[str, str, object]:
    """(FMI type of the call, kind, value) for the parameter `v` of the declaration."""
    kind = KINDS[rng.integers(len(KINDS))]
    if v.type == "String":  # a choice's companion
        names = [n for n in next(w.items for w in TABLE if w.name == v.name[:-len("_name")]) if n != "waypoints"]
        return "String", kind, ("" if kind == "edge" else "no_such_item" if kind in ("out", "type")
                                else names[rng.integers(len(names))])
    if v.type == "Boolean":
        return ("Integer", kind, 5) if kind == "type" else ("Boolean", kind, bool(rng.integers(2)))
    if v.type == "Enumeration":
        n = len(v.items)
        if v.name == "trajectory_kind":  # waypoints needs a file
            n = 2
        value = {"in": int(rng.integers(1, n + 1)), "edge": int(rng.choice([1, n]))}.get(kind, int(rng.choice([0, n + 1])))
        return "Integer", kind, value
    meta = v.limits
    low, high = meta["low"], meta["high"]
    if v.type == "Integer":
        low = 0 if low is None else low
        if kind == "type":
            return "Real", kind, 3.5
        if kind == "in":
            return "Integer", kind, int(rng.integers(low, (high if high is not None else low + 30) + 1))
        if kind == "edge":
            return "Integer", kind, int(low if high is None or rng.integers(2) else high)
        return "Integer", kind, int(low - 1 if high is None or rng.integers(2) else high + 1)
    if kind == "type":
        return "Integer", kind, 1
    if kind == "nonfinite":
        return "Real", kind, float(rng.choice([math.nan, math.inf, -math.inf]))
    bounds = [b for b in (low, high) if b is not None]
    if kind == "edge" and bounds:
        return "Real", kind, float(rng.choice(bounds))
    if kind == "out" and bounds:
        edge = bounds[rng.integers(len(bounds))]
        return "Real", kind, math.nextafter(edge, -math.inf if edge == low else math.inf)
    start = v.start if v.start else 1.0
    if low is not None and high is not None:
        return "Real", "in", float(rng.uniform(low, high))
    value = start * float(rng.uniform(0.3, 3.0))  # around the start, on its side of the bound
    return "Real", "in", value


def _first_error(fmu, sets) -> str | None:
    """The first ERROR an instance of `fmu` logs for the parameter `sets` ((FMI type, name, value))
    and its initialisation, or None if it logs none."""
    from fmpy.fmi1 import FMICallException

    from orchestrator.fmi import Instance
    path, unzipped = fmu
    c = Instance(path, "c", unzipped)
    try:
        c.slave.setupExperiment(startTime=0.0)
        c.slave.enterInitializationMode()
        for call, name, value in sets:
            try:
                getattr(c.slave, f"set{call}")([c.variables[name].valueReference], [value])
            except FMICallException:
                pass  # the Error is logged
        try:
            c.slave.exitInitializationMode()
        except FMICallException:
            pass
        return next((m for s, m in c.messages if s == "ERROR"), None)
    finally:
        c.close()


def _named(message: str, sets) -> set[str]:
    """The parameters of `sets` that `message` names (a tuple entry by its field, Q for Q_y)."""
    fields = {v.name: v.field for v in TABLE}
    return {name for _, name, _ in sets
            if re.search(rf"\b({re.escape(name)}|{re.escape(fields[name] or name)})\b", message)}


def test_both_controller_fmus_accept_and_refuse_the_same_random_parameter_sets_naming_the_same_one(both_fmus):
    """Seeded random sets of a few parameters, each value in range, at an edge, just out of range,
    not finite or given with the call of another type: both FMUs log an Error, or neither; both
    name the same parameter, and a refusal at initialisation has the same text in both."""
    rng = np.random.default_rng(23)
    pool = [v for v in TABLE if v.causality == "parameter" and v.name not in SKIPPED]
    accepted = refused = window = 0
    problems = []
    for _ in range(SETS):
        chosen = rng.choice(len(pool), size=int(rng.integers(1, 5)), replace=False)
        sets = [(call, pool[i].name, value) for i in chosen for call, _, value in [_draw(rng, pool[i])]]
        python, native = (_first_error(fmu, sets) for fmu in both_fmus)
        if (python is None) != (native is None):
            problems.append(f"{sets}: Python {python or 'accepts'}; C {native or 'accepts'}")
            continue
        if python is None:
            accepted += 1
            continue
        refused += 1
        in_window = bool(WINDOW.search(python) and WINDOW.search(native))  # names kappa, the value to change
        window += in_window
        if not in_window and (not _named(python, sets) or _named(python, sets) != _named(native, sets)):
            problems.append(f"{sets}: Python names {_named(python, sets)} ({python}); C names "
                            f"{_named(native, sets)} ({native})")
        at_init = [m.split("invalid parameter: ", 1)[1].split("; every fmi2DoStep")[0]
                   for m in (python, native) if "invalid parameter: " in m]
        if len(at_init) == 2 and at_init[0] != at_init[1]:
            problems.append(f"{sets}: Python says {at_init[0]!r}; C says {at_init[1]!r}")
    print(f"{SETS} random parameter sets: {accepted} accepted by both, {refused} refused by both ({window} of them "
          "by eq. 21's kappa window)")
    assert not problems, f"{len(problems)} disagreements:\n" + "\n".join(problems[:20])
    assert accepted >= SETS // 10 and refused >= SETS // 10  # both sides of the limits are reached


@pytest.mark.parametrize("field, value, words", [
    ("Q", "123456", "Q = '123456': must hold 6 numbers"),  # a string is no tuple of numbers
    ("Q", (True,) * 6, "Q = (True, True, True, True, True, True): must hold 6 numbers"),
    ("Np", 10 ** 400, "Np = 1000"),  # an int beyond a float's range: the refusal, not an OverflowError
    ("kappa", True, "kappa = True is not a number"),
])
def test_a_library_callers_wrong_value_is_a_value_error_naming_the_field(field, value, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        ControllerConfig(**{field: value})
