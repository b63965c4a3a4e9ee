"""The docs' parameter tables, generated from the model declarations (fmus/models/):

    python -m fmus.build.parameter_tables            # rewrite them in docs/
    python -m fmus.build.parameter_tables --check    # exit 1 naming each table that is not current

A table sits in its page between the lines `<!-- generated: NAME -->` and `<!-- end: NAME -->`;
tests/test_fmu_plant.py and tests/test_controller_declaration.py check that the committed ones
are current.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import controller
from controller import limits
from fmus.models import usv_controller, usv_plant

DOCS = Path(__file__).resolve().parents[2] / "docs"
PHASES = {"always": "", "initialization": " at initialisation", "running": " while running"}


def _cell(text: str) -> str:
    """Text as a Markdown table cell: | and * taken literally."""
    return text.replace("|", "\\|").replace("*", "\\*")


def _limits(var) -> str:
    return ", ".join(f"{limit.op} {limit.bound:g}{PHASES[limit.phase]}" for limit in var.limits) or "finite"


def plant_parameters() -> str:
    """USVPlant's parameters: name, unit, start, range, variability, description."""
    rows = ["| name | unit | default | range | variability | meaning |", "|---|---|---|---|---|---|"]
    rows += [f"| `{v.name}` | {v.unit} | {v.start:g} | {_limits(v)} | {v.variability} | {_cell(v.description)} |"
             for v in usv_plant.VARIABLES if v.causality == "parameter"]
    return "\n".join(rows)


def _value(v) -> str:
    """A start value as the table writes it."""
    if isinstance(v.start, bool):
        return "true" if v.start else "false"
    if isinstance(v.start, float):
        return f"{v.start:.6g}"
    return str(v.start) if v.start != "" else "''"


def _limit(v) -> str:
    """What the validators ask of a parameter, as the table writes it."""
    if v.items is not None:
        return ", ".join(v.items)
    if v.limits is None:
        return ""
    return limits.requirement(v.limits, v.integer).removeprefix("a finite number").strip() or "finite"


def _same(texts: list[str]) -> str:
    """One text if all are the same, else all of them."""
    return texts[0] if len(set(texts)) == 1 else ", ".join(texts)


def controller_parameters() -> str:
    """USVController's parameters but the String companions of the choices: name, unit, start,
    limits, description; a tuple field in one row."""
    rows, done = [], set()
    table = usv_controller.variables(controller)
    companions = {f"{v.name}_name" for v in table if v.type == "Enumeration"}
    for v in table:
        if v.causality != "parameter" or v.name in companions or (v.index is not None and v.field in done):
            continue
        if v.index is None:
            rows.append((f"`{v.name}`", v.unit or "", _value(v), _limit(v), v.description))
            continue
        done.add(v.field)  # a tuple: its entries in this row
        entries = [w for w in table if w.field == v.field]
        units, starts = [w.unit or "" for w in entries], [_value(w) for w in entries]
        description = v.description.rsplit(", ", 1)[0]  # without "<axis> entry"
        limit = _limit(v) and f"each {_limit(v)}"
        rows.append((" ".join(f"`{w.name}`" for w in entries), _same(units), _same(starts), limit, description))
    lines = ["| name | unit | default | limits | meaning |", "|---|---|---|---|---|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


TABLES = {"usv_plant_parameters": ("other_tools.md", plant_parameters),
          "usv_controller_parameters": ("other_tools.md", controller_parameters)}


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- generated: {name} -->\n)(.*?)(<!-- end: {name} -->)", re.S)


def render(name: str, text: str) -> str:
    """`text` (a page) with table `name` generated anew; ValueError if the page lacks its markers."""
    page, generate = TABLES[name]
    if not _pattern(name).search(text):
        raise ValueError(f"docs/{page} has no <!-- generated: {name} --> ... <!-- end: {name} --> block")
    return _pattern(name).sub(lambda m: m.group(1) + generate() + "\n" + m.group(3), text)


def stale() -> list[str]:
    """The tables whose committed text is not what the declarations generate."""
    return [name for name, (page, _) in TABLES.items()
            if render(name, (DOCS / page).read_text()) != (DOCS / page).read_text()]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only check that the committed tables are current")
    args = parser.parse_args(argv)
    if args.check:
        names = stale()
        for name in names:
            print(f"docs/{TABLES[name][0]}: table {name} is not current; run python -m fmus.build.parameter_tables",
                  file=sys.stderr)
        return 1 if names else 0
    for name, (page, _) in TABLES.items():
        path = DOCS / page
        path.write_text(render(name, path.read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
