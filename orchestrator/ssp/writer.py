"""A scenario written as an SSP 1.0 archive (`usv-cosim export`): `export_ssp`.

The archive, for libcosim 0.11 (libcosimpy `CosimExecution.from_ssp_file`), ecos 0.7
(ecospy `EcosSimulation(ssp_path=...)`), OMSimulator, FMPy 0.3 (`fmpy.ssp`) and
`usv-cosim run X.ssp` (orchestrator/ssp/reader.py); docs/engines.md:

    SystemStructure.ssd        one System: a Component an instance (the scenario's order)
                               with its Connectors and one ParameterBinding; the Connections;
                               OMSimulator's annotation (oms:FixedStepMaster stepSize); the
                               Units; DefaultExperiment startTime, stopTime, the step size in
                               the OSP annotation (osp:FixedStepAlgorithm baseStepSize), the
                               algorithm and t_settle in ours
    resources/<FMU file>       each FMU file once, as it is
    resources/<instance>-<FMU file>  the FMU of an instance with a file parameter
                               (contract.FILE_PARAMETERS), carrying that file in its own
                               resources/, the parameter bound to its name there (the FMU
                               finds it): an archive names no file outside itself
    resources/<instance>.ssv   the instance's parameter values (an ssv:ParameterSet, named
                               PARAMETER_SET_NAME in every instance: the one set ecos applies);
                               a choice (an Enumeration) as the ssv:Integer of its item and by
                               name to its String companion (with_item_names)

Written with the ssd:, ssc:, ssv: prefixes (libcosim reads the tags literally, it refuses
a default namespace) and one ParameterBinding a Component (libcosim applies only the
first). Connectors: every numeric input and output of the FMU (what another tool can
connect and record) and every numeric bound parameter, with its type and unit (OMSimulator's
older releases refuse String connectors; a String parameter is bound, not declared). Nothing depends on
which FMUs they are: the types, causalities and units come from the model descriptions.

For a Jacobi engine (libcosim and FMPy step every FMU on the outputs of the previous
step), a Gauss-Seidel scenario is exported as Jacobi, its controller compensating the one
step by which each command now reaches the plant later: `actuation_delay` + h, so that it
predicts the state to the time its command acts and tracks the reference of that time
(`for_jacobi`; docs/ssp.md, "The Jacobi trade"). `as_is=True` exports the scenario unchanged.

The export checks itself: the scenario against its FMUs before (orchestrator.bind), and
after writing, the archive read back (orchestrator.ssp.reader and bind's checks of the
declared connectors and parameter types) must be the exported scenario, and fmpy's reader
must find it valid against the SSP 1.0 schemas.
"""
from __future__ import annotations

import dataclasses
import io
import os
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import contract
from orchestrator import fmi
from orchestrator.bind import ResolvedFMU, check_scenario, sample_period
from orchestrator.errors import ScenarioError, UsvCosimError, require_file
from orchestrator.fmi.values import Value
from orchestrator.spec.hil import HILSpec
from orchestrator.spec.scenario import Scenario, parse_scenario
from orchestrator.ssp.format import (COMPANION, FMU_TYPE, IMPLEMENTATIONS, OMS_ANNOTATION, OMS_MASTER, OSP_ANNOTATION, OSP_STEP,
                                     PARAMETER_SET_TYPE, SSD_NAME, USV_ANNOTATION, add_annotation, add_path, ssp_type,
                                     tag, value_text)

# The name of every component's ParameterSet: ecos applies the sets of one name,
# `init(parameter_set=...)`, and nothing without it; libcosim applies the first binding.
PARAMETER_SET_NAME = "initialValues"
# OMSimulator's fixed-step co-simulation master and its default tolerances
_OMS_MASTER = {"description": "oms-ma", "absoluteTolerance": "0.0001", "relativeTolerance": "0.0001"}
_BASE_UNIT = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_DATE = (1980, 1, 1, 0, 0, 0)  # fixed member times: the same scenario gives the same archive


@dataclass(frozen=True)
class Export:
    """A written archive: its path, the scenario it holds (what `usv-cosim run` of it runs:
    no variants, no links, events or [realtime]) and the notes of the export (one line each:
    the ordering, what SSP cannot hold)."""

    path: Path
    scenario: Scenario
    notes: tuple[str, ...]


def export_ssp(scenario: Scenario, out: str | Path, as_is: bool = False) -> Export:
    """Write `scenario` (variant and overrides applied) as the SSP archive `out`.

    as_is: keep the scenario's algorithm and parameters (else `for_jacobi`). Raises
    ScenarioError for a scenario its FMUs reject or a value SSP cannot hold.
    """
    out = Path(out)
    remote = [s.name for s in scenario.fmus if s.remote is not None]
    if remote:
        raise ScenarioError(f"scenario {scenario.name!r}: {', '.join(remote)} is a remote unit (a DCP slave), which an "
                            "SSP archive cannot hold (it holds FMUs): export a scenario with the unit as an FMU")
    resolved = check_scenario(scenario)
    exported, ordering = (scenario, _as_is_note(scenario)) if as_is else for_jacobi(scenario, resolved)
    exported = dataclasses.replace(exported, variants={}, default_variant=None, hil=HILSpec())
    resolved = check_scenario(exported)
    written, named = with_item_names(exported, resolved)
    notes = (ordering, *named, *left_out(scenario))
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    try:
        _write(written, check_scenario(written), partial)
        _check_written(exported, resolved, partial)
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    return Export(out, exported, notes)


def for_jacobi(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> tuple[Scenario, str]:
    """The scenario as a Jacobi engine should run it, and the line that says what was set.

    Gauss-Seidel -> Jacobi delays each command by one step h on its way to the plant: an
    actuation delay. The controller's actuation-delay compensation predicts the state to the
    time its command acts, with the commands applied meanwhile, and tracks the reference of
    that time: one more step of it (actuation_delay + h) covers the Jacobi step, when the
    controller's FMU has that parameter and samples every step.
    """
    exp = scenario.experiment
    h = exp.step_size
    if exp.algorithm == "jacobi":
        return scenario, "ordering: the scenario is Jacobi already, as libcosim and FMPy step: exported unchanged"
    jacobi = scenario.with_overrides({"algorithm": "jacobi"})
    head = (f"ordering: libcosim and FMPy step Jacobi, so each command reaches the plant one step ({h:g} s) "
            "later than in this Gauss-Seidel scenario")
    ctrl = scenario.role("controller")
    variables = fmi.variables(resolved[ctrl.name].description) if ctrl is not None else {}
    var = variables.get(contract.ACTUATION_DELAY)  # a Real parameter where it exists (bind's contract check)
    if var is None:
        return jacobi, f"{head}; not compensated: no controller with a Real parameter {contract.ACTUATION_DELAY}"
    _, period = sample_period(scenario, resolved)
    if abs(period - h) > 1e-9 * h:
        return jacobi, (f"{head}; not compensated: the controller samples every {period:g} s, "
                        f"its {contract.ACTUATION_DELAY} counts whole samples")
    old = float(ctrl.parameters.get(contract.ACTUATION_DELAY, var.start or 0.0))
    new = round(old + h, 12)
    return (jacobi.with_overrides({f"{ctrl.name}.{contract.ACTUATION_DELAY}": new}),
            f"{head}: set {ctrl.name}.{contract.ACTUATION_DELAY} = {new:g} s (was {old:g} s) to predict to when "
            "each command acts and track the reference of that time (docs/ssp.md, \"The Jacobi trade\"); "
            "--as-is exports the scenario unchanged")


def with_item_names(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> tuple[Scenario, list[str]]:
    """The scenario with every Enumeration parameter it sets also given by name to the FMU's
    String companion `<name>_name`, where the FMU has one, and the line that says so: FMPy
    applies the Enumeration (as the ssv:Integer of its item's value), libcosim and ecos apply
    no Enumeration but the String (docs/ssp.md, "Choices"). Reading the archive drops the
    companion again (format.COMPANION)."""
    overrides, named = {}, []
    for spec in scenario.fmus:
        variables = fmi.variables(resolved[spec.name].description)
        for name, value in spec.parameters.items():
            items = fmi.enumeration_items(variables[name])
            companion = variables.get(name + COMPANION)
            if not items or companion is None or fmi.value_kind(companion) != "String" \
                    or companion.causality != "parameter" or name + COMPANION in spec.parameters:
                continue
            number = fmi.typed_value(variables[name], value, f"{spec.name}.{name}")
            overrides[f"{spec.name}.{name}{COMPANION}"] = next(item for item, v in items.items() if v == number)
            named.append(f"{spec.name}.{name}")
    if not overrides:
        return scenario, []
    return scenario.with_overrides(overrides), [
        f"choices: {', '.join(named)} bound as Enumerations (the item's value: FMPy applies it) and by name to "
        "their String companions (<name>_name: libcosim and ecos apply no Enumeration)"]


def left_out(scenario: Scenario) -> list[str]:
    """One line for each part of the scenario SSP 1.0 cannot hold: links, events, [realtime]."""
    hil, notes = scenario.hil, []
    if hil.links:
        seed = f", seed {hil.seed}" if hil.seed is not None else ""
        notes.append(f"left out: [[links]] on {', '.join(link.target for link in hil.links)}{seed}: "
                     "SSP has no delays, noise or dropouts on connections")
    if hil.events:
        notes.append(f"left out: [[events]] {', '.join(f'{e.kind} {e.target} at {e.time:g} s' for e in hil.events)}: "
                     "SSP has no scheduled changes")
    rt = hil.realtime
    if (rt.factor, rt.controller, rt.sample_period) != (None, None, None):
        notes.append("left out: [realtime]: SSP has no pacing (libcosim: CosimExecution.real_time_simulation_enabled)")
    return notes


def _as_is_note(scenario: Scenario) -> str:
    if scenario.experiment.algorithm == "jacobi":
        return "ordering: Jacobi, as the scenario (and libcosim and FMPy) step"
    return ("ordering: Gauss-Seidel kept (--as-is) for `usv-cosim run`; libcosim and FMPy step it Jacobi, "
            "each command reaching the plant one step later, not compensated")


# ---- writing ------------------------------------------------------------------------

def _refuse_string_connections(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> None:
    """ScenarioError naming the first connection between String variables: the archive
    declares no String connector (_connector_variables)."""
    for con in scenario.connections:
        var = fmi.variables(resolved[con.source].description)[con.source_variable]
        if fmi.value_kind(var) == "String":
            raise ScenarioError(f"connection {con} joins String variables: an exported archive has no String "
                                f"connectors (OMSimulator refuses them); give {con.target_input} a parameter "
                                "value instead, or run the scenario with usv-cosim run")


def _write(scenario: Scenario, resolved: dict[str, ResolvedFMU], path: Path) -> None:
    _refuse_string_connections(scenario, resolved)
    packed = _packed_files(scenario, resolved)
    sources = _sources(scenario, resolved, packed)
    units: dict[str, object] = {}
    root = ET.Element(tag("ssd", "SystemStructureDescription"),
                      {"version": "1.0", "name": scenario.name, "generationTool": "usv-cosim export"})
    system = ET.SubElement(root, tag("ssd", "System"), {"name": scenario.name})
    if scenario.description:
        system.set("description", scenario.description)
    elements = ET.SubElement(system, tag("ssd", "Elements"))
    parameter_sets = {}
    for spec in scenario.fmus:
        r = resolved[spec.name]
        component = ET.SubElement(elements, tag("ssd", "Component"), {
            "name": spec.name, "type": FMU_TYPE, "source": sources[spec.name],
            "implementation": IMPLEMENTATIONS[spec.interface or fmi.default_interface(r.description)]})
        connectors = ET.SubElement(component, tag("ssd", "Connectors"))
        for var in _connector_variables(spec, r):
            connector = ET.SubElement(connectors, tag("ssd", "Connector"), {"name": var.name, "kind": var.causality})
            _type_element(connector, "ssc", var, r.description, units)
        if spec.parameters:
            ssv = f"resources/{spec.name}.ssv"
            bindings = ET.SubElement(component, tag("ssd", "ParameterBindings"))
            ET.SubElement(bindings, tag("ssd", "ParameterBinding"), {"type": PARAMETER_SET_TYPE, "source": ssv})
            parameter_sets[ssv] = _parameter_set(spec, r, units, packed)
        if spec.role is not None or spec.mapping or spec.relative_tolerance is not None:
            ours = add_annotation(component, USV_ANNOTATION)
            instance = ET.SubElement(ours, tag("usv", "Instance"), {"role": spec.role} if spec.role else {})
            if spec.relative_tolerance is not None:  # model exchange: CVode's (SSP has no place for it)
                instance.set("relativeTolerance", repr(float(spec.relative_tolerance)))
            for contract_name, variable in spec.mapping.items():
                ET.SubElement(instance, tag("usv", "Map"), {"contract": contract_name, "variable": variable})
    connections = ET.SubElement(system, tag("ssd", "Connections"))
    for con in scenario.connections:
        ET.SubElement(connections, tag("ssd", "Connection"), {
            "startElement": con.source, "startConnector": con.source_variable,
            "endElement": con.target, "endConnector": con.target_variable})
    _oms_master(system, scenario.experiment.step_size)
    if units:
        unit_list = ET.SubElement(root, tag("ssd", "Units"))
        for name, definition in units.items():
            unit = ET.SubElement(unit_list, tag("ssc", "Unit"), {"name": name})
            ET.SubElement(unit, tag("ssc", "BaseUnit"), _base_unit(definition))
    _experiment(root, scenario)
    with zipfile.ZipFile(path, "w") as archive:
        _add(archive, SSD_NAME, _xml(root), zipfile.ZIP_DEFLATED)
        for name, pset in parameter_sets.items():
            _add(archive, name, _xml(pset), zipfile.ZIP_DEFLATED)
        for source, instance in {sources[s.name]: s.name for s in scenario.fmus}.items():
            fmu = resolved[instance].path
            data = _with_resource(fmu, *packed[instance][1:]) if instance in packed else fmu.read_bytes()
            _add(archive, source, data, zipfile.ZIP_STORED)


def _packed_files(scenario: Scenario, resolved: dict[str, ResolvedFMU]) -> dict[str, tuple[str, str, bytes]]:
    """{instance: (parameter, name, bytes)} of the file parameter given a file (at most one an
    instance): the file goes into the instance's FMU as resources/<name> (the FMU resolves a
    relative path there first), <name> being the parameter's start value if that is a plain file
    name (so an engine that drops String values still finds it), else the file's own name. The
    file is the path the value names, else the member resources/<value> of the FMU (an archive
    read back). ScenarioError if neither exists."""
    out = {}
    for spec in scenario.fmus:
        for name in contract.FILE_PARAMETERS:
            value = spec.parameters.get(name)
            if not (isinstance(value, str) and value):
                continue
            if spec.name in out:
                raise ScenarioError(f"instance {spec.name} has two file parameters ({out[spec.name][0]}, {name}): "
                                    "an export packs one file an FMU")
            data = _fmu_resource(resolved[spec.name].path, value)
            if data is None:
                data = require_file(Path(value), f"parameter {spec.name}.{name} = {value!r}",
                                    "the export packs the file into the FMU's resources: give an existing file",
                                    ScenarioError).read_bytes()
            start = fmi.variables(resolved[spec.name].description)[name].start
            packed = start if isinstance(start, str) and start and PurePosixPath(start).name == start \
                else Path(value).name
            out[spec.name] = (name, packed, data)
    return out


def _fmu_resource(fmu: Path, name: str) -> bytes | None:
    """The bytes of the member resources/<name> of the FMU file, None if it has none (or if
    `name` is not a plain relative path)."""
    pure = PurePosixPath(name)
    if pure.is_absolute() or ".." in pure.parts or "\\" in name:
        return None
    with zipfile.ZipFile(fmu) as z:
        try:
            return z.read(f"resources/{pure}")
        except KeyError:
            return None


def _with_resource(fmu: Path, name: str, data: bytes) -> bytes:
    """The FMU file's bytes with `data` as its member resources/<name> (replacing one of that name)."""
    buffer = io.BytesIO()
    member = f"resources/{name}"
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(buffer, "w") as dst:
        for info in src.infolist():
            if info.filename != member:
                dst.writestr(info, src.read(info))
        _add(dst, member, data, zipfile.ZIP_DEFLATED)
    return buffer.getvalue()


def _file_contents(spec, fmu: Path) -> dict[str, Value | bytes]:
    """The instance's parameters with each file parameter's value replaced by the file's bytes
    (the FMU's resources/<value>, else the path it names)."""
    def contents(value: str) -> bytes:
        data = _fmu_resource(fmu, value)
        return data if data is not None else Path(value).read_bytes()
    return {k: contents(v) if k in contract.FILE_PARAMETERS and isinstance(v, str) and v else v
            for k, v in spec.parameters.items()}


def _sources(scenario: Scenario, resolved: dict[str, ResolvedFMU], packed: dict) -> dict[str, str]:
    """{instance: archive path of its FMU}: resources/<file name>, once a file; an instance whose
    FMU carries a packed file has its own copy, resources/<instance>-<file name>."""
    by_path: dict[Path, str] = {}
    out = {}
    for spec in scenario.fmus:
        path = resolved[spec.name].path
        if spec.name in packed:
            out[spec.name] = f"resources/{spec.name}-{path.name}"
            continue
        if path not in by_path:
            name = f"resources/{path.name}"
            by_path[path] = name if name not in by_path.values() else f"resources/{spec.name}-{path.name}"
        out[spec.name] = by_path[path]
    return out


def _connector_variables(spec, r: ResolvedFMU) -> list[fmi.ScalarVariable]:
    """The FMU's numeric inputs and outputs and its numeric bound parameters, in its order:
    older OMSimulator releases refuse a String connector (a String parameter stays bound in the .ssv)."""
    return [v for v in r.description.modelVariables if fmi.value_kind(v) in fmi.NUMERIC
            and (v.causality in ("input", "output") or v.name in spec.parameters)]


def _type_element(parent: ET.Element, prefix: str, var: fmi.ScalarVariable, md, units: dict,
                  value: Value | None = None) -> None:
    """ssc:Real (with the unit, if the FMU defines it), ssc:Integer (also an Enumeration:
    libcosim 0.11 reads no Enumeration connectors), ssc:Boolean or ssc:String under
    `parent`; in ssv (prefix "ssv"), with the value. An FMI 3.0 type goes as its FMI 2.0 kind
    (Float64: Real, Int32: Integer, ...: fmi.value_kind)."""
    kind = ssp_type(var)
    attrs = {}
    if value is not None:
        attrs["value"] = value_text(kind, value, var.name)
    unit = _unit(var, md)
    if kind == "Real" and unit is not None:
        attrs["unit"] = unit.name
        units.setdefault(unit.name, unit.baseUnit)
    ET.SubElement(parent, tag(prefix, kind), attrs)


def _unit(var: fmi.ScalarVariable, md):
    name = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
    return next((u for u in md.unitDefinitions if u.name == name), None) if name else None


def _parameter_set(spec, r: ResolvedFMU, units: dict, packed: dict[str, tuple[str, str, bytes]]) -> ET.Element:
    """The instance's ssv:ParameterSet: an Enumeration as ssv:Integer, its item's value (what
    FMPy, libcosim and ecos apply; docs/ssp.md), described by the item's name; a packed file
    parameter as the name of the file in the FMU's resources."""
    pset = ET.Element(tag("ssv", "ParameterSet"), {"version": "1.0", "name": PARAMETER_SET_NAME})
    parameters = ET.SubElement(pset, tag("ssv", "Parameters"))
    variables = fmi.variables(r.description)
    for name, value in spec.parameters.items():
        var = variables[name]
        parameter = ET.SubElement(parameters, tag("ssv", "Parameter"), {"name": name})
        if spec.name in packed and packed[spec.name][0] == name:
            value = packed[spec.name][1]
        value = fmi.typed_value(var, value, f"{spec.name}.{name}")
        items = {number: item for item, number in fmi.enumeration_items(var).items()}
        if value in items:
            parameter.set("description", items[value])
        _type_element(parameter, "ssv", var, r.description, units, value)
    return pset


def _base_unit(definition) -> dict[str, str]:
    """The BaseUnit attributes of an FMU unit definition (those that are not the default)."""
    if definition is None:
        return {}
    attrs = {k: str(getattr(definition, k)) for k in _BASE_UNIT if getattr(definition, k)}
    attrs.update({k: repr(float(getattr(definition, k))) for k, default in (("factor", 1.0), ("offset", 0.0))
                  if float(getattr(definition, k)) != default})
    return attrs


def _oms_master(system: ET.Element, step_size: float) -> None:
    """OMSimulator's annotation of the System: a fixed-step co-simulation master of step
    `step_size` (s). OMSimulator imports no System without it; it reads the start and stop
    times from the DefaultExperiment."""
    add_path(add_annotation(system, OMS_ANNOTATION), OMS_MASTER, {"stepSize": repr(step_size), **_OMS_MASTER})


def _experiment(root: ET.Element, scenario: Scenario) -> None:
    exp = scenario.experiment
    default = ET.SubElement(root, tag("ssd", "DefaultExperiment"),
                            {"startTime": repr(exp.start_time), "stopTime": repr(exp.stop_time)})
    add_path(add_annotation(default, OSP_ANNOTATION), OSP_STEP, {"baseStepSize": repr(exp.step_size)})
    ours = add_annotation(default, USV_ANNOTATION)
    ET.SubElement(ours, tag("usv", "Experiment"), {"algorithm": exp.algorithm, "t_settle": repr(exp.t_settle)})


def _xml(root: ET.Element) -> bytes:
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


def _add(archive: zipfile.ZipFile, name: str, data: bytes, compression: int) -> None:
    info = zipfile.ZipInfo(name, date_time=_DATE)
    info.compress_type = compression
    archive.writestr(info, data)


# ---- checking what was written --------------------------------------------------------

def _check_written(exported: Scenario, resolved: dict[str, ResolvedFMU], path: Path) -> None:
    """The archive read back is `exported` (its FMUs accept what it declares; the same values,
    an Enumeration's name as its value, a file as its bytes) and fmpy finds it valid against
    the SSP 1.0 schemas; UsvCosimError otherwise."""
    back = parse_scenario({"system": path.name}, path=path)
    back_resolved = check_scenario(back)

    def values(scenario: Scenario, fmus: dict[str, ResolvedFMU]) -> list[dict]:
        out = []
        for s in scenario.fmus:
            variables = fmi.variables(fmus[s.name].description)
            contents = _file_contents(s, fmus[s.name].path)
            out.append({k: v if isinstance(v, bytes) else fmi.typed_value(variables[k], v, k)
                        for k, v in contents.items()})
        return out
    def instances(scenario: Scenario, fmus: dict[str, ResolvedFMU]) -> list[tuple]:
        return [(s.name, s.role, s.mapping, s.interface or fmi.default_interface(fmus[s.name].description),
                 s.relative_tolerance) for s in scenario.fmus]
    differences = [what for what, a, b in (
        ("experiment", exported.experiment, back.experiment),
        ("instances", instances(exported, resolved), instances(back, back_resolved)),
        ("parameters", values(exported, resolved), values(back, back_resolved)),
        ("connections", exported.connections, back.connections)) if a != b]
    if differences:
        raise UsvCosimError(f"export to {path.name}: read back, the archive differs in {', '.join(differences)} "
                            "(a bug of usv-cosim export: please report it)")
    problems = fmi.validate_ssp(path)
    if problems:
        raise UsvCosimError(f"export to {path.name}: fmpy finds the archive invalid: {'; '.join(problems)}")
