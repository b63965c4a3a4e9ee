"""Scenario files: TOML (tomllib) describing FMUs, parameters, connections, experiment, variants.

Format (see scenarios/case1_line.toml)::

    name = "case1_line"
    description = "..."
    default_variant = "proposed"          # optional: applied when no variant is asked for

    [experiment]                          # times in s
    start_time = 0.0
    stop_time = 100.0
    step_size = 0.1                       # communication step h
    t_settle = 20.0                       # metrics window [t_settle, end]; before stop_time (default
                                          # 20 s, or start_time if the run ends by then)
    algorithm = "gauss_seidel"            # or "jacobi" (docs/design.md, "One communication step")

    [[fmus]]                              # Gauss-Seidel order: the order of this list
    name = "controller"                   # instance name (prefix of the recorded columns)
    fmu = "USVController"                 # built-in name or path (relative to this file)
    role = "controller"                   # optional; defaults to the name if it is
                                          # "plant" or "controller"
    [fmus.parameters]
    method = "proposed"

    [[fmus]]                              # a remote unit, reached by DCP over UDP (docs/hil.md)
    name = "controller"                   # instead of `fmu`:
    remote = "dcp://127.0.0.1:8151"       # the DCP slave's control address
    slave_description = "target.xml"      # its slave description (relative to this file)
    send_lead = 0.025                     # optional, s (a quarter step): inputs sent this long before its tick
    answer_timeout = 0.025                # optional, s (a quarter step): its outputs awaited this long after it
    probe_interval = 1                    # optional: steps between round-trip probes (0: none)

    [[fmus]]
    name = "plant"
    fmu = "USVPlant"                      # or "native/fmi2/USVPlant", "native/fmi3/USVPlant"
    interface = "model_exchange"          # optional: "co_simulation" (the default when the
                                          # FMU has it) or "model_exchange"
    relative_tolerance = 1e-6             # optional: CVode's for model exchange; passed to
                                          # the FMU either way
    [fmus.parameters]
    x0 = -1.0
    [fmus.mapping]                        # optional: contract name = this FMU's name
    x = "north"

    [variants.method_I]                   # named overrides: instance.parameter = value
    controller.method = "method_I"        # or experiment.stop_time = ...

    [variants.native_me]                  # instance.fmu/.interface/.relative_tolerance
    plant.fmu = "native/fmi3/USVPlant"    # override those keys of the [[fmus]] entry
    plant.interface = "model_exchange"

An optional top-level array `connections = [{from = "plant.x", to = "controller.x"}, ...]`
(written before the first table) replaces the contract's default connections.

`system = "case1.ssp"` (a path relative to the file) in place of `[[fmus]]` and
`connections` takes the FMUs, their parameters, the connections and the experiment from
an SSP archive (orchestrator/ssp/reader.py); the file's `[experiment]` values replace the
SSP's, and it may add variants, `name` (default: the SSP's) and the HIL tables.
`load_scenario("x.ssp")` reads an SSP archive alone so.

Without `connections`, the contract (docs/interface.md, "Default connections") connects
the `plant` role's x, y, psi, u, v, r to the `controller` role's inputs of the same names
and tau_u, tau_r back, each name passed through the instance's `mapping`. The top-level
`links`, `events`, `realtime` and `seed` (hardware-in-the-loop features, formats in
orchestrator/spec/hil.py) are parsed into `Scenario.hil`. Everything that needs no FMU is
checked here, when the file loads; the checks against the FMUs: `orchestrator.bind`.
The specs are frozen: `with_variant`, `with_overrides` and `with_fmu` return new ones.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import contract
from contract import CONTROLLER_TO_PLANT, PLANT_TO_CONTROLLER, ROLES
from orchestrator.errors import ScenarioError, require_file
from orchestrator.fmi.files import INTERFACES
from orchestrator.spec import checks, shipped
from orchestrator.ssp import reader as ssp
from orchestrator.spec.hil import HILSpec, check_link_delays, on_grid, parse_hil

RESERVED_KEYS = ("links", "events", "realtime", "seed")
MAX_STEPS = 10_000_000  # communication steps a run may take (at 1 ms of wall time a step, ~3 h)
TIME_KEYS = ("start_time", "stop_time", "step_size", "t_settle")  # s
EXPERIMENT_KEYS = TIME_KEYS + ("algorithm",)
ALGORITHMS = ("gauss_seidel", "jacobi")
_TOP_KEYS = ("name", "description", "default_variant", "experiment", "fmus", "connections",
             "variants", "system") + RESERVED_KEYS
RELATIVE_TOLERANCE_RANGE = (1e-12, 0.1)
FMU_OVERRIDE_KEYS = ("fmu", "interface", "relative_tolerance", "slave_description", "remote")  # <instance>.<key> overrides these
_FMU_KEYS = ("name", "fmu", "role", "parameters", "mapping", "interface", "relative_tolerance")
REMOTE_KEYS = ("remote", "slave_description", "send_lead", "answer_timeout", "probe_interval")  # a remote entry's, not `fmu`'s
_REMOTE_ADDRESS = re.compile(r"^dcp://(\d{1,3}(?:\.\d{1,3}){3}):(\d{1,5})$")
Value = checks.Value


@dataclass(frozen=True)
class Connection:
    """One value passed each step from source.source_variable to target.target_variable."""

    source: str
    source_variable: str
    target: str
    target_variable: str

    def __str__(self) -> str:
        return f"{self.source}.{self.source_variable} -> {self.target_input}"

    @property
    def target_input(self) -> str:
        """"instance.variable" of the input this connection feeds (unique: an input has one source)."""
        return f"{self.target}.{self.target_variable}"


@dataclass(frozen=True)
class FMUSpec:
    """One FMU instance of a scenario: instance name, FMU reference, role, parameters,
    mapping, the FMU's interface to use (one of INTERFACES; None: co-simulation if the FMU
    has it, else model exchange) and the relative tolerance of its integration (None: the
    default of orchestrator.fmi). A remote unit (a DCP slave, orchestrator/dcp/) has `remote`
    (host, UDP port), its `slave_description` path, the timing of its exchange (send_lead,
    answer_timeout: s, None for a quarter step each) and the steps between its round-trip
    probes (probe_interval, 0: none) instead of `fmu` ("")."""

    name: str
    fmu: str
    role: str | None = None
    parameters: dict[str, Value] = field(default_factory=dict)
    mapping: dict[str, str] = field(default_factory=dict)
    interface: str | None = None
    relative_tolerance: float | None = None
    remote: tuple[str, int] | None = None
    slave_description: str | None = None
    send_lead: float | None = None
    answer_timeout: float | None = None
    probe_interval: int = 1

    def variable(self, contract_name: str) -> str:
        """This FMU's name for a variable of the interface contract."""
        return self.mapping.get(contract_name, contract_name)


@dataclass(frozen=True)
class Experiment:
    """Fixed-step experiment: start and stop time, step size h and metrics window start (s),
    and the master algorithm: "gauss_seidel" (each instance in turn, on the outputs of those
    before it) or "jacobi" (every instance on the outputs of the previous step)."""

    start_time: float = 0.0
    stop_time: float = 100.0
    step_size: float = 0.1
    t_settle: float = 20.0
    algorithm: str = "gauss_seidel"

    @property
    def n_steps(self) -> int:
        """Number of communication steps from start to stop (a whole number: checked at load)."""
        return checks.steps(self.stop_time - self.start_time, self.step_size)


@dataclass(frozen=True)
class Scenario:
    """A loaded, structurally validated scenario. FMU-level checks: `orchestrator.bind`.

    declared: what an SSP system declares of the FMUs' variables (connectors, parameter
    types; orchestrator.ssp.reader.Declared), checked against the FMUs by `orchestrator.bind`.
    """

    name: str
    fmus: tuple[FMUSpec, ...]
    experiment: Experiment
    description: str = ""
    path: Path | None = None
    explicit_connections: tuple[Connection, ...] | None = None
    variants: dict[str, dict[str, Value]] = field(default_factory=dict)
    default_variant: str | None = None
    variant: str | None = None
    hil: HILSpec = HILSpec()
    declared: tuple[ssp.Declared, ...] = ()

    @property
    def base_dir(self) -> Path:
        """Folder relative FMU paths are taken from (the scenario file's folder)."""
        return self.path.parent if self.path is not None else Path.cwd()

    def instance(self, name: str) -> FMUSpec:
        """The FMU instance called `name`; ScenarioError naming the instances otherwise."""
        for spec in self.fmus:
            if spec.name == name:
                return spec
        raise ScenarioError(
            f"scenario {self.name!r} has no FMU instance {name!r}; "
            f"instances: {', '.join(s.name for s in self.fmus)}"
        )

    def role(self, role: str) -> FMUSpec | None:
        """The instance playing `role` ("plant" or "controller"), or None."""
        return next((s for s in self.fmus if s.role == role), None)

    def signal(self, role: str, contract_name: str) -> str | None:
        """Recorded column `<instance>.<variable>` of a contract variable, or None."""
        spec = self.role(role)
        return None if spec is None else contract.column(spec.name, spec.variable(contract_name))

    @property
    def connections(self) -> list[Connection]:
        """The explicit connections, or the contract's defaults through the mappings."""
        if self.explicit_connections is not None:
            return list(self.explicit_connections)
        plant, ctrl = self.role("plant"), self.role("controller")
        if plant is None or ctrl is None:
            raise ScenarioError(
                f"scenario {self.name!r}: without a `connections` list it needs one FMU with "
                "role 'plant' and one with role 'controller' (set `role` or name them so)"
            )
        out = [Connection(plant.name, plant.variable(n), ctrl.name, ctrl.variable(n))
               for n in PLANT_TO_CONTROLLER]
        out += [Connection(ctrl.name, ctrl.variable(n), plant.name, plant.variable(n))
                for n in CONTROLLER_TO_PLANT]
        return out

    def with_overrides(self, overrides: dict[str, Value] | None) -> Scenario:
        """A copy with `{"<instance>.<parameter>": value, "step_size": h, ...}` applied;
        `<instance>.fmu`, `.interface` and `.relative_tolerance` set those keys of the
        instance's [[fmus]] entry."""
        times, params, entries = {}, {}, {}
        for key, value in (overrides or {}).items():
            if key in EXPERIMENT_KEYS:
                times[key] = _experiment_value(key, value, f"override {key!r}")
                continue
            instance, dot, param = key.partition(".")
            if not dot or not param:
                raise ScenarioError(
                    f"override {key!r}: use '<instance>.<parameter>' or one of "
                    f"{', '.join(EXPERIMENT_KEYS)}"
                )
            spec = self.instance(instance)
            if param == "remote" and spec.remote is None:
                raise ScenarioError(f"override {key!r}: {instance} is an FMU, not a remote unit: give `remote` and "
                                    "`slave_description` in its [[fmus]] entry instead of `fmu`")
            if param in FMU_OVERRIDE_KEYS:
                entries.setdefault(instance, {})[param] = _fmu_key(param, value, f"override {key!r}")
                continue
            params.setdefault(instance, {})[param] = checks.scalar(value, f"override {key!r}")
        experiment = dataclasses.replace(self.experiment, **times)
        _check_experiment(experiment, f"scenario {self.name!r}")
        try:
            check_link_delays(self.hil.links, experiment.start_time, experiment.stop_time)
        except ScenarioError as exc:
            raise ScenarioError(f"scenario {self.name!r}: {exc}") from None
        fmus = tuple(dataclasses.replace(s, parameters={**s.parameters, **params.get(s.name, {})},
                                         **entries.get(s.name, {}))
                     if s.name in params or s.name in entries else s for s in self.fmus)
        return dataclasses.replace(self, fmus=fmus, experiment=experiment).with_files_found()

    def with_files_found(self) -> Scenario:
        """A copy whose file parameters (contract.FILE_PARAMETERS, e.g. trajectory_file) that name a
        file relative to the scenario file's folder hold its absolute path; any other value stays as
        given, for the FMU to find (its resources, then the working directory: docs/scenarios.md)."""
        def found(value: Value) -> Value:
            if not isinstance(value, str) or not value or Path(value).is_absolute():
                return value
            here = self.base_dir / value
            return str(here.resolve()) if self.path is not None and here.is_file() else value
        fmus = tuple(dataclasses.replace(s, parameters={k: found(v) if k in contract.FILE_PARAMETERS else v
                                                        for k, v in s.parameters.items()}) for s in self.fmus)
        return dataclasses.replace(self, fmus=fmus)

    def with_variant(self, variant: str | None) -> Scenario:
        """A copy with the named variant applied (None: the default variant, if any). A
        variant is applied once: on a scenario that has one, None or its name returns the
        scenario as it is, another name is a ScenarioError."""
        if self.variant is not None:
            if variant in (None, self.variant):
                return self
            raise ScenarioError(f"scenario {self.name!r} already has variant {self.variant!r} applied: apply "
                                f"{variant!r} to the scenario as loaded (variants do not stack)")
        name = variant if variant is not None else self.default_variant
        if name is None:
            return self
        if name not in self.variants:
            raise ScenarioError(
                f"scenario {self.name!r} has no variant {name!r}; "
                f"variants: {', '.join(self.variants) or '(none)'}"
            )
        return dataclasses.replace(self.with_overrides(self.variants[name]), variant=name)

    def with_fmu(self, instance: str, ref: str) -> Scenario:
        """A copy where instance `instance` uses the FMU `ref` (path or built-in name)."""
        self.instance(instance)
        fmus = tuple(dataclasses.replace(s, fmu=str(ref)) if s.name == instance else s for s in self.fmus)
        return dataclasses.replace(self, fmus=fmus)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file or an SSP archive (.ssp), or the shipped scenario of
    that name (orchestrator/spec/shipped.py); ScenarioError naming the problem otherwise."""
    path = shipped.find(path)
    require_file(path, f"scenario file {str(path)!r}", "give the path of a .toml scenario file or an .ssp archive, "
                 "or the name of a shipped scenario (`usv-cosim scenarios` lists them)", ScenarioError)
    if path.suffix.lower() == ".ssp":
        return parse_scenario({"system": path.name}, path=path.resolve())
    data = checks.load_toml(path, f"scenario {str(path)!r}")
    return parse_scenario(data, path=path.resolve())


def parse_scenario(data: dict[str, Any], path: Path | None = None) -> Scenario:
    """Build a Scenario from the TOML table `data` (what `load_scenario` reads)."""
    where = f"scenario {str(path) if path else '<table>'!r}"
    checks.reject_unknown_keys(data, _TOP_KEYS, where)
    declared: tuple[ssp.Declared, ...] = ()
    if "system" in data:
        data, declared = _with_system(data, path.parent if path else Path.cwd(), where)
    name = checks.plain_name(data.get("name", path.stem if path else "scenario"), f"{where}: name")
    experiment = _parse_experiment(data.get("experiment", {}), where)
    fmus = _parse_fmus(data.get("fmus"), where)
    connections = None
    if "connections" in data:
        connections = tuple(_parse_connection(c, i, fmus, where) for i, c in enumerate(data["connections"]))
    variants = {}
    for vname, table in data.get("variants", {}).items():
        if not isinstance(table, dict):
            raise ScenarioError(f"{where}: [variants.{vname}] must be a table of overrides")
        checks.plain_name(vname, f"{where}: variant name")
        variants[vname] = _flatten_variant(table, vname, fmus, where)
    default_variant = data.get("default_variant")
    if default_variant is not None and default_variant not in variants:
        raise ScenarioError(
            f"{where}: default_variant {default_variant!r} is not one of the variants "
            f"({', '.join(variants) or 'none defined'})"
        )
    scenario = Scenario(
        name=name, fmus=tuple(fmus), experiment=experiment,
        description=str(data.get("description", "")), path=path,
        explicit_connections=connections, variants=variants, default_variant=default_variant,
    )
    targets = [c.target_input for c in scenario.connections]  # raises if no default can be built
    try:
        hil = parse_hil(data, [s.name for s in fmus], targets)
        check_event_times(hil, experiment)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    return dataclasses.replace(scenario, hil=hil, declared=declared).with_files_found()


def _with_system(data: dict[str, Any], base_dir: Path, where: str) -> tuple[dict[str, Any], tuple[ssp.Declared, ...]]:
    """The table of a scenario naming an SSP `system`: the SSP's name, FMUs, connections and
    experiment, under the scenario's own keys ([experiment] values replace the SSP's)."""
    for key in ("fmus", "connections"):
        if key in data:
            raise ScenarioError(f"{where}: a scenario naming an SSP `system` takes its FMUs and connections "
                                f"from it: remove `{key}`")
    ref, own = data["system"], data.get("experiment", {})
    if not isinstance(ref, str) or not ref:
        raise ScenarioError(f"{where}: `system` must be the path of an .ssp archive, got {ref!r}")
    if not isinstance(own, dict):
        raise ScenarioError(f"{where}: [experiment] must be a table")
    system = ssp.read_ssp(base_dir / Path(ref).expanduser())
    experiment = {**system.table["experiment"], **own}
    for key, what in (("stop_time", "DefaultExperiment stopTime"),
                      ("step_size", "step size (osp:FixedStepAlgorithm baseStepSize or oms:FixedStepMaster stepSize)")):
        if key not in experiment:
            raise ScenarioError(f"{where}: the SSP {ref!r} gives no {what}: add it, or name the SSP as the "
                                f"`system` of a TOML scenario with [experiment] {key}")
    table = {**system.table, **{k: v for k, v in data.items() if k != "system"}, "experiment": experiment}
    return table, system.declared


def check_event_times(hil: HILSpec, experiment: Experiment) -> None:
    """EventError if an event time lies outside the run [start_time, stop_time); LinkError
    if a link's delay is not shorter than the run."""
    on_grid(hil.events, experiment.start_time, experiment.stop_time, experiment.step_size)
    check_link_delays(hil.links, experiment.start_time, experiment.stop_time)


def _check_experiment(exp: Experiment, where: str) -> None:
    for key in TIME_KEYS:
        value = getattr(exp, key)
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: {key} = {value} is not a finite time: give a finite number of seconds")
    if not exp.step_size > 0:
        raise ScenarioError(f"{where}: step_size must be positive, got {exp.step_size} s")
    if not exp.stop_time > exp.start_time:
        raise ScenarioError(
            f"{where}: stop_time ({exp.stop_time} s) must be after start_time ({exp.start_time} s)"
        )
    span = exp.stop_time - exp.start_time
    if exp.step_size > span:
        raise ScenarioError(f"{where}: step_size {exp.step_size} s is longer than the run ({span} s)")
    if not span / exp.step_size <= MAX_STEPS:
        raise ScenarioError(
            f"{where}: the run would take {span / exp.step_size:.3g} steps ((stop_time - start_time) / "
            f"step_size = {span:g} s / {exp.step_size:g} s); the limit is {MAX_STEPS:,} steps: "
            "use a larger step_size or a shorter run"
        )
    if abs(exp.n_steps * exp.step_size - span) > 1e-9 * span:
        raise ScenarioError(
            f"{where}: the run ({span} s) is not a whole number of steps of {exp.step_size} s; "
            "change stop_time or step_size"
        )
    if not exp.t_settle < exp.stop_time:
        raise ScenarioError(
            f"{where}: t_settle = {exp.t_settle:g} s is not before stop_time = {exp.stop_time:g} s, so the "
            "metrics window [t_settle, stop_time] is empty: give a t_settle below stop_time (--set t_settle=...)"
        )


def _experiment_value(key: str, value: Any, where: str) -> float | str:
    """An [experiment] value: `algorithm` one of ALGORITHMS, the others numbers (s)."""
    if key == "algorithm":
        return checks.choice(value, ALGORITHMS, where)
    return checks.number(value, where)


def _parse_experiment(table: Any, where: str) -> Experiment:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [experiment] must be a table")
    checks.reject_unknown_keys(table, EXPERIMENT_KEYS, f"{where} [experiment]")
    exp = Experiment(**{k: _experiment_value(k, v, f"{where} experiment.{k}") for k, v in table.items()})
    if "t_settle" not in table and not exp.t_settle < exp.stop_time:  # a run that ends by the default
        exp = dataclasses.replace(exp, t_settle=exp.start_time)
    _check_experiment(exp, where)
    return exp


def _parse_fmus(entries: Any, where: str) -> list[FMUSpec]:
    if not isinstance(entries, list) or not entries:
        raise ScenarioError(f"{where}: needs at least one [[fmus]] entry with `name` and `fmu`")
    specs: list[FMUSpec] = []
    for i, entry in enumerate(entries):
        at = f"{where} fmus[{i}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{at}: must be a table")
        checks.reject_unknown_keys(entry, _FMU_KEYS + REMOTE_KEYS, at)
        remote = _parse_remote(entry, at) if "remote" in entry else {}
        for key in ("name",) + (() if remote else ("fmu",)):
            if not isinstance(entry.get(key), str) or not entry[key]:
                raise ScenarioError(f"{at}: `{key}` (a string) is required" +
                                    (" (or `remote`, for a DCP slave)" if key == "fmu" else ""))
        name = entry["name"]
        if "." in name or any(s.name == name for s in specs):
            raise ScenarioError(f"{at}: instance name {name!r} is duplicated or contains '.'")
        role = entry.get("role", name if name in ROLES else None)
        if role is not None and role not in ROLES:
            raise ScenarioError(f"{at}: role {role!r} must be one of {', '.join(ROLES)}")
        if role is not None and any(s.role == role for s in specs):
            raise ScenarioError(f"{at}: a second FMU with role {role!r}")
        params = entry.get("parameters", {})
        mapping = entry.get("mapping", {})
        if not isinstance(params, dict) or not isinstance(mapping, dict):
            raise ScenarioError(f"{at}: `parameters` and `mapping` must be tables")
        params = {k: checks.scalar(v, f"{at} parameters.{k}") for k, v in params.items()}
        for k, v in mapping.items():
            if not isinstance(v, str):
                raise ScenarioError(f"{at} mapping.{k}: expected the FMU's variable name (string)")
        _check_mapping_names(mapping, role, at)
        options = {key: _fmu_key(key, entry[key], f"{at} {key}") for key in ("interface", "relative_tolerance")
                   if key in entry}
        specs.append(FMUSpec(name=name, fmu=entry.get("fmu", ""), role=role, parameters=params,
                             mapping=dict(mapping), **options, **remote))
    return specs


def _dcp_address(value: Any, at: str) -> tuple[str, int]:
    """(IPv4 address, port) of "dcp://A.B.C.D:PORT"; ScenarioError naming the problem."""
    match = _REMOTE_ADDRESS.match(value) if isinstance(value, str) else None
    if match is None or not all(int(p) < 256 for p in match[1].split(".")) or not 0 < int(match[2]) < 65536:
        raise ScenarioError(f"{at}: remote = {value!r} is not a DCP address: give \"dcp://A.B.C.D:PORT\" (the IPv4 "
                            "address and UDP port of the slave's control channel)")
    return match[1], int(match[2])


def _parse_remote(entry: dict, at: str) -> dict:
    """The FMUSpec fields of a remote entry (REMOTE_KEYS); ScenarioError naming the problem."""
    for key in ("fmu", "interface", "relative_tolerance"):
        if key in entry:
            raise ScenarioError(f"{at}: `{key}` is for an FMU; a `remote` entry is a DCP slave: remove one of them")
    address = _dcp_address(entry["remote"], at)
    description = entry.get("slave_description")
    if not isinstance(description, str) or not description:
        raise ScenarioError(f"{at}: a `remote` entry needs `slave_description`, the path of the DCP slave description "
                            "(XML) the target provides (usv-target prints it when it starts)")
    out = {"remote": address, "slave_description": description}
    interval = entry.get("probe_interval", 1)
    if isinstance(interval, bool) or not isinstance(interval, int) or interval < 0:
        raise ScenarioError(f"{at}: probe_interval = {interval!r}: give a whole number of steps (0: no probes)")
    out["probe_interval"] = interval
    for key in ("send_lead", "answer_timeout"):
        if key in entry:
            out[key] = checks.number(entry[key], f"{at} {key}")
            if not out[key] >= 0:
                raise ScenarioError(f"{at}: {key} = {out[key]:g} s must not be negative")
    return out


def _check_mapping_names(mapping: dict[str, str], role: str | None, at: str) -> None:
    """ScenarioError unless every key of the mapping names a variable of the role's contract."""
    if mapping and role is None:
        raise ScenarioError(f"{at}: `mapping` renames the contract's variables of a role: set `role` "
                            f"({', '.join(ROLES)}) or remove the mapping")
    names = [v.name for v in contract.ROLE_VARIABLES.get(role, ())]
    for name in mapping:
        if name not in names:
            raise ScenarioError(f"{at} mapping: {name!r} is not a variable of the {role} contract "
                                f"(docs/interface.md); {checks.nearest_names(name, names)}")


def _fmu_key(key: str, value: Any, where: str) -> Value | tuple[str, int]:
    """A checked value of the [[fmus]] key `key` (one of FMU_OVERRIDE_KEYS)."""
    if key == "fmu":
        if not isinstance(value, str) or not value:
            raise ScenarioError(f"{where}: give the FMU as a built-in name or a path (a string), got {value!r}")
        return value
    if key == "remote":
        return _dcp_address(value, where)
    if key == "slave_description":
        if not isinstance(value, str) or not value:
            raise ScenarioError(f"{where}: give the path of the DCP slave description (a string), got {value!r}")
        return value
    if key == "interface":
        if value not in INTERFACES:
            raise ScenarioError(f"{where}: {value!r} is not an interface; give one of {', '.join(INTERFACES)}")
        return value
    low, high = RELATIVE_TOLERANCE_RANGE
    tolerance = checks.number(value, where)
    if not low <= tolerance <= high:
        raise ScenarioError(f"{where}: {value!r} is out of range; give a number from {low:g} to {high:g} "
                            "(e.g. 1e-6)")
    return tolerance


def _split_ref(ref: Any, fmus: list[FMUSpec], at: str) -> tuple[str, str]:
    if not isinstance(ref, str) or "." not in ref:
        raise ScenarioError(f"{at}: expected '<instance>.<variable>', got {ref!r}")
    instance, _, variable = ref.partition(".")
    if instance not in {s.name for s in fmus}:
        raise ScenarioError(
            f"{at}: unknown instance {instance!r}; instances: {', '.join(s.name for s in fmus)}"
        )
    return instance, variable


def _parse_connection(entry: Any, i: int, fmus: list[FMUSpec], where: str) -> Connection:
    at = f"{where} connections[{i}]"
    if not isinstance(entry, dict) or set(entry) != {"from", "to"}:
        raise ScenarioError(f"{at}: expected {{from = \"inst.var\", to = \"inst.var\"}}")
    return Connection(*_split_ref(entry["from"], fmus, at), *_split_ref(entry["to"], fmus, at))


def _flatten_variant(table: dict, vname: str, fmus: list[FMUSpec], where: str) -> dict[str, Value]:
    at = f"{where} [variants.{vname}]"
    names = {s.name for s in fmus}
    flat: dict[str, Value] = {}
    for key, value in table.items():
        if key == "description":
            continue
        if key == "experiment" and isinstance(value, dict):
            for k, v in value.items():
                if k not in EXPERIMENT_KEYS:
                    raise ScenarioError(f"{at}: experiment.{k} is not one of {', '.join(EXPERIMENT_KEYS)}")
                flat[k] = _experiment_value(k, v, f"{at} experiment.{k}")
        elif key in names and isinstance(value, dict):
            for k, v in value.items():
                flat[f"{key}.{k}"] = (_fmu_key(k, v, f"{at} {key}.{k}") if k in FMU_OVERRIDE_KEYS
                                      else checks.scalar(v, f"{at} {key}.{k}"))
        else:
            raise ScenarioError(
                f"{at}: {key!r} is neither an instance ({', '.join(sorted(names))}) nor `experiment`"
            )
    return flat
