"""The values of FMU variables: a variable's type (`value_kind`, FMI 2.0 names for both
versions), an Enumeration's items, and a value checked and converted to a type (`of_type`,
`typed_value`)."""
from __future__ import annotations

import math
from collections.abc import Mapping

from fmpy.model_description import ScalarVariable

from orchestrator.errors import ScenarioError, UsvCosimError

Value = float | int | bool | str
NUMERIC = ("Real", "Integer", "Enumeration", "Boolean")
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1  # FMI 2.0 fmi2Integer is a C int (sec. 2.1.2)
_EXPECTED = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer",
             "Boolean": "true or false", "String": "a string"}
_FMI3_KINDS = {"Float32": "Real", "Float64": "Real", "Boolean": "Boolean", "String": "String",
               "Enumeration": "Enumeration", "Binary": "Binary", "Clock": "Clock"}


def is_number(value: object) -> bool:
    """True for an int or float (a TOML boolean is not a number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def of_type(kind: str, value: object, where: str, error: type[UsvCosimError] = ScenarioError,
            items: Mapping[str, int] | None = None) -> Value:
    """`value` converted to FMU variable type `kind` (Real, Integer, Enumeration, Boolean,
    String: float, int, int, bool, str); `error` if it does not fit. An Enumeration with its
    `items` ({name: value}) takes an item's name or value, and nothing else."""
    if kind == "Enumeration" and items:
        if isinstance(value, str) and value in items:
            return items[value]
        if not isinstance(value, bool) and is_number(value) and value in items.values():
            return int(value)
        listed = ", ".join(f"{name!r} ({number})" for name, number in items.items())
        raise error(f"{where} = {value!r} is not an item of the FMU's Enumeration: give one of {listed}")
    if kind == "Real" and is_number(value):
        return float(value)
    if kind in ("Integer", "Enumeration") and is_number(value) and math.isfinite(value) and int(value) == value:
        if not INT32_MIN <= value <= INT32_MAX:
            raise error(f"{where} = {value!r} is out of range: FMI {kind} values are 32-bit integers, "
                        f"from {INT32_MIN} to {INT32_MAX}; give a value in that range")
        return int(value)
    if kind == "Boolean" and isinstance(value, bool):
        return value
    if kind == "String" and isinstance(value, str):
        return value
    raise error(f"{where} is {kind}: give {_EXPECTED.get(kind, kind)}, not {value!r}")


def value_kind(var: ScalarVariable) -> str:
    """The FMI 2.0 type name of a variable of either version (Real, Integer, Enumeration,
    Boolean, String; FMI 3.0: Float32/64 are Real, [U]Int8..64 Integer; Binary, Clock and
    arrays, which the master does not exchange, as "Binary", "Clock", "Array")."""
    if getattr(var, "dimensions", None):  # (the FMI 3.0 arrays; also duck-typed variables)
        return "Array"
    return _FMI3_KINDS.get(var.type, "Integer" if "Int" in var.type else var.type)


def enumeration_items(var: ScalarVariable) -> dict[str, int]:
    """{item name: value} of an Enumeration variable (its declared type's items, FMI 2.0 and
    3.0); {} for a variable of another type."""
    declared = getattr(var, "declaredType", None)
    if value_kind(var) != "Enumeration" or declared is None:
        return {}
    return {item.name: int(item.value) for item in declared.items}


def typed_value(var: ScalarVariable, value: object, where: str, error: type[UsvCosimError] = ScenarioError):
    """`value` as the variable's type (of_type): an Enumeration takes an item's name
    (the readable form of scenario files and --set) or value and gives the value."""
    return of_type(value_kind(var), value, where, error, enumeration_items(var))
