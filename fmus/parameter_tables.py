"""The docs' parameter tables, generated from the model declarations (fmus/models/):

    python -m fmus.parameter_tables            # rewrite them in docs/
    python -m fmus.parameter_tables --check    # exit 1 naming each table that is not current

A table sits in its page between the lines `<!-- generated: NAME -->` and `<!-- end: NAME -->`;
tests/test_fmu_plant.py checks that the committed ones are current.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from fmus.models import usv_plant

DOCS = Path(__file__).resolve().parents[1] / "docs"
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


TABLES = {"usv_plant_parameters": ("other_tools.md", plant_parameters)}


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
            print(f"docs/{TABLES[name][0]}: table {name} is not current; run python -m fmus.parameter_tables",
                  file=sys.stderr)
        return 1 if names else 0
    for name, (page, _) in TABLES.items():
        path = DOCS / page
        path.write_text(render(name, path.read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
