"""What the SSP reader and writer say alike: the archive's names and namespaces, the SSP
types of values and their XML text, and the annotations usv-cosim reads and writes (ours,
OSP's for libcosim, OpenModelica's for OMSimulator)."""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

from orchestrator.errors import ScenarioError
from orchestrator.fmi import ScalarVariable
from orchestrator.fmi.values import INT32_MAX, INT32_MIN, Value, value_kind

SSD_NAME = "SystemStructure.ssd"
NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
    "usv": "urn:usv-cosim:ssp-annotations:1",
}
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"

# ---- the SSP types of values -------------------------------------------------------------
TYPES = ("Real", "Integer", "Boolean", "String")
PARAMETER_TYPES = (*TYPES, "Enumeration")  # ssv:Enumeration value: an item's name
# An Enumeration X bound as the ssv:Integer of its item's value, described by the item's name,
# and its String companion X + COMPANION bound to that name (`usv-cosim export`: for engines that
# apply no Enumeration) are one choice: the companion is dropped, usv-cosim applies X.
COMPANION = "_name"
# a Component's `implementation` (SSP 1.0 sec. 5.3.2) for each interface of a scenario (orchestrator/fmi/files.py
# INTERFACES); "any" leaves the choice to the engine (usv-cosim: co-simulation where the FMU has it)
IMPLEMENTATIONS = {"co_simulation": "CoSimulation", "model_exchange": "ModelExchange"}
# xs:double and xs:int (XML Schema 1.0, sec. 3.2.5 and 3.3.17): ASCII digits, no "_"
_DOUBLE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|[+-]?INF|NaN")
_INT = re.compile(r"[+-]?[0-9]+")
_XML_SPACE = " \t\r\n"

# ---- the annotations: their types and the paths to what they hold ------------------------
OSP_ANNOTATION = "com.opensimulationplatform"
OMS_ANNOTATION = "org.openmodelica"  # OMSimulator's
USV_ANNOTATION = "org.usv-cosim"
ANNOTATION = (("ssd", "Annotations"), ("ssc", "Annotation"))  # an element's annotations
OSP_STEP = (("osp", "Algorithm"), ("osp", "FixedStepAlgorithm"))  # baseStepSize
OMS_MASTER = (("oms", "Annotations"), ("oms", "SimulationInformation"), ("oms", "FixedStepMaster"))  # stepSize

for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def tag(prefix: str, name: str) -> str:
    """The ElementTree tag "{namespace}name" of `prefix:name`."""
    return f"{{{NS[prefix]}}}{name}"


def path(steps: tuple[tuple[str, str], ...]) -> str:
    """The ElementTree path of the (prefix, name) steps."""
    return "/".join(tag(*step) for step in steps)


def annotations(parent: ET.Element, kind: str) -> list[ET.Element]:
    """The ssc:Annotation elements of type `kind` in the parent's ssd:Annotations."""
    return [a for a in parent.findall(path(ANNOTATION)) if a.get("type") == kind]


def add_annotation(parent: ET.Element, kind: str) -> ET.Element:
    """A new ssc:Annotation of type `kind` in the parent's ssd:Annotations."""
    holder = parent.find(tag("ssd", "Annotations"))
    if holder is None:
        holder = ET.SubElement(parent, tag("ssd", "Annotations"))
    return ET.SubElement(holder, tag("ssc", "Annotation"), {"type": kind})


def add_path(parent: ET.Element, steps: tuple[tuple[str, str], ...], attrs: dict[str, str]) -> ET.Element:
    """The elements of the (prefix, name) steps nested under `parent`, the last with `attrs`."""
    for step in steps[:-1]:
        parent = ET.SubElement(parent, tag(*step))
    return ET.SubElement(parent, tag(*steps[-1]), attrs)


def ssp_type(var: ScalarVariable) -> str:
    """The SSP type an FMU variable is written as: its FMI 2.0 kind (fmi.value_kind), an
    Enumeration as Integer (libcosim 0.11 reads no Enumeration connectors)."""
    kind = value_kind(var)
    return "Integer" if kind == "Enumeration" else kind


def value_text(kind: str, value: Value, name: str) -> str:
    """A value as its xs:double (shortest exact repr), xs:int, xs:boolean or xs:string."""
    if kind == "Real":
        if not math.isfinite(value):
            raise ScenarioError(f"parameter {name} = {value!r}: an SSP parameter must be finite")
        return repr(float(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def parse_value(kind: str, text: str | None, at: str) -> Value:
    """A value attribute of SSP type `kind` (xs:double, xs:int, xs:boolean, xs:string; an
    Enumeration's is its item's name); ScenarioError starting with `at` otherwise."""
    if text is None:
        raise ScenarioError(f"{at} has no `value`")
    if kind in ("String", "Enumeration"):
        return text
    text = text.strip(_XML_SPACE)
    if kind == "Boolean":
        if text not in ("true", "false", "1", "0"):
            raise ScenarioError(f"{at} is Boolean: give true or false, not {text!r}")
        return text in ("true", "1")
    pattern = _INT if kind == "Integer" else _DOUBLE
    if not pattern.fullmatch(text):
        raise ScenarioError(f"{at} is {kind}: {text!r} is not "
                            f"{'an xs:int' if kind == 'Integer' else 'a number (xs:double, like -1.5e3)'}")
    value = int(text) if kind == "Integer" else float(text)
    if kind == "Integer" and not INT32_MIN <= value <= INT32_MAX:
        raise ScenarioError(f"{at} is Integer: {text} is outside the 32-bit range of xs:int")
    if kind == "Real" and not math.isfinite(value):
        raise ScenarioError(f"{at} must be finite, got {text!r}")
    return value
