"""Finding, extracting and describing FMUs (through fmpy only; FMUs are black boxes).

A built-in name (`USVPlant`, `USVController`) resolves to `<dir>/<name>.fmu` with `<dir>`
the environment variable `USV_COSIM_FMU_DIR` if set, else `build/fmus` of the repository.
Anything else is a path (relative paths are taken relative to the scenario's folder).
"""
from __future__ import annotations

import atexit
import difflib
import os
import shutil
import tempfile
from pathlib import Path

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2Fatal
from fmpy.model_description import ModelDescription, ScalarVariable

from orchestrator.errors import ScenarioError, require_file

BUILTIN_FMUS = ("USVPlant", "USVController")
FMU_DIR_ENV = "USV_COSIM_FMU_DIR"
REPO_ROOT = Path(__file__).resolve().parents[1]

# Per-process caches keyed by (path, mtime_ns, size): one extraction and one parsed
# model description per FMU file per process, removed when the process exits.
_extracted: dict[tuple, str] = {}
_descriptions: dict[tuple, ModelDescription] = {}


def builtin_dir() -> Path:
    """The folder holding the built-in FMUs."""
    env = os.environ.get(FMU_DIR_ENV)
    return Path(env) if env else REPO_ROOT / "build" / "fmus"


def resolve_fmu(ref: str, base_dir: Path | None = None) -> Path:
    """Absolute path of an FMU given a built-in name or a path; ScenarioError if missing."""
    if ref in BUILTIN_FMUS:
        path = builtin_dir() / f"{ref}.fmu"
        if not path.is_file():
            raise ScenarioError(
                f"built-in FMU {ref!r} not found at {path}: build it with `make fmus` "
                f"(or point {FMU_DIR_ENV} at a folder holding {ref}.fmu)"
            )
        return path
    path = Path(ref).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    require_file(path, f"FMU file {str(path)!r}", f"give an existing .fmu path or a built-in name ({', '.join(BUILTIN_FMUS)})",
                 ScenarioError)
    return path.resolve()


def _key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


def model_description(path: Path) -> ModelDescription:
    """The parsed modelDescription.xml of an FMU (cached per process)."""
    key = _key(path)
    if key not in _descriptions:
        try:
            _descriptions[key] = fmpy.read_model_description(str(path), validate=False)
        except Exception as exc:
            raise ScenarioError(f"cannot read FMU {str(path)!r} ({exc}): give an FMU file, "
                                "a zip archive holding modelDescription.xml") from exc
    md = _descriptions[key]
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        kind = f"FMI {md.fmiVersion}" + (" co-simulation" if md.coSimulation is not None else " model exchange")
        raise ScenarioError(f"FMU {str(path)!r} is an {kind} FMU: usv-cosim runs FMI 2.0 co-simulation "
                            "FMUs only (export the model as one)")
    return md


def extracted_dir(path: Path) -> str:
    """A folder holding the extracted FMU, shared by the runs of this process."""
    key = _key(path)
    if key not in _extracted:
        _extracted[key] = fmpy.extract(str(path), unzipdir=tempfile.mkdtemp(prefix="usv-cosim-fmu-"))
    return _extracted[key]


@atexit.register
def _cleanup() -> None:
    for folder in _extracted.values():
        shutil.rmtree(folder, ignore_errors=True)


class FMU2GuardedSlave(FMU2Slave):
    """fmpy's FMU2Slave that remembers in `fatal` whether any call answered fmi2Fatal.

    FMI 2.0 (sec. 2.1.3) allows no call after fmi2Fatal, not even fmi2FreeInstance, and a
    pythonfmu 0.7 FMU freed after a Python exception escaped it releases live objects (it
    crashes the process later, unless it was built with `fmus.build.entry_module_source`).
    Hosts skip terminate/freeInstance when `fatal` is set; the instance is leaked.
    (fmpy picks the FMI version by the class name, which must start with "FMU2".)
    """

    fatal = False

    def _call(self, fname: str, *args):
        try:
            return super()._call(fname, *args)
        except FMICallException as exc:
            if exc.status == fmi2Fatal:
                self.fatal = True
            raise


def variables(md: ModelDescription) -> dict[str, ScalarVariable]:
    """The model variables of an FMU by name."""
    return {v.name: v for v in md.modelVariables}


def lookup(md: ModelDescription, name: str, what: str, instance: str,
           causalities: tuple[str, ...] | None = None) -> ScalarVariable:
    """The variable `name` of an FMU, or a ScenarioError listing the nearest names.

    causalities: the causalities allowed for this use (None: any).
    """
    found = variables(md)
    candidates = [v.name for v in md.modelVariables
                  if causalities is None or v.causality in causalities]
    var = found.get(name)
    if var is None or (causalities is not None and var.causality not in causalities):
        near = difflib.get_close_matches(name, candidates, n=5, cutoff=0.4) or candidates[:8]
        kind = "/".join(causalities) if causalities else "variable"
        if var is None:
            problem = f"has no {kind} {name!r}"
        else:
            problem = f"has {name!r} with causality {var.causality!r}, not {kind}"
        raise ScenarioError(
            f"{what}: FMU instance {instance!r} ({md.modelName}) {problem}; "
            f"nearest names: {', '.join(near) or '(none)'}"
        )
    return var


def check_value(var: ScalarVariable, value, where: str):
    """`value` converted to the type of `var` (float, int, bool or str); ScenarioError if it does not fit."""
    kind = var.type
    if kind == "Real" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind in ("Integer", "Enumeration") and isinstance(value, (int, float)) \
            and not isinstance(value, bool) and int(value) == value:
        return int(value)
    if kind == "Boolean" and isinstance(value, bool):
        return value
    if kind == "String" and isinstance(value, str):
        return value
    expected = {"Real": "a number", "Integer": "an integer", "Enumeration": "an integer",
                "Boolean": "true or false", "String": "a string"}.get(kind, kind)
    raise ScenarioError(f"{where} is {kind}: give {expected}, not {value!r}")
