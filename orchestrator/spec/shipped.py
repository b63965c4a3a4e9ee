"""The shipped scenario and sweep files (scenarios/ of the repository; in an installed wheel the
package data orchestrator/scenarios/), found by name: `usv-cosim run case1_line`.

A reference that names an existing file is that file; otherwise a bare name (`case1_line` or
`case1_line.toml`) is the shipped file of that name.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

import contract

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
    """The shipped files `path` reads, in its folder or below: a sweep's base scenario (its `scenario`
    key) and the files named by a file parameter (contract.FILE_PARAMETERS: trajectory_file) of the
    scenario, of its variants or of the sweep's axes and [set], each relative to the scenario's
    folder as the run looks them up."""
    data = tomllib.loads(path.read_text())
    files, scenario = [], path
    if "axis" in data:
        scenario = path.parent / str(data.get("scenario", ""))
        if not scenario.is_file():
            return []
        files.append(scenario)
        names = [value for key, value in data.get("set", {}).items() if key.split(".")[-1] in contract.FILE_PARAMETERS]
        for axis in data["axis"]:
            swept = [axis["parameter"]] if "parameter" in axis else axis.get("parameters", [])
            if any(str(name).split(".")[-1] in contract.FILE_PARAMETERS for name in swept):
                values = axis.get("values", [])
                names += [v for value in values for v in (value if isinstance(value, list) else [value])]
        data = tomllib.loads(scenario.read_text())
    else:
        names = []
    names += _file_parameters(data)
    for name in dict.fromkeys(n for n in names if isinstance(n, str)):
        waypoints = scenario.parent / name
        if waypoints.is_file() and waypoints.resolve().is_relative_to(path.parent.resolve()):
            files.append(waypoints)
    return files


def _file_parameters(data) -> list:
    """Every value of a file parameter's key anywhere in a scenario's TOML table."""
    if isinstance(data, dict):
        return [v for key, value in data.items()
                for v in ([value] if key in contract.FILE_PARAMETERS else _file_parameters(value))]
    if isinstance(data, list):
        return [v for item in data for v in _file_parameters(item)]
    return []


def find(ref: str | Path) -> Path:
    """The file `ref` names: itself if it exists, else the shipped file of that bare name, else
    `ref` unchanged (the caller's file check then names what is missing)."""
    path = Path(ref)
    if path.exists() or path.parent != Path("."):
        return path
    return shipped().get(path.name.removesuffix(".toml"), path)
