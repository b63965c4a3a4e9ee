"""SSP 1.0 archives (System Structure and Parameterization, Modelica Association) read as
scenario tables: `read_ssp(path)` returns what a TOML scenario would hold (FMUs with their
parameters, connections, experiment) for `orchestrator.spec.scenario.parse_scenario`, and
what the SSP declares about each variable (`Declared`), which `orchestrator.bind` checks
against the FMUs.

Read from SystemStructure.ssd (the ssd/ssc/ssv namespaces of SSP 1.0):
- the System's Components, in document order: the instances (name, FMU `source` inside
  the archive, e.g. "resources/USVPlant.fmu");
- each Component's Connectors (name, kind, type): `Declared` entries;
- its ParameterBinding (at most one: libcosim applies only the first), an inline
  ssv:ParameterSet or a .ssv file of the archive: the instance's parameters, typed by
  their element (ssv:Real -> float, Integer -> int, Boolean -> bool, String -> str,
  Enumeration -> its item's name, str, mapped to the value by orchestrator.bind; a String
  companion that repeats the choice of an Enumeration's ssv:Integer is dropped: COMPANION); a file
  parameter (contract.FILE_PARAMETERS) names a file in the resources of the Component's FMU
  (kept: the FMU finds it) or a member of the archive (copied);
- the Connections, each between an output and an input connector of two Components;
- a Component's usv-cosim annotation (`usv:Instance role` with `usv:Map contract variable`
  entries, written by `usv-cosim export`): its role and mapping (scenario.py); without it
  a Component named "plant" or "controller" has that role;
- DefaultExperiment startTime and stopTime; the step size from the OSP annotation
  (`osp:FixedStepAlgorithm baseStepSize`, what libcosim reads) or the System's OpenModelica
  annotation (`oms:FixedStepMaster stepSize`, what OMSimulator reads; both must agree); the
  usv-cosim annotation
  (`usv:Experiment algorithm, t_settle`, written by `usv-cosim export`). Without it the
  algorithm is Jacobi: how libcosim and FMPy step an SSP.
Anything else that changes a run (sub-systems, system connectors, signal dictionaries,
parameter mappings or prefixes, transformations on connections) is refused with a one-line
error naming the element.

An element the reader does not know (a misspelled name, another namespace) is refused
wherever its meaning could matter: everywhere but inside an ssc:Annotation (CHILDREN).

Safety: the archive is read with zipfile and xml.etree (expat: no external entities, no
DTD fetching); nothing in it is executed, an archive naming a member twice is refused, and
no member is extracted under its own path (zip-slip): a Component's FMU (at most
MAX_FMU_BYTES) and the file a file parameter names (contract.FILE_PARAMETERS, at most
MAX_FILE_BYTES; it must be a member of the archive) are copied into the process's scratch
folder (orchestrator/scratch.py) under names of our own, at most MAX_ARCHIVE_BYTES
from one archive; an XML member is read only up to MAX_XML_BYTES.
"""
from __future__ import annotations

import collections
import itertools
import re
import shutil
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlsplit

import contract
from orchestrator import scratch
from orchestrator.errors import ScenarioError, nearest_names, require_file
from orchestrator.fmi.values import Value
from orchestrator.ssp.format import (ANNOTATION, COMPANION, FMU_TYPE, IMPLEMENTATIONS, NS, OMS_ANNOTATION, OMS_MASTER, OSP_ANNOTATION,
                                     OSP_STEP, PARAMETER_SET_TYPE, PARAMETER_TYPES, SSD_NAME, TYPES, USV_ANNOTATION,
                                     annotations, parse_value, path, tag)

KINDS = ("input", "output", "parameter", "calculatedParameter")
MAX_XML_BYTES = 16 * 2**20
MAX_FMU_BYTES = 512 * 2**20
MAX_FILE_BYTES = 16 * 2**20  # a file a file parameter names
MAX_ARCHIVE_BYTES = 2**30  # all that is copied out of one archive
_CHUNK = 2**20

# Per-process copies of the archives' members, keyed by (scratch folder, path, mtime_ns,
# size); they live in the process's scratch folder, removed at exit.
_copies: dict[tuple, dict[str, Path]] = {}
_numbers = itertools.count()


def _children(ns: str, *names: str) -> set[str]:
    """The ElementTree tags of `names` in the namespace of the prefix `ns`."""
    return {f"{{{NS[ns]}}}{name}" for name in names}


_VALUE_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")
# The children SSP 1.0 allows (its schemas), for every element whose children the reader
# looks at; the content of an ssc:Annotation is free.
CHILDREN = {
    "ssd:SystemStructureDescription": _children("ssd", "System", "Enumerations", "Units", "DefaultExperiment",
                                                "Annotations"),
    "ssd:System": _children("ssd", "Connectors", "ElementGeometry", "ParameterBindings", "Elements", "Connections",
                            "SignalDictionaries", "SystemGeometry", "GraphicalElements", "Annotations"),
    "ssd:Elements": _children("ssd", "Component", "SignalDictionaryReference", "System"),
    "ssd:Component": _children("ssd", "Connectors", "ElementGeometry", "ParameterBindings", "Annotations"),
    "ssd:Connectors": _children("ssd", "Connector"),
    "ssd:Connector": _children("ssc", *_VALUE_TYPES) | _children("ssd", "ConnectorGeometry", "Annotations"),
    "ssd:ParameterBindings": _children("ssd", "ParameterBinding"),
    "ssd:ParameterBinding": _children("ssd", "ParameterValues", "ParameterMapping", "Annotations"),
    "ssd:ParameterValues": _children("ssv", "ParameterSet"),
    "ssv:ParameterSet": _children("ssv", "Parameters", "Enumerations", "Units", "Annotations"),
    "ssv:Parameters": _children("ssv", "Parameter"),
    "ssv:Parameter": _children("ssv", *_VALUE_TYPES, "Annotations"),
    "ssd:Connections": _children("ssd", "Connection"),
    "ssd:Connection": _children("ssc", "LinearTransformation", "BooleanMappingTransformation",
                                "IntegerMappingTransformation", "EnumerationMappingTransformation")
                      | _children("ssd", "ConnectionGeometry", "Annotations"),
    "ssd:DefaultExperiment": _children("ssd", "Annotations"),
    **{f"{ns}:Annotations": _children("ssc", "Annotation") for ns in ("ssd", "ssv")},
}


@dataclass(frozen=True)
class Declared:
    """What an SSP says of one FMU variable: a Connector (kind input, output, parameter,
    calculatedParameter) or a bound parameter value (kind "binding"), with its SSP type
    (Real, Integer, Boolean, String); `element` names it for messages."""

    instance: str
    variable: str
    kind: str
    type: str
    element: str


@dataclass(frozen=True)
class SSPSystem:
    """An SSP read as a scenario table (the keys of a TOML scenario: name, description,
    experiment, fmus, connections) and its `declared` variables."""

    table: dict[str, Any]
    declared: tuple[Declared, ...]


def read_ssp(path: str | Path) -> SSPSystem:
    """Read an SSP archive; ScenarioError naming the file and the element otherwise."""
    path = Path(path)
    require_file(path, f"SSP archive {str(path)!r}", "give the path of a .ssp file (a zip archive)", ScenarioError)
    where = f"SSP {path.name!r}"
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ScenarioError(f"{where} is not a zip archive ({exc}): give an SSP file") from None
    with archive:
        return _Reader(path, archive, where).system()


class _Reader:
    def __init__(self, path: Path, archive: zipfile.ZipFile, where: str):
        self.path, self.archive, self.where = path, archive, where
        counts = collections.Counter(info.filename for info in archive.infolist())
        twice = sorted(name for name, n in counts.items() if n > 1)
        if twice:
            raise ScenarioError(f"{where} holds {', '.join(map(repr, twice))} more than once: tools differ in "
                                "which copy they read; rebuild the archive with one of each")
        self.members = {info.filename: info for info in archive.infolist()}
        self.copied = 0  # bytes copied out of the archive by this reader

    # ---- archive members ---------------------------------------------------------

    def _member(self, uri: str, what: str) -> zipfile.ZipInfo:
        """The archive member a relative URI (of the SSD, at the archive root) names."""
        parts = urlsplit(uri)
        name = unquote(parts.path)
        pure = PurePosixPath(name)
        if (parts.scheme or parts.netloc or not name or pure.is_absolute() or "\\" in name
                or any(p in ("..", "") for p in name.split("/"))):
            raise ScenarioError(f"{self.where}: {what} {uri!r} is not a relative path inside the archive "
                                "(like resources/Model.fmu)")
        info = self.members.get(name)
        if info is None or info.is_dir():
            raise ScenarioError(f"{self.where}: {what} {uri!r} is not in the archive; "
                                f"{nearest_names(name, [m for m in self.members if not m.endswith('/')])}")
        return info

    def _xml(self, info: zipfile.ZipInfo, root_tag: str) -> ET.Element:
        if info.file_size > MAX_XML_BYTES:
            raise ScenarioError(f"{self.where}: {info.filename} is {info.file_size} bytes, more than the "
                                f"{MAX_XML_BYTES} an SSP's XML file may have")
        with self.archive.open(info) as fh:
            data = fh.read(MAX_XML_BYTES + 1)
        if len(data) > MAX_XML_BYTES:
            raise ScenarioError(f"{self.where}: {info.filename} is larger than {MAX_XML_BYTES} bytes")
        try:
            root = ET.fromstring(data)
        except ET.ParseError as exc:
            raise ScenarioError(f"{self.where}: {info.filename} is not well-formed XML ({exc})") from None
        if root.tag != root_tag:
            raise ScenarioError(f"{self.where}: the root element of {info.filename} is {_name(root.tag)!r}, "
                                f"expected {_name(root_tag)!r} in the SSP 1.0 namespace {root_tag[1:].split('}')[0]}")
        self._known(root, info.filename)
        return root

    def _known(self, element: ET.Element, member: str) -> None:
        """ScenarioError naming the first element under `element` that SSP 1.0 does not allow
        where it is (CHILDREN), outside ssc:Annotation."""
        allowed = CHILDREN.get(_short(element.tag))
        if allowed is None:
            return
        for child in element:
            if not isinstance(child.tag, str):  # a comment or processing instruction
                continue
            if child.tag not in allowed:
                names = sorted(_short(t) for t in allowed)
                raise ScenarioError(f"{self.where}: {member}: {_short(element.tag)} holds an unknown element "
                                    f"{_short(child.tag)!r}; {nearest_names(_short(child.tag), names)} "
                                    "(fix its name or namespace; anything else goes into an ssc:Annotation)")
            self._known(child, member)

    def _copy(self, info: zipfile.ZipInfo, what: str, limit: int, kind: str) -> Path:
        """A copy of the member in this process's scratch folder (once a member), at most
        `limit` bytes (`kind` names what may have that many) and MAX_ARCHIVE_BYTES in all."""
        st = self.path.stat()
        copies = _copies.setdefault((str(scratch.process_folder()), str(self.path.resolve()), st.st_mtime_ns,
                                     st.st_size), {})
        if info.filename in copies:
            return copies[info.filename]
        if info.file_size > limit:
            raise ScenarioError(f"{self.where}: {what} {info.filename!r} is {info.file_size} bytes, more than "
                                f"the {limit} {kind} may have")
        if self.copied + info.file_size > MAX_ARCHIVE_BYTES:
            raise ScenarioError(f"{self.where}: {what} {info.filename!r} ({info.file_size} bytes) would take what "
                                f"is copied out of the archive to {self.copied + info.file_size} bytes, more than "
                                f"the {MAX_ARCHIVE_BYTES} an SSP may hold in all: share FMUs between Components "
                                "or split the system")
        folder = scratch.process_folder() / f"ssp-{next(_numbers)}"
        target = folder / (re.sub(r"[^A-Za-z0-9._-]", "_", PurePosixPath(info.filename).name) or "member")
        try:
            folder.mkdir()
            with self.archive.open(info) as src, target.open("wb") as dst:  # zipfile reads at most file_size bytes
                while chunk := src.read(_CHUNK):
                    dst.write(chunk)
        except OSError as exc:
            shutil.rmtree(folder, ignore_errors=True)
            raise ScenarioError(f"{self.where}: cannot copy {what} {info.filename!r} into {str(folder.parent)!r}: "
                                f"{scratch.tmpdir_problem(exc)}") from None
        self.copied += info.file_size
        copies[info.filename] = target
        return target

    # ---- the system --------------------------------------------------------------

    def system(self) -> SSPSystem:
        if SSD_NAME not in self.members:
            raise ScenarioError(f"{self.where} has no {SSD_NAME}: an SSP archive holds its system "
                                f"structure there")
        root = self._xml(self.members[SSD_NAME], tag("ssd", "SystemStructureDescription"))
        if not str(root.get("version", "")).startswith("1."):
            raise ScenarioError(f"{self.where}: SystemStructureDescription version {root.get('version')!r}: "
                                "usv-cosim reads SSP 1.x")
        systems = root.findall(tag("ssd", "System"))
        if len(systems) != 1:
            raise ScenarioError(f"{self.where}: {SSD_NAME} needs one ssd:System, found {len(systems)}")
        system = systems[0]
        sysname = system.get("name", "")
        self._refuse(system, [("ssd", "Connectors", "system connectors"),
                              ("ssd", "SignalDictionaries", "signal dictionaries"),
                              ("ssd", "ParameterBindings", "parameter bindings on the system")],
                     f"System {sysname!r}")
        elements = system.find(tag("ssd", "Elements"))
        children = list(elements) if elements is not None else []
        for child in children:
            if child.tag != tag("ssd", "Component"):
                raise ScenarioError(f"{self.where}: System {sysname!r} holds a {_name(child.tag)} "
                                    f"{child.get('name')!r}: only Components (FMUs) are supported; flatten the system")
        if not children:
            raise ScenarioError(f"{self.where}: System {sysname!r} has no Components")
        fmus, connectors, declared = [], {}, []
        for component in children:
            fmu, cons, decl = self._component(component, {f["name"] for f in fmus})
            fmus.append(fmu)
            connectors[fmu["name"]] = cons
            declared += decl
        connections = [self._connection(c, i, connectors) for i, c in
                       enumerate(system.findall(f"{tag('ssd', 'Connections')}/{tag('ssd', 'Connection')}"))]
        table = {"name": root.get("name") or self.path.stem, "description": system.get("description", ""),
                 "experiment": self._experiment(root.find(tag("ssd", "DefaultExperiment")), self._oms_step(system)),
                 "fmus": fmus, "connections": connections}
        return SSPSystem(table, tuple(declared))

    def _refuse(self, element: ET.Element, children: list[tuple[str, str, str]], what: str) -> None:
        for prefix, name, meaning in children:
            if element.find(tag(prefix, name)) is not None:
                raise ScenarioError(f"{self.where}: {what} has {prefix}:{name}: {meaning} are not supported")

    def _component(self, c: ET.Element, names: set[str]) -> tuple[dict, dict[str, tuple[str, str]], list[Declared]]:
        name = c.get("name", "")
        what = f"Component {name!r}"
        if not name or "." in name or name in names:
            raise ScenarioError(f"{self.where}: {what}: a Component needs a name, unique in the System, "
                                "without '.' (it prefixes the recorded columns)")
        if c.get("type", FMU_TYPE) != FMU_TYPE:
            raise ScenarioError(f"{self.where}: {what} has type {c.get('type')!r}: only FMUs ({FMU_TYPE}) are supported")
        implementation = c.get("implementation", "any")
        interfaces = {value: key for key, value in IMPLEMENTATIONS.items()}
        if implementation not in ("any", *interfaces):
            raise ScenarioError(f"{self.where}: {what} asks for implementation {implementation!r}: usv-cosim runs "
                                f"FMUs as {' or '.join(interfaces)} (or any)")
        if c.get("source") is None:
            raise ScenarioError(f"{self.where}: {what} has no `source` (the FMU in the archive)")
        fmu = self._copy(self._member(c.get("source"), f"{what} source"), f"{what} source", MAX_FMU_BYTES,
                         "an FMU")
        connectors: dict[str, tuple[str, str]] = {}
        declared = []
        for con in c.findall(f"{tag('ssd', 'Connectors')}/{tag('ssd', 'Connector')}"):
            cname, kind = con.get("name", ""), con.get("kind")
            at = f"Connector {cname!r} of {what}"
            if kind not in KINDS:
                raise ScenarioError(f"{self.where}: {at} has kind {kind!r}; supported: {', '.join(KINDS)}")
            if cname in connectors:
                raise ScenarioError(f"{self.where}: {at} is declared twice")
            kind_type = self._type(con, "ssc", at)
            connectors[cname] = (kind, kind_type)
            declared.append(Declared(name, cname, kind, kind_type, f"{self.where}: {at}"))
        parameters, bound = self._bindings(c, what, name, fmu)
        fmu_entry = {"name": name, "fmu": str(fmu), "parameters": parameters}
        if implementation != "any":
            fmu_entry["interface"] = interfaces[implementation]
        ours = [a.find(tag("usv", "Instance")) for a in annotations(c, USV_ANNOTATION)]
        ours = [instance for instance in ours if instance is not None]
        if len(ours) > 1:
            raise ScenarioError(f"{self.where}: {what} has {len(ours)} usv:Instance annotations: give one")
        for instance in ours:
            if instance.get("role") is not None:
                fmu_entry["role"] = instance.get("role")
            fmu_entry["mapping"] = {m.get("contract", ""): m.get("variable", "")
                                    for m in instance.findall(tag("usv", "Map"))}
            if instance.get("relativeTolerance") is not None:  # the scenario's relative_tolerance
                fmu_entry["relative_tolerance"] = parse_value("Real", instance.get("relativeTolerance"),
                                                              f"{self.where}: {what}'s usv:Instance relativeTolerance")
        return fmu_entry, connectors, declared + bound

    def _type(self, element: ET.Element, prefix: str, at: str) -> str:
        """The type of a Connector: its ssc:Real, ssc:Integer, ssc:Boolean or ssc:String."""
        found = [child for child in element if child.tag.startswith(f"{{{NS[prefix]}}}")]
        if not found:
            raise ScenarioError(f"{self.where}: {at} has no type (ssc:Real, ssc:Integer, ssc:Boolean or "
                                "ssc:String): libcosim needs one")
        kind = _name(found[0].tag)
        if kind not in TYPES:
            raise ScenarioError(f"{self.where}: {at} has type {kind}; supported: {', '.join(TYPES)}")
        return kind

    def _bindings(self, c: ET.Element, what: str, instance: str, fmu: Path) -> tuple[dict, list[Declared]]:
        bindings = c.findall(f"{tag('ssd', 'ParameterBindings')}/{tag('ssd', 'ParameterBinding')}")
        if not bindings:
            return {}, []
        if len(bindings) > 1:
            raise ScenarioError(f"{self.where}: {what} has {len(bindings)} ParameterBindings: libcosim applies only "
                                "the first; merge them into one ParameterSet")
        b = bindings[0]
        if b.get("type", PARAMETER_SET_TYPE) != PARAMETER_SET_TYPE:
            raise ScenarioError(f"{self.where}: the ParameterBinding of {what} has type {b.get('type')!r}; "
                                f"supported: {PARAMETER_SET_TYPE}")
        if b.get("prefix"):
            raise ScenarioError(f"{self.where}: the ParameterBinding of {what} has prefix {b.get('prefix')!r}: "
                                "prefixes are not supported; name the variables in full")
        self._refuse(b, [("ssd", "ParameterMapping", "parameter mappings")], f"the ParameterBinding of {what}")
        if b.get("source") is not None:
            source = self._member(b.get("source"), f"the ParameterBinding source of {what}")
            pset = self._xml(source, tag("ssv", "ParameterSet"))
        else:
            pset = b.find(f"{tag('ssd', 'ParameterValues')}/{tag('ssv', 'ParameterSet')}")
            if pset is None:
                raise ScenarioError(f"{self.where}: the ParameterBinding of {what} has neither a `source` nor an "
                                    "inline ssd:ParameterValues/ssv:ParameterSet")
        parameters, declared, described = {}, [], {}
        for p in pset.findall(f"{tag('ssv', 'Parameters')}/{tag('ssv', 'Parameter')}"):
            pname = p.get("name", "")
            at = f"Parameter {pname!r} in the ParameterBinding of {what}"
            if not pname or pname in parameters:
                raise ScenarioError(f"{self.where}: {at}: a parameter needs a name, once in its set")
            values = [child for child in p if child.tag.startswith(f"{{{NS['ssv']}}}")
                      and child.tag != tag("ssv", "Annotations")]
            kind = _name(values[0].tag) if values else None
            if kind not in PARAMETER_TYPES:
                raise ScenarioError(f"{self.where}: {at} has type {kind}; supported: "
                                    f"ssv:{', ssv:'.join(PARAMETER_TYPES)}")
            parameters[pname] = self._value(kind, values[0].get("value"), at)
            if pname in contract.FILE_PARAMETERS and kind == "String" and parameters[pname]:
                parameters[pname] = self._file_parameter(parameters[pname], at, fmu)
            declared.append(Declared(instance, pname, "binding", kind, f"{self.where}: {at}"))
            if kind == "Integer" and p.get("description"):
                described[pname] = p.get("description")
        for pname in [n for n in parameters if n.endswith(COMPANION) and described.get(n[:-len(COMPANION)])]:
            if parameters[pname] == described[pname[:-len(COMPANION)]]:  # the same choice twice: keep one
                del parameters[pname]
                declared = [d for d in declared if d.variable != pname]
        return parameters, declared

    def _file_parameter(self, uri: str, at: str, fmu: Path) -> str:
        """What a file parameter names, inside the archive: a file in the resources of the
        Component's FMU (its resources/<value>, which the FMU finds itself: the value is kept),
        else the path of the copy of an archive member (a relative path inside the archive,
        like resources/route.csv). An archive names no file outside itself."""
        pure = PurePosixPath(uri)
        if not (pure.is_absolute() or ".." in pure.parts or "\\" in uri or urlsplit(uri).scheme) \
                and uri not in self.members:
            with zipfile.ZipFile(fmu) as z:
                if f"resources/{pure}" in z.namelist():
                    return uri
        info = self._member(uri, f"{at} names the file")
        return str(self._copy(info, f"{at} names the file", MAX_FILE_BYTES, "a file parameter's file"))

    def _value(self, kind: str, text: str | None, at: str) -> Value:
        """A value attribute of SSP type `kind` (format.parse_value)."""
        return parse_value(kind, text, f"{self.where}: {at}")

    def _connection(self, c: ET.Element, i: int, connectors: dict[str, dict[str, tuple[str, str]]]) -> dict:
        ends = [(c.get("startElement"), c.get("startConnector")), (c.get("endElement"), c.get("endConnector"))]
        at = f"Connection {ends[0][0]}.{ends[0][1]} -> {ends[1][0]}.{ends[1][1]}"
        if any(element is None for element, _ in ends):
            raise ScenarioError(f"{self.where}: {at}: connections to the System's own connectors are not supported; "
                                "connect two Components")
        self._refuse(c, [(prefix, name, "transformations on connections") for prefix in ("ssc", "ssd") for name in
                         ("LinearTransformation", "BooleanMappingTransformation", "IntegerMappingTransformation",
                          "EnumerationMappingTransformation")], at)
        kinds = []
        for element, name in ends:
            if element not in connectors:
                raise ScenarioError(f"{self.where}: {at}: no Component {element!r}; "
                                    f"{nearest_names(element, connectors)}")
            if name not in connectors[element]:
                raise ScenarioError(f"{self.where}: {at}: Component {element!r} has no Connector {name!r}; "
                                    f"{nearest_names(name or '', connectors[element])}")
            kinds.append(connectors[element][name])
        if {kinds[0][0], kinds[1][0]} != {"output", "input"}:
            raise ScenarioError(f"{self.where}: {at} joins {_a(kinds[0][0])} and {_a(kinds[1][0])} connector: "
                                "a connection joins an output and an input")
        if kinds[0][1] != kinds[1][1]:
            raise ScenarioError(f"{self.where}: {at} joins {_a(kinds[0][1])} and {_a(kinds[1][1])} connector: "
                                "both ends need the same type")
        source, target = ends if kinds[0][0] == "output" else ends[::-1]
        return {"from": f"{source[0]}.{source[1]}", "to": f"{target[0]}.{target[1]}"}

    def _oms_step(self, system: ET.Element) -> float | None:
        """The step size (s) of the System's OpenModelica annotation, if it has one."""
        for annotation in annotations(system, OMS_ANNOTATION):
            master = annotation.find(path(OMS_MASTER))
            if master is not None and master.get("stepSize") is not None:
                return self._value("Real", master.get("stepSize"), "oms:FixedStepMaster stepSize")
        return None

    def _experiment(self, exp: ET.Element | None, oms_step: float | None) -> dict[str, Any]:
        """start_time, stop_time, step_size (the OSP annotation's, else `oms_step`; both must
        agree), algorithm (jacobi unless the usv-cosim annotation says otherwise) and t_settle
        as far as the SSP gives them."""
        out: dict[str, Any] = {"algorithm": "jacobi"}
        if oms_step is not None:
            out["step_size"] = oms_step
        if exp is None:
            return out
        for attr, key in (("startTime", "start_time"), ("stopTime", "stop_time")):
            if exp.get(attr) is not None:
                out[key] = self._value("Real", exp.get(attr), f"DefaultExperiment {attr}")
        for annotation in exp.findall(path(ANNOTATION)):
            if annotation.get("type") == OSP_ANNOTATION:
                algorithm = annotation.find(path(OSP_STEP))
                if algorithm is None or algorithm.get("baseStepSize") is None:
                    raise ScenarioError(f"{self.where}: the {OSP_ANNOTATION} annotation of DefaultExperiment "
                                        "needs osp:Algorithm/osp:FixedStepAlgorithm baseStepSize")
                step = self._value("Real", algorithm.get("baseStepSize"), "osp:FixedStepAlgorithm baseStepSize")
                if oms_step is not None and step != oms_step:
                    raise ScenarioError(f"{self.where}: osp:FixedStepAlgorithm baseStepSize {step!r} s and "
                                        f"oms:FixedStepMaster stepSize {oms_step!r} s differ: engines would step "
                                        "differently; give both the same step size")
                out["step_size"] = step
            elif annotation.get("type") == USV_ANNOTATION:
                ours = annotation.find(tag("usv", "Experiment"))
                if ours is not None and ours.get("algorithm") is not None:
                    out["algorithm"] = ours.get("algorithm")
                if ours is not None and ours.get("t_settle") is not None:
                    out["t_settle"] = self._value("Real", ours.get("t_settle"), "usv:Experiment t_settle")
        return out


def _a(word: str) -> str:
    """`word` with its indefinite article ("an output", "a Real")."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _name(qualified: str) -> str:
    """The local name of an ElementTree tag "{namespace}name"."""
    return qualified.rpartition("}")[2]


def _short(qualified: str) -> str:
    """An ElementTree tag as "prefix:name" for the namespaces of NS, else as it is."""
    namespace, _, name = qualified[1:].partition("}") if qualified.startswith("{") else ("", "", qualified)
    prefix = next((p for p, uri in NS.items() if uri == namespace), None)
    return f"{prefix}:{name}" if prefix else qualified
