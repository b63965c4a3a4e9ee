"""Declared limits of configuration fields: their metadata, the one check loop, its messages.

A field says what it does, its unit and its single-field limits in its metadata (`declare`):
a lower and an upper bound (`low`, `high`, each closed unless `low_open`/`high_open`), or the
items it must be one of, and why (`reason`). Its default says the rest (`kind`): a number is always finite, an int
default makes it an integer, a tuple's limits hold for every entry. `check(obj, axes)` checks
every field of a dataclass instance, in field order, and raises ValueError with the message of
the first refusal; the relational checks (one field against another) stay with their class.

The messages are built by `refusal`, `entry_refusal` and `item_refusal` from text for the value,
so that the native controller's validator is generated from the same functions
(fmus/build/controller_table.py calls them with printf conversions for the values), and both
languages say the same.
"""
from __future__ import annotations

import dataclasses
import math
from numbers import Integral, Real


def declare(description: str, unit: str | tuple | None = None, *, low: float | None = None,
            high: float | None = None, low_open: bool = False, high_open: bool = False,
            items: tuple[str, ...] | None = None, reason: str | None = None) -> dict:
    """Field metadata: what the value does, its unit (one per entry for a tuple), its limits, and
    why they are where they are (`reason`, said in the message refusing a value)."""
    return {"description": description, "unit": unit, "low": low, "high": high, "low_open": low_open,
            "high_open": high_open, "items": items, "reason": reason}


def number_text(x: float) -> str:
    """A limit as the messages write it: 200, 0, 1e-12, 100."""
    return str(x) if isinstance(x, Integral) else f"{x:g}"


def requirement(meta: dict, integer: bool) -> str:
    """What the limits ask, as a message says it: 'a finite number > 0', 'an integer in [1, 200]'."""
    kind = "an integer" if integer else "a finite number"
    low, high = meta.get("low"), meta.get("high")
    if low is not None and high is not None:
        return (f"{kind} in {'(' if meta['low_open'] else '['}{number_text(low)}, "
                f"{number_text(high)}{')' if meta['high_open'] else ']'}")
    if low is not None:
        return f"{kind} {'>' if meta['low_open'] else '>='} {number_text(low)}"
    if high is not None:
        return f"{kind} {'<' if meta['high_open'] else '<='} {number_text(high)}"
    return kind


def refusal(name: str, value_text: str, meta: dict, integer: bool) -> str:
    """The message refusing the scalar field `name` at the value written `value_text`."""
    reason = f" ({meta['reason']})" if meta.get("reason") else ""
    return f"{name} = {value_text}: must be {requirement(meta, integer)}{reason}"


def entry_refusal(name: str, tuple_text: str, axis: str, entry_text: str, meta: dict) -> str:
    """The message refusing the tuple field `name` (written `tuple_text`) for its `axis` entry."""
    return f"{name} = {tuple_text}: every entry must be {requirement(meta, False)}, the {axis} entry is {entry_text}"


def item_refusal(name: str, value_text: str, items_text: str) -> str:
    """The message refusing the choice `name` at a value that is none of its items."""
    return f"{name} = {value_text} is unknown; use one of {items_text}"


def within(value: float, meta: dict, integer: bool) -> bool:
    """True if the number `value` meets the limits of `meta`: finite, an integer if asked, the bounds."""
    if not math.isfinite(value) or (integer and value != int(value)):
        return False
    low, high = meta.get("low"), meta.get("high")
    if low is not None and not (value > low if meta["low_open"] else value >= low):
        return False
    return high is None or (value < high if meta["high_open"] else value <= high)


def kind(f: dataclasses.Field) -> str | None:
    """What the check loop checks of a field, from its default: "items" (a choice), "integer",
    "real", "tuple" (of Reals), or None (a switch, a record)."""
    if f.metadata.get("items") is not None:
        return "items"
    default = f.default
    if isinstance(default, bool):
        return None
    if isinstance(default, Integral):
        return "integer"
    if isinstance(default, Real):
        return "real"
    if isinstance(default, tuple):
        return "tuple"
    return None


def check(obj, axes: dict[int, tuple[str, ...]]) -> None:
    """Check every declared field of the dataclass `obj` against its limits, in field order;
    tuples become tuples of floats (of their default's length), integers ints. ValueError with
    the message of the first refusal. `axes`: {tuple length: the names of its entries}."""
    for f in dataclasses.fields(obj):
        what, meta, value = kind(f), f.metadata, getattr(obj, f.name)
        if what == "items":
            if value not in meta["items"]:
                raise ValueError(item_refusal(f.name, repr(value), ", ".join(meta["items"])))
        elif what == "tuple":
            n = len(f.default)
            try:  # numbers only: float() would also take "1.5" and True
                numbers = not isinstance(value, str) and all(isinstance(v, Real) and not isinstance(v, bool)
                                                              for v in value)
                value = tuple(float(v) for v in value) if numbers else None
            except TypeError:
                value = None
            if value is None or len(value) != n:
                raise ValueError(f"{f.name} = {getattr(obj, f.name)!r}: must hold {n} numbers, one per entry of "
                                 f"{', '.join(axes[n])}")
            for axis, entry in zip(axes[n], value):
                if not within(entry, meta, False):
                    raise ValueError(entry_refusal(f.name, repr(value), axis, repr(entry), meta))
            setattr(obj, f.name, value)
        elif what in ("integer", "real"):
            integer = what == "integer"
            if isinstance(value, bool) or not isinstance(value, Real):
                raise ValueError(f"{f.name} = {value!r} is not a number: must be {requirement(meta, integer)}")
            try:
                good = within(value, meta, integer)
            except OverflowError:  # an int beyond a float's range (10**400) is beyond every limit
                good = False
            if not good:
                integral = integer and (isinstance(value, Integral) or (math.isfinite(value) and value == int(value)))
                text = str(int(value)) if integral else repr(value if integer else float(value))
                raise ValueError(refusal(f.name, text, meta, integer))
            if integer:
                setattr(obj, f.name, int(value))
