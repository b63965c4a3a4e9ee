"""A DCP slave description (dcpSlaveDescription XML, DCP 1.0 sec. 4) read into what the master
needs: the slave's uuid and name, its operating modes and time resolutions, its UDP control
address, and its variables as the master's checks see an FMU's (`name`, `valueReference`,
`causality` input/output/parameter, `variability`, `type` as the data type's name, `start`).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from orchestrator.errors import ScenarioError, require_file
from orchestrator.dcp.pdu import DATA_TYPES

_CAUSALITIES = {"Input": "input", "Output": "output", "Parameter": "parameter"}
_OP_MODES = {"HardRealTime": "HRT", "SoftRealTime": "SRT", "NonRealTime": "NRT"}


@dataclass(frozen=True)
class Variable:
    """A variable of the slave, named as an FMU's model variable is for the master's checks."""

    name: str
    valueReference: int
    causality: str
    type: str                 # the DCP data type: Float64, Int32, UInt8, String, ...
    variability: str = "continuous"
    start: object = None
    description: str = ""
    steps: tuple[int, int] = (1, 1)  # an output's steps per communication (min, max; fixedSteps: default twice)


@dataclass(frozen=True)
class SlaveDescription:
    """What the master reads of a slave description (modelName and modelVariables as an FMU's
    model description names them, for orchestrator.bind's checks)."""

    path: Path
    modelName: str
    uuid: str
    op_modes: tuple[str, ...]
    resolutions: tuple[Fraction, ...]      # s, the fixed resolutions offered
    resolution_ranges: tuple[tuple[Fraction, Fraction], ...] = ()  # s, (finest, coarsest)
    control: tuple[str, int] | None = None  # UDP_IPv4 Control host, port
    modelVariables: tuple[Variable, ...] = field(default_factory=tuple)
    fmiVersion: str = "DCP 1.0"

    def time_resolution(self, step: float) -> tuple[int, int, int]:
        """(numerator, denominator, steps): a resolution the slave offers and the whole number
        of its ticks that makes one communication step of `step` s, which every output allows
        (its fixedSteps/defaultSteps or minSteps..maxSteps); ScenarioError otherwise."""
        h = Fraction(step).limit_denominator(1_000_000)
        outs = [v.steps for v in self.modelVariables if v.causality == "output"] or [(1, 2**32 - 1)]
        lo, hi = max(o[0] for o in outs), min(o[1] for o in outs)
        for res in self.resolutions:
            n = h / res
            if n.denominator == 1 and lo <= n <= hi:
                return res.numerator, res.denominator, int(n)
        for n in range(lo, min(hi, 10_000) + 1):
            if any(fine <= h / n <= coarse for fine, coarse in self.resolution_ranges):
                return (h / n).numerator, (h / n).denominator, n
        offered = ", ".join([f"{r.numerator}/{r.denominator} s" for r in self.resolutions]
                            + [f"{a.numerator}/{a.denominator} to {b.numerator}/{b.denominator} s"
                               for a, b in self.resolution_ranges]) or "none"
        steps = f"{lo}" if lo == hi else f"{lo} to {hi}"
        raise ScenarioError(f"DCP slave {self.modelName!r} ({self.path.name}): the step size {step:g} s is not "
                            f"{steps} tick(s) of a time resolution it offers ({offered}), the steps its outputs "
                            "allow (their fixedSteps/defaultSteps or minSteps/maxSteps; DCP's default: one tick): "
                            "give a step size of that many ticks, or a slave description that allows the step")


def _number(text: str | None, kind: str):
    if text is None:
        return None
    if kind == "String":
        return text
    fmt = DATA_TYPES[kind][1]
    return float(text) if fmt in "fd" else int(text)


def read_slave_description(path: str | Path) -> SlaveDescription:
    """Read the slave description at `path`; ScenarioError naming the file and the problem."""
    path = Path(path)
    require_file(path, f"DCP slave description {str(path)!r}",
                 "give the .xml file the slave provides (usv-target prints its path): `slave_description` in "
                 "the scenario, or --set <instance>.slave_description=PATH", ScenarioError)
    where = f"DCP slave description {str(path)!r}"
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ScenarioError(f"{where}: not well-formed XML ({exc})") from None
    if root.tag != "dcpSlaveDescription":
        raise ScenarioError(f"{where}: the root element is <{root.tag}>, not <dcpSlaveDescription>")
    if root.get("dcpMajorVersion") != "1":
        raise ScenarioError(f"{where}: DCP version {root.get('dcpMajorVersion')}.{root.get('dcpMinorVersion')}; "
                            "usv-cosim's master speaks DCP 1.0")
    name, uid = root.get("dcpSlaveName", path.stem), root.get("uuid", "")
    op = root.find("OpMode")
    op_modes = tuple(_OP_MODES[c.tag] for c in (op if op is not None else []) if c.tag in _OP_MODES)
    resolutions, ranges = [], []
    for res in root.iterfind("TimeRes/Resolution"):
        resolutions.append(Fraction(int(res.get("numerator", "1")), int(res.get("denominator", "1000"))))
    for rng in root.iterfind("TimeRes/ResolutionRange"):  # numeratorFrom/denominator to numeratorTo/denominator
        denominator = int(rng.get("denominator", "1000"))
        ranges.append((Fraction(int(rng.get("numeratorFrom", "1")), denominator),
                       Fraction(int(rng.get("numeratorTo", "1")), denominator)))
    control = root.find("TransportProtocols/UDP_IPv4/Control")
    address = (control.get("host", ""), int(control.get("port", "0"))) if control is not None else None
    variables = []
    for var in root.iterfind("Variables/Variable"):
        vname = var.get("name", "")
        kinds = [c for c in var if c.tag in _CAUSALITIES]
        if not vname or not kinds or len(kinds[0]) == 0:
            raise ScenarioError(f"{where}: variable {vname!r} has no Input, Output or Parameter with a data type")
        typed = kinds[0][0]
        kind = typed.tag.replace("Uint", "UInt")
        if kind not in DATA_TYPES:
            raise ScenarioError(f"{where}: variable {vname!r} is of type {typed.tag}; the master exchanges "
                                f"{', '.join(DATA_TYPES)}")
        try:
            start = _number(typed.get("start"), kind)
            vr = int(var.get("valueReference", ""))
            int(kinds[0].get("defaultSteps", "1")), int(kinds[0].get("minSteps", "1"))
        except ValueError as exc:
            raise ScenarioError(f"{where}: variable {vname!r}: {exc}") from None
        causality = _CAUSALITIES[kinds[0].tag]
        variability = var.get("variability", "tunable" if causality == "parameter" else "continuous")
        element = kinds[0]
        if element.get("fixedSteps", "true") == "true":
            steps = (int(element.get("defaultSteps", "1")),) * 2
        else:
            steps = (int(element.get("minSteps", "1")), int(element.get("maxSteps", str(2**32 - 1))))
        variables.append(Variable(vname, vr, causality, kind, variability, start, var.get("description", ""), steps))
    return SlaveDescription(path, name, uid, op_modes, tuple(resolutions), tuple(ranges), address, tuple(variables))
