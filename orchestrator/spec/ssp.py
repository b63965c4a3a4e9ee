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
  their element (ssv:Real -> float, Integer -> int, Boolean -> bool, String -> str);
- the Connections, each between an output and an input connector of two Components;
- a Component's usv-cosim annotation (`usv:Instance role` with `usv:Map contract variable`
  entries, written by `usv-cosim export`): its role and mapping (scenario.py); without it
  a Component named "plant" or "controller" has that role;
- DefaultExperiment startTime and stopTime; the step size from the OSP annotation
  (`osp:FixedStepAlgorithm baseStepSize`, what libcosim reads); the usv-cosim annotation
  (`usv:Experiment algorithm, t_settle`, written by `usv-cosim export`). Without it the
  algorithm is Jacobi: how libcosim and FMPy step an SSP.
Anything else that changes a run (sub-systems, system connectors, signal dictionaries,
parameter mappings or prefixes, transformations on connections) is refused with a one-line
error naming the element.

Safety: the archive is read with zipfile and xml.etree (expat: no external entities, no
DTD fetching); nothing in it is executed, and no member is extracted under its own path
(zip-slip): a Component's FMU is copied, at most MAX_FMU_BYTES, into a per-process folder
under a name of our own; an XML member is read only up to MAX_XML_BYTES.
"""
from __future__ import annotations

import atexit
import itertools
import math
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlsplit

from orchestrator.errors import ScenarioError, require_file
from orchestrator.spec import checks

SSD_NAME = "SystemStructure.ssd"
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "usv": "urn:usv-cosim:ssp-annotations:1",
}
OSP_ANNOTATION = "com.opensimulationplatform"
USV_ANNOTATION = "org.usv-cosim"
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"
TYPES = ("Real", "Integer", "Boolean", "String")
KINDS = ("input", "output", "parameter", "calculatedParameter")
MAX_XML_BYTES = 16 * 2**20
MAX_FMU_BYTES = 512 * 2**20
_CHUNK = 2**20

# Per-process copies of the archives' FMUs, keyed by (path, mtime_ns, size); removed at exit.
_copies: dict[tuple, dict[str, Path]] = {}
_folders: list[str] = []
_numbers = itertools.count()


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


def tag(prefix: str, name: str) -> str:
    """The ElementTree tag "{namespace}name" of `prefix:name`."""
    return f"{{{NS[prefix]}}}{name}"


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
        self.members = {info.filename: info for info in archive.infolist()}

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
                                f"{checks.nearest_names(name, [m for m in self.members if not m.endswith('/')])}")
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
        return root

    def _fmu(self, info: zipfile.ZipInfo, what: str) -> Path:
        """A copy of the FMU member in this process's folder for the archive (once a member)."""
        st = self.path.stat()
        copies = _copies.setdefault((str(self.path.resolve()), st.st_mtime_ns, st.st_size), {})
        if info.filename in copies:
            return copies[info.filename]
        if info.file_size > MAX_FMU_BYTES:
            raise ScenarioError(f"{self.where}: {what} {info.filename!r} is {info.file_size} bytes, more than "
                                f"the {MAX_FMU_BYTES} an FMU may have")
        if not _folders:
            _folders.append(tempfile.mkdtemp(prefix="usv-cosim-ssp-"))
        folder = Path(_folders[0]) / str(next(_numbers))
        folder.mkdir()
        target = folder / (re.sub(r"[^A-Za-z0-9._-]", "_", PurePosixPath(info.filename).name) or "model.fmu")
        size = 0
        with self.archive.open(info) as src, target.open("wb") as dst:
            while chunk := src.read(_CHUNK):
                size += len(chunk)
                if size > MAX_FMU_BYTES:
                    raise ScenarioError(f"{self.where}: {what} {info.filename!r} is larger than {MAX_FMU_BYTES} bytes")
                dst.write(chunk)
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
                 "experiment": self._experiment(root.find(tag("ssd", "DefaultExperiment"))),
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
        if c.get("implementation", "any") not in ("any", "CoSimulation"):
            raise ScenarioError(f"{self.where}: {what} asks for implementation {c.get('implementation')!r}: "
                                "usv-cosim runs FMUs as co-simulation")
        if c.get("source") is None:
            raise ScenarioError(f"{self.where}: {what} has no `source` (the FMU in the archive)")
        fmu = self._fmu(self._member(c.get("source"), f"{what} source"), f"{what} source")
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
        parameters, bound = self._bindings(c, what, name)
        fmu_entry = {"name": name, "fmu": str(fmu), "parameters": parameters}
        for annotation in c.findall(f"{tag('ssd', 'Annotations')}/{tag('ssc', 'Annotation')}"):
            ours = annotation.find(tag("usv", "Instance")) if annotation.get("type") == USV_ANNOTATION else None
            if ours is not None:
                if ours.get("role") is not None:
                    fmu_entry["role"] = ours.get("role")
                fmu_entry["mapping"] = {m.get("contract", ""): m.get("variable", "")
                                        for m in ours.findall(tag("usv", "Map"))}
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

    def _bindings(self, c: ET.Element, what: str, instance: str) -> tuple[dict, list[Declared]]:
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
        parameters, declared = {}, []
        for p in pset.findall(f"{tag('ssv', 'Parameters')}/{tag('ssv', 'Parameter')}"):
            pname = p.get("name", "")
            at = f"Parameter {pname!r} in the ParameterBinding of {what}"
            if not pname or pname in parameters:
                raise ScenarioError(f"{self.where}: {at}: a parameter needs a name, once in its set")
            values = [child for child in p if child.tag.startswith(f"{{{NS['ssv']}}}")
                      and child.tag != tag("ssv", "Annotations")]
            kind = _name(values[0].tag) if values else None
            if kind not in TYPES:
                raise ScenarioError(f"{self.where}: {at} has type {kind}; supported: ssv:{', ssv:'.join(TYPES)}")
            parameters[pname] = self._value(kind, values[0].get("value"), at)
            declared.append(Declared(instance, pname, "binding", kind, f"{self.where}: {at}"))
        return parameters, declared

    def _value(self, kind: str, text: str | None, at: str) -> checks.Value:
        """A value attribute of SSP type `kind` (xs:double, xs:int, xs:boolean, xs:string)."""
        if text is None:
            raise ScenarioError(f"{self.where}: {at} has no `value`")
        if kind == "String":
            return text
        text = text.strip()
        if kind == "Boolean":
            if text not in ("true", "false", "1", "0"):
                raise ScenarioError(f"{self.where}: {at} is Boolean: give true or false, not {text!r}")
            return text in ("true", "1")
        try:
            value = int(text) if kind == "Integer" else float(text)
        except ValueError:
            raise ScenarioError(f"{self.where}: {at} is {kind}: {text!r} is not "
                                f"{'an integer' if kind == 'Integer' else 'a number'}") from None
        if kind == "Real" and not math.isfinite(value):
            raise ScenarioError(f"{self.where}: {at} must be finite, got {text!r}")
        return value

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
                                    f"{checks.nearest_names(element, connectors)}")
            if name not in connectors[element]:
                raise ScenarioError(f"{self.where}: {at}: Component {element!r} has no Connector {name!r}; "
                                    f"{checks.nearest_names(name or '', connectors[element])}")
            kinds.append(connectors[element][name])
        if {kinds[0][0], kinds[1][0]} != {"output", "input"}:
            raise ScenarioError(f"{self.where}: {at} joins {_a(kinds[0][0])} and {_a(kinds[1][0])} connector: "
                                "a connection joins an output and an input")
        if kinds[0][1] != kinds[1][1]:
            raise ScenarioError(f"{self.where}: {at} joins {_a(kinds[0][1])} and {_a(kinds[1][1])} connector: "
                                "both ends need the same type")
        source, target = ends if kinds[0][0] == "output" else ends[::-1]
        return {"from": f"{source[0]}.{source[1]}", "to": f"{target[0]}.{target[1]}"}

    def _experiment(self, exp: ET.Element | None) -> dict[str, Any]:
        """start_time, stop_time, step_size, algorithm (jacobi unless the usv-cosim annotation
        says otherwise) and t_settle as far as the SSP gives them."""
        out: dict[str, Any] = {"algorithm": "jacobi"}
        if exp is None:
            return out
        for attr, key in (("startTime", "start_time"), ("stopTime", "stop_time")):
            if exp.get(attr) is not None:
                out[key] = self._value("Real", exp.get(attr), f"DefaultExperiment {attr}")
        for annotation in exp.findall(f"{tag('ssd', 'Annotations')}/{tag('ssc', 'Annotation')}"):
            if annotation.get("type") == OSP_ANNOTATION:
                algorithm = annotation.find(f"{tag('osp', 'Algorithm')}/{tag('osp', 'FixedStepAlgorithm')}")
                if algorithm is None or algorithm.get("baseStepSize") is None:
                    raise ScenarioError(f"{self.where}: the {OSP_ANNOTATION} annotation of DefaultExperiment "
                                        "needs osp:Algorithm/osp:FixedStepAlgorithm baseStepSize")
                out["step_size"] = self._value("Real", algorithm.get("baseStepSize"), "osp:FixedStepAlgorithm baseStepSize")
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


@atexit.register
def _cleanup() -> None:
    for folder in _folders:
        shutil.rmtree(folder, ignore_errors=True)
