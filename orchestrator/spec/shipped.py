"""The shipped scenario and sweep files (scenarios/ of the repository; in an installed wheel the
package data orchestrator/scenarios/), found by name: `usv-cosim run case1_line`.

A reference that names an existing file is that file; otherwise a bare name (`case1_line` or
`case1_line.toml`) is the shipped file of that name.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]
# an installed wheel carries them in the package; a source checkout has them beside it
SHIPPED_DIR = next((d for d in (_PACKAGE / "scenarios", _PACKAGE.parent / "scenarios") if d.is_dir()),
                   _PACKAGE / "scenarios")


def shipped() -> dict[str, Path]:
    """{name: path} of every shipped .toml file, by name."""
    return {path.stem: path for path in sorted(SHIPPED_DIR.glob("*.toml"))}


def describe(path: Path) -> tuple[str, str]:
    """(kind, one-line description) of a shipped file: kind "scenario" or "sweep"; the description
    is the scenario's `description`, or a sweep's first comment line."""
    text = path.read_text()
    data = tomllib.loads(text)
    if "axis" in data:
        first = next((line.lstrip("# ").strip() for line in text.splitlines() if line.startswith("#")), "")
        return "sweep", first
    return "scenario", str(data.get("description", ""))


def companions(path: Path) -> list[Path]:
    """The shipped files `path` reads: a sweep's base scenario (its `scenario` key)."""
    data = tomllib.loads(path.read_text())
    base = path.parent / str(data.get("scenario", "")) if "axis" in data else None
    return [base] if base is not None and base.is_file() else []


def find(ref: str | Path) -> Path:
    """The file `ref` names: itself if it exists, else the shipped file of that bare name, else
    `ref` unchanged (the caller's file check then names what is missing)."""
    path = Path(ref)
    if path.exists() or path.parent != Path("."):
        return path
    return shipped().get(path.name.removesuffix(".toml"), path)
