"""A scenario spec bound to its FMUs: files, model descriptions, and every check that needs
them (parameters, connections, unconnected inputs, events' variables and values, the
controller's sample period).
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import contract
from orchestrator import fmi
from orchestrator.dcp.description import read_slave_description
from orchestrator.fmi import ModelDescription, ScalarVariable
from orchestrator.errors import ScenarioError
from orchestrator.spec import checks
from orchestrator.spec.hil import EventError, EventSpec, on_grid
from orchestrator.spec.scenario import Connection, Experiment, FMUSpec, Scenario
from orchestrator.ssp.reader import Declared


@dataclass(frozen=True)
class ResolvedFMU:
    """An instance's FMU file and its parsed model description."""

    spec: FMUSpec
    path: Path
    description: ModelDescription


@dataclass(frozen=True)
class Event:
    """An EventSpec on the communication grid: it acts at step `step_index` (time `time`, s),
    its value converted to the FMU variable's type."""

    time: float
    step_index: int
    kind: str
    instance: str
    variable: str
    value: object = None

    @property
    def target(self) -> str:
        """"instance.variable" the event acts on."""
        return f"{self.instance}.{self.variable}"


def check_scenario(scenario: Scenario) -> dict[str, ResolvedFMU]:
    """Resolve every FMU and check the scenario against the FMUs.

    Returns {instance: ResolvedFMU}. Raises ScenarioError for a missing FMU, what an SSP
    declares of a variable that the FMU contradicts (`check_declared`), a mapping to a
    variable the FMU lacks (`check_mapping`), a parameter the FMU does not have, an FMU in a
    role without a parameter the role's contract requires or with one of another kind
    (`check_contract_parameters`), a connection to a variable that does not exist (with the
    nearest names), a connection between types that do not convert exactly
    (`check_connection_types`), an input that is neither connected nor given a value, a
    value given to a connected input, and an event on a variable it cannot act on.
    """
    resolved = {}
    for spec in scenario.fmus:
        if spec.remote is not None:
            resolved[spec.name] = remote_unit(spec, scenario)
            continue
        path = fmi.resolve_fmu(spec.fmu, scenario.base_dir)
        resolved[spec.name] = ResolvedFMU(spec, path, fmi.model_description(path))
        offered = fmi.interfaces(resolved[spec.name].description)
        if spec.interface is not None and spec.interface not in offered:
            raise ScenarioError(f"FMU instance {spec.name!r}: {path.name} has no {spec.interface} interface "
                                f"(it offers {', '.join(offered)}): set `interface` to that or use another FMU")
    check_declared(scenario.declared, resolved)
    for spec in scenario.fmus:
        md = resolved[spec.name].description
        check_mapping(spec, md)
        for pname in spec.parameters:
            var = fmi.lookup(md, pname, f"parameter {spec.name}.{pname}", spec.name, ("parameter", "input"))
            if var.variability == "constant":
                raise ScenarioError(f"parameter {spec.name}.{pname} is a constant of the FMU")
            fmi.typed_value(var, spec.parameters[pname], f"{spec.name}.{pname}")
        check_contract_parameters(spec, md)
    connected = set()
    for con in scenario.connections:
        source = fmi.lookup(resolved[con.source].description, con.source_variable, f"connection {con}", con.source,
                            ("output",))
        target = fmi.lookup(resolved[con.target].description, con.target_variable, f"connection {con}", con.target,
                            ("input",))
        check_connection_types(con, fmi.value_kind(source), fmi.value_kind(target))
        if (con.target, con.target_variable) in connected:
            raise ScenarioError(f"connection {con}: input {con.target_input} is already connected")
        if con.target_variable in scenario.instance(con.target).parameters:
            raise ScenarioError(f"parameter {con.target_input} is given a value, but it is the input of connection "
                                f"{con}, which overwrites it every step: remove the parameter (or the connection)")
        connected.add((con.target, con.target_variable))
    for spec in scenario.fmus:
        for var in resolved[spec.name].description.modelVariables:
            if (var.causality == "input" and (spec.name, var.name) not in connected
                    and var.name not in spec.parameters):
                hint = " (map it with [fmus.mapping] or list it in `connections`)" if spec.role is not None else ""
                raise ScenarioError(f"input {spec.name}.{var.name} is not connected{hint}; connect it or give "
                                    f"it a value in the instance's [fmus.parameters]")
    scenario_events(scenario, resolved)
    return resolved


def remote_unit(spec: FMUSpec, scenario: Scenario) -> ResolvedFMU:
    """A remote entry bound to its slave description (its variables stand for an FMU's); a
    ScenarioError unless the slave runs in soft real time at the scenario's step size and
    the exchange's send_lead + answer_timeout fits in a step."""
    path = (scenario.base_dir / Path(spec.slave_description).expanduser()).resolve()
    description = read_slave_description(path)
    h = scenario.experiment.step_size
    if "SRT" not in description.op_modes:
        raise ScenarioError(f"remote unit {spec.name!r}: the DCP slave {description.modelName!r} ({path.name}) offers "
                            f"no soft real-time mode (OpMode: {', '.join(description.op_modes) or 'none'}); usv-cosim "
                            "drives remote units in SRT")
    description.time_resolution(h)
    lead, timeout = (h / 4 if v is None else v for v in (spec.send_lead, spec.answer_timeout))
    if not lead + timeout < h:
        raise ScenarioError(f"remote unit {spec.name!r}: send_lead + answer_timeout = {lead + timeout:g} s leaves no "
                            f"time in a step of {h:g} s for the other units: make them shorter")
    return ResolvedFMU(spec, path, description)


def check_mapping(spec: FMUSpec, md: ModelDescription) -> None:
    """ScenarioError naming the entry if a mapping names a variable the FMU lacks, or one of
    another causality than the contract's (the spec checked that the role's contract has
    each name)."""
    causalities = {v.name: v.causality for v in contract.ROLE_VARIABLES.get(spec.role, ())}
    for name, variable in spec.mapping.items():
        fmi.lookup(md, variable, f"mapping {spec.name}.{name} = {variable!r}", spec.name, (causalities[name],))


def check_contract_parameters(spec: FMUSpec, md: ModelDescription) -> None:
    """ScenarioError naming the instance and the contract's parameter if the FMU of a role
    lacks a parameter the contract requires of the role (contract.required: the controller's
    sample_time), or has one of the role's contract parameters (contract.ROLE_PARAMETERS)
    that is not a parameter of the contract's type, or declares another unit."""
    have = fmi.variables(md)
    for p in contract.ROLE_PARAMETERS.get(spec.role, ()):
        var = have.get(p.name)
        what = (f"FMU instance {spec.name!r} ({md.modelName}): the {spec.role} contract's parameter {p.name} "
                f"({p.type}, {p.unit}: {p.meaning}; docs/interface.md)")
        if var is None:
            if p.required:
                raise ScenarioError(f"{what} is missing: the orchestrator needs it of every {spec.role}; give the "
                                    f"FMU a {p.type} parameter {p.name} in {p.unit}, or use another {spec.role} FMU")
            continue
        if var.causality != "parameter" or fmi.value_kind(var) != p.type:
            raise ScenarioError(f"{what} has causality {var.causality} and type {fmi.value_kind(var)} in the FMU: "
                                f"make it a {p.type} parameter, or use another {spec.role} FMU")
        unit = getattr(var, "unit", None)  # a DCP slave description declares none
        if unit and unit != p.unit:
            raise ScenarioError(f"{what} is in {unit} in the FMU: the contract's unit is {p.unit}; declare it in "
                                f"{p.unit}, or use another {spec.role} FMU")


# (output type, input type) a connection may join besides equal types: those that convert
# exactly. FMI defines no conversion between an FMU's variables, and SSP 1.0's connection
# transformations map Real to Real (LinearTransformation) and Integer/Enumeration to
# Integer/Enumeration (IntegerMappingTransformation), never Real to Integer: the master would
# have to round, and an Integer input that wraps or truncates silently is wrong.
EXACT_CONVERSIONS = {("Integer", "Enumeration"), ("Enumeration", "Integer"), ("Integer", "Real"),
                     ("Enumeration", "Real")}


def check_connection_types(con: Connection, source_kind: str, target_kind: str) -> None:
    """ScenarioError naming the connection and both types unless its output's type
    (fmi.value_kind) converts exactly into its input's."""
    if source_kind != target_kind and (source_kind, target_kind) not in EXACT_CONVERSIONS:
        raise ScenarioError(f"connection {con}: the output is {source_kind} and the input {target_kind}, and FMI "
                            f"and SSP define no {source_kind}-to-{target_kind} conversion: connect an output of type "
                            f"{target_kind} to {con.target_input}, or give it a value")


def check_declared(declared: Iterable[Declared], resolved: dict[str, ResolvedFMU]) -> None:
    """ScenarioError naming the SSP element if a declared variable is not in its FMU, has
    another causality than the connector's kind (a bound value: parameter or input), or
    another type (an FMU Enumeration is an SSP Integer, or a bound ssv:Enumeration; an FMI 3.0
    type is its FMI 2.0 kind,
    fmi.value_kind: Float64 is an SSP Real)."""
    for d in declared:
        md = resolved[d.instance].description
        causalities = ("parameter", "input") if d.kind == "binding" else (d.kind,)
        var = fmi.lookup(md, d.variable, d.element, d.instance, causalities)
        fmu_type = "Integer" if fmi.value_kind(var) == "Enumeration" else fmi.value_kind(var)
        if fmu_type != d.type and not (d.type == "Enumeration" == fmi.value_kind(var) and d.kind == "binding"):
            raise ScenarioError(f"{d.element} is {d.type}, but {d.instance}.{d.variable} of the FMU "
                                f"({md.modelName}) is {var.type}: declare it as {fmu_type}")


def scenario_events(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> tuple[list[Event], list[str]]:
    """`bind_events` of the scenario's events against its resolved FMUs; EventError for an event on
    a remote unit (its parameters are sent once, in CONFIGURATION; its inputs come over the link)."""
    for e in scenario.hil.events:
        address = scenario.instance(e.instance).remote
        if address is not None:
            raise EventError(f"{e.where}: {e.instance} is a remote unit (the DCP slave at {address[0]}:{address[1]}): "
                             "it takes no events, its parameters are sent once before it runs; set the value in its "
                             "parameters, or put the event on the unit that drives it (a connection's source)")
    variables = {name: fmi.variables(r.description) for name, r in resolved.items()}
    return bind_events(scenario.hil.events, scenario.experiment, variables)


def bind_events(specs: Iterable[EventSpec], experiment: Experiment,
                variables: Mapping[str, Mapping[str, ScalarVariable]]) -> tuple[list[Event], list[str]]:
    """Events on the experiment's communication grid, checked against the FMUs' variables
    ({instance: {name: variable}}), and the notes on times rounded to the grid. EventError
    for an event that cannot act (a missing variable, a fixed parameter, a wrong type)."""
    exp = experiment
    scheduled, notes = on_grid(specs, exp.start_time, exp.stop_time, exp.step_size)
    events = []
    for step, spec in scheduled:
        value = _event_value(spec, variables[spec.instance])
        events.append(Event(exp.start_time + step * exp.step_size, step, spec.kind, spec.instance,
                            spec.variable, value))
    return events, notes


def _event_value(e: EventSpec, variables: dict) -> object:
    """The event's value converted to its variable's type; EventError if it cannot act."""
    var = variables.get(e.variable)
    if var is None:
        raise EventError(f"{e.where}: {e.instance} has no variable '{e.variable}' "
                         f"({checks.nearest_names(e.variable, variables)})")
    if e.kind == "set":
        if var.causality == "parameter" and var.variability != "tunable":
            raise EventError(
                f"{e.where}: {e.target} is a {var.variability} parameter: the FMU does not allow changing it "
                "during the run (FMI variability must be 'tunable'); set it in the scenario's parameters instead")
        if var.causality not in ("parameter", "input"):
            raise EventError(f"{e.where}: {e.target} has causality '{var.causality}'; "
                             "only tunable parameters and inputs can be set")
    kind = fmi.value_kind(var)
    if e.kind == "scale" and kind != "Real":
        raise EventError(f"{e.where}: 'scale' needs a Real target and a numeric 'value' (the factor)")
    if e.value is None:
        return None
    value = fmi.typed_value(var, e.value, f"{e.where}: {e.target}", EventError)
    if kind == "Real":
        checks.finite(value, f"{e.where}: value", EventError)
    return value


def sample_period(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> tuple[str, float]:
    """(controller instance, its sample period in s) for the timing report: `[realtime]`'s,
    else the instance with role controller and its contract parameter `sample_time` (its
    value or start value); the period is at least the step size (the step size if none is
    given)."""
    h = scenario.experiment.step_size
    rt = scenario.hil.realtime
    role = scenario.role("controller")
    controller = rt.controller or (role.name if role is not None else "controller")
    period = rt.sample_period
    if period is None and controller in resolved:
        start = {v.name: v.start for v in resolved[controller].description.modelVariables}
        period = scenario.instance(controller).parameters.get(contract.SAMPLE_TIME, start.get(contract.SAMPLE_TIME))
    return controller, max(float(period), h) if period is not None else h


def contract_problems(md: ModelDescription, model: str) -> list[str]:
    """Variables and required parameters of the contract of `model` ("USVPlant",
    "USVController"; docs/interface.md) the FMU lacks or has with another causality."""
    have = fmi.variables(md)
    out = []
    required = contract.required(contract.MODEL_ROLES[model])
    expected = {**contract.CONTRACTS[model], **{p.name: "parameter" for p in required}}
    for name, causality in expected.items():
        if name not in have:
            out.append(f"{model} contract: missing {causality} {name!r}")
        elif have[name].causality != causality:
            out.append(f"{model} contract: {name!r} is {have[name].causality}, expected {causality}")
    return out
