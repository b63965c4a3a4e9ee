"""One helper for each validation rule of the input files (scenario, HIL tables, sweep).

Each raises `error` (a UsvCosimError subclass, ScenarioError by default) with a one-line
message that starts with `where`, names the problem and the fix.
"""
from __future__ import annotations

import difflib
import math
import sys
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path

from orchestrator.errors import ScenarioError, UsvCosimError

Value = float | int | bool | str
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1  # FMI 2.0 fmi2Integer is a C int (sec. 2.1.2)
_EXPECTED = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer",
             "Boolean": "true or false", "String": "a string"}


def load_toml(path: Path, what: str, error: type[UsvCosimError] = ScenarioError) -> dict:
    """The TOML table of the file `path`; `error` naming `what` (e.g. "scenario 'a.toml'") for a
    file that is not UTF-8 text, not valid TOML, or nested too deeply to parse."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except UnicodeDecodeError as exc:
        raise error(f"{what} is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at position {exc.start}): "
                    "give a TOML file (TOML files are UTF-8 text)") from None
    except RecursionError:
        raise error(f"{what} nests arrays or tables too deeply for the TOML parser (Python's recursion "
                    f"limit, {sys.getrecursionlimit()}): flatten it") from None
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} is not valid TOML: {exc}") from exc


def reject_unknown_keys(table: Mapping, allowed: Iterable[str], where: str,
                        error: type[UsvCosimError] = ScenarioError) -> None:
    """`error` "<where>: unknown key(s) ...; allowed: ..." if `table` has a key not in `allowed`."""
    allowed = tuple(allowed)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise error(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")


def nearest_names(name: str, names: Iterable[str]) -> str:
    """"nearest: a, b" (or "known: ..." when none is close) for a message about `name`."""
    names = sorted(set(names))
    close = difflib.get_close_matches(name, names, n=5, cutoff=0.5)
    if close:
        return f"nearest: {', '.join(close)}"
    more = f", ... ({len(names)} in all)" if len(names) > 8 else ""
    return f"known: {', '.join(names[:8]) or 'none'}{more}"


def is_number(value: object) -> bool:
    """True for an int or float (a TOML boolean is not a number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(value: object, where: str, error: type[UsvCosimError] = ScenarioError) -> float:
    """`value` as a float; `error` if it is not a number."""
    if not is_number(value):
        raise error(f"{where}: expected a number, got {value!r}")
    return float(value)


def finite(value: object, where: str, error: type[UsvCosimError] = ScenarioError) -> float:
    """`value` as a float; `error` if it is not a finite number."""
    if not is_number(value) or not math.isfinite(value):
        raise error(f"{where}: must be a finite number, got {value!r}")
    return float(value)


def positive(value: object, where: str, expected: str, error: type[UsvCosimError] = ScenarioError) -> float:
    """`value` as a float if it is a number > 0; `error` saying `expected` otherwise."""
    if not is_number(value) or not value > 0:
        raise error(f"{where} must be {expected}, got {value!r}")
    return float(value)


def scalar(value: object, where: str, error: type[UsvCosimError] = ScenarioError) -> Value:
    """`value` if it is a number, boolean or string (what an FMU variable can take)."""
    if not isinstance(value, (bool, int, float, str)):
        raise error(f"{where}: expected a number, boolean or string, got {value!r}")
    return value


def choice(value: object, options: tuple[str, ...], where: str,
           error: type[UsvCosimError] = ScenarioError) -> str:
    """`value` if it is one of the strings `options`; `error` listing them otherwise."""
    if not isinstance(value, str) or value not in options:
        raise error(f"{where}: expected one of {', '.join(map(repr, options))}, got {value!r}")
    return value


def seed(value: object, error: type[UsvCosimError] = ScenarioError, where: str = "") -> int:
    """`value` if it is an integer >= 0 (a scenario's or a sweep's `seed`)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise error(f"{where + ': ' if where else ''}'seed' must be an integer >= 0 (numpy seeds are "
                    f"non-negative), got {value!r}: give e.g. seed = 1")
    return value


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


def plain_name(value: object, where: str, error: type[UsvCosimError] = ScenarioError) -> str:
    """`value` if it is a name that can be one folder of a path (scenario and variant names
    become results folders): a non-empty string, no '/' or '\\', not '.' or '..'."""
    if (not isinstance(value, str) or not value.strip() or value in (".", "..")
            or any(c in value for c in "/\\\0")):
        raise error(f"{where} {value!r} is not a plain name: it names a results folder, so it must be a "
                    "non-empty string without '/', '\\' or '..' (e.g. \"case1_line\"); choose the folder with --out")
    return value


def steps(seconds: float, step_size: float) -> int:
    """Whole communication steps of `step_size` (s) nearest to `seconds` (s)."""
    return int(round(seconds / step_size))


def split_name(name: object, where: str, error: type[UsvCosimError] = ScenarioError) -> tuple[str, str]:
    """("instance", "variable") of "instance.variable"; `error` for anything else."""
    if not isinstance(name, str) or "." not in name:
        raise error(f"{where}: name the variable as \"instance.variable\", got {name!r}")
    instance, _, variable = name.partition(".")
    if not instance or not variable:
        raise error(f"{where}: name the variable as \"instance.variable\", got {name!r}")
    return instance, variable
