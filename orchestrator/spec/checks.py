"""One helper for each validation rule of the input files (scenario, HIL tables, sweep).

Each raises `error` (a UsvCosimError subclass, ScenarioError by default) with a one-line
message that starts with `where`, names the problem and the fix.
"""
from __future__ import annotations

import math
import sys
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path

from orchestrator.errors import ScenarioError, UsvCosimError, nearest_names  # noqa: F401 (the spec's checks)
from orchestrator.fmi.values import Value, is_number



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
