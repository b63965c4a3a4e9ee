"""What a native model declares in its spec module: its variables and its capabilities.

A model's spec module (fmus/build/native_models/<name>.py) defines `MODEL =
ModelSpec(...)`; fmus/c/models/<Name>/ holds the C sources of its equations (see
fmus/c/fmu/model.h). Value references are the positions in `ModelSpec.variables`
(0, 1, ...), the derivatives of the continuous states following the declared variables;
FMI 3.0 adds the independent variable `time` after them.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

from fmus.runtime.guard import UNITS as PYTHON_UNITS

# FMI 2.0 names; FMI 3.0: Float64, Int32, Boolean, String, Enumeration (an int32_t in the instance)
TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
# SI base-unit exponents of every unit a native FMU may declare (the Python FMUs' table, plus
# the units of the state derivatives).
UNITS: dict[str, dict[str, int]] = {
    **PYTHON_UNITS, "rad/s2": {"rad": 1, "s": -2},
    # hydrodynamic derivatives and actuator rates of USVPlantHiFi
    "kg.m": {"kg": 1, "m": 1}, "kg/m": {"kg": 1, "m": -1}, "kg.s/m2": {"kg": 1, "m": -2, "s": 1},
    "kg.m/s": {"kg": 1, "m": 1, "s": -1}, "N/s": {"kg": 1, "m": 1, "s": -3}, "N.m/s": {"kg": 1, "m": 2, "s": -3},
}
DERIVATIVE_UNITS = {"m": "m/s", "rad": "rad/s", "m/s": "m/s2", "rad/s": "rad/s2"}  # others: no unit
STRING_CAPACITY = 255  # bytes of a String variable unless it says otherwise (the instance holds them)
LIMIT_OPS = (">", ">=", "<", "<=")
LIMIT_PHASES = ("always", "initialization", "running")


@dataclass(frozen=True)
class Variable:
    """One scalar variable. `start` is required for parameters and inputs; outputs and locals
    are calculated. `max_length` (String only) is the longest value, in bytes, it can hold.
    An Enumeration names its type (`declared_type`) and its `items` ((name, value) pairs); its
    start is an item's value. `limits` (Real parameters): (op, bound, why, phase) tuples, the
    range the generated validator `model_check_limits` checks (fmus/models/usv_plant.py says how)."""

    name: str
    type: str
    causality: str
    variability: str
    description: str
    start: float | int | bool | str | None = None
    unit: str | None = None
    initial: str | None = None
    max_length: int = STRING_CAPACITY
    declared_type: str | None = None
    items: tuple[tuple[str, int], ...] = ()
    limits: tuple[tuple[str, float, str, str], ...] = ()

    @property
    def c_name(self) -> str:
        """The field of the C struct ModelVariables that holds it: der(x) -> der_x."""
        name = re.sub(r"^der\((.*)\)$", r"der_\1", self.name)
        return re.sub(r"\W", "_", name)


@dataclass(frozen=True)
class ModelSpec:
    """A native model: identifier, description, variables, continuous states (names of Real
    variables, ME and the built-in CS integrator integrate them), interfaces."""

    name: str
    description: str
    variables: tuple[Variable, ...]
    states: tuple[str, ...] = ()
    model_exchange: bool = True
    co_simulation: bool = True
    author: str = "usv-cosim"
    # {NAME: number or tuple of numbers}: #define MODEL_NAME in model_variables.h (a tuple: its
    # initialiser {a, b, ...} and MODEL_NAME_LENGTH)
    constants: dict = field(default_factory=dict)
    default_experiment: dict = field(default_factory=lambda: {"startTime": 0.0, "stopTime": 10.0, "stepSize": 0.1})

    def __post_init__(self):
        object.__setattr__(self, "variables", tuple(self.variables) + tuple(self._derivatives()))
        self._check()

    def _derivatives(self):
        by_name = {v.name: v for v in self.variables}
        for name in self.states:
            state = by_name.get(name)
            if state is None or state.type != "Real":
                raise ValueError(f"{self.name}: state {name!r} is not a Real variable of the model")
            unit = DERIVATIVE_UNITS.get(state.unit) if state.unit else None
            yield Variable(f"der({name})", "Real", "local", "continuous", f"time derivative of {name}", unit=unit)

    def _check(self) -> None:
        seen_names, seen_c = set(), set()
        if self.model_exchange and not self.states:
            raise ValueError(f"{self.name}: model exchange needs continuous states")
        if self.states and not {"SEQUENCE", "MAX_HALVINGS"} <= set(self.constants):
            raise ValueError(f"{self.name}: a model with continuous states gives the integrator's SEQUENCE and "
                             "MAX_HALVINGS in constants (as the plants do: fmus/models/usv_plant.py, INTEGRATOR)")
        for v in self.variables:
            where = f"{self.name}.{v.name}"
            if v.name in seen_names or v.c_name in seen_c:
                raise ValueError(f"{where}: declared twice (or its C name {v.c_name} clashes)")
            seen_names.add(v.name)
            seen_c.add(v.c_name)
            if v.type not in TYPES or v.causality not in CAUSALITIES or v.variability not in VARIABILITIES:
                raise ValueError(f"{where}: type/causality/variability {v.type}/{v.causality}/{v.variability} "
                                 f"not one of {TYPES} / {CAUSALITIES} / {VARIABILITIES}")
            if v.unit is not None and v.unit not in UNITS:
                raise ValueError(f"{where}: unit {v.unit!r} not defined in fmus.build.spec.UNITS; add it there")
            if v.causality in ("parameter", "input") and v.start is None:
                raise ValueError(f"{where}: a {v.causality} needs a start value")
            if v.type == "Real" and v.start is not None and not math.isfinite(v.start):
                raise ValueError(f"{where}: start value {v.start} is not finite")
            if v.type == "String" and (v.causality != "parameter" or v.variability != "fixed"):
                raise ValueError(f"{where}: String variables must be fixed parameters (the instance keeps "
                                 "them in fixed buffers set before initialisation)")
            if v.type == "Enumeration" and not (v.declared_type and v.items and v.start in dict(v.items).values()):
                raise ValueError(f"{where}: an Enumeration needs a declared_type, items and an item's value as start")
            if v.type == "String" and len(str(v.start).encode()) > v.max_length:
                raise ValueError(f"{where}: start value longer than max_length = {v.max_length}")
            for op, bound, why, phase in v.limits:
                if v.type != "Real" or v.causality != "parameter":
                    raise ValueError(f"{where}: only Real parameters have limits")
                if op not in LIMIT_OPS or phase not in LIMIT_PHASES or not math.isfinite(bound) or '"' in why:
                    raise ValueError(f"{where}: limit ({op!r}, {bound}, {why!r}, {phase!r}) needs an op of "
                                     f"{LIMIT_OPS}, a finite bound, a why without '\"' and a phase of {LIMIT_PHASES}")

    @property
    def enumeration_types(self) -> dict[str, tuple[tuple[str, int], ...]]:
        """{declared type: its items} of the Enumeration variables (one definition a type)."""
        out: dict[str, tuple[tuple[str, int], ...]] = {}
        for v in self.variables:
            if v.type == "Enumeration" and out.setdefault(v.declared_type, v.items) != v.items:
                raise ValueError(f"{self.name}.{v.name}: type {v.declared_type} has other items elsewhere")
        return out

    @property
    def state_variables(self) -> list[Variable]:
        by_name = {v.name: v for v in self.variables}
        return [by_name[s] for s in self.states]

    def index(self, name: str) -> int:
        """Value reference (= position) of variable `name`."""
        for i, v in enumerate(self.variables):
            if v.name == name:
                return i
        raise KeyError(f"{self.name} has no variable {name!r}")


def pythonfmu_variables(slave_class, **overrides) -> list[Variable]:
    """The variables of a pythonfmu slave class, as its modelDescription.xml declares them
    (same order, names, types, causality, variability, start values, units, descriptions):
    a native model built from this list offers exactly the Python FMU's interface.

    overrides: {name: dict of Variable fields} to change (e.g. a String's max_length).
    """
    root = slave_class(instance_name="native_spec").to_xml()
    types = {t.get("name"): tuple((item.get("name"), int(item.get("value"))) for item in t.find("Enumeration"))
             for t in root.iterfind("TypeDefinitions/SimpleType")}
    out = []
    for sv in root.find("ModelVariables"):
        typed = next(iter(sv))
        kind = typed.tag
        start = typed.get("start")
        if start is not None:
            start = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": lambda s: s == "true",
                     "String": str}[kind](start)
        declared = typed.get("declaredType") if kind == "Enumeration" else None
        variable = Variable(name=sv.get("name"), type=kind, causality=sv.get("causality", "local"),
                            variability=sv.get("variability", "continuous"), description=sv.get("description", ""),
                            start=start, unit=typed.get("unit"), initial=sv.get("initial"),
                            declared_type=declared, items=types.get(declared, ()))
        out.append(replace(variable, **overrides.get(variable.name, {})))
    unknown = set(overrides) - {v.name for v in out}
    if unknown:
        raise ValueError(f"{slave_class.__name__} has no variables {sorted(unknown)}")
    return out
