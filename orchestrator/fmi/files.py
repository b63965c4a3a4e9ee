"""FMU files: where a built-in FMU is, its parsed model description, its extraction, and
fmpy's checks of it (validation, a brief simulation, its information text).

A built-in name (`USVPlant`, `USVController`, `native/fmi2/USVPlant`, ...) resolves to
`<dir>/<name>.fmu` with `<dir>` (builtin_dir) the environment variable `USV_COSIM_FMU_DIR` if
set, else in a source checkout its `build/fmus` (`make fmus`), else the per-user cache
`${XDG_CACHE_HOME:-~/.cache}/usv-cosim/<version>/fmus` (`usv-cosim fmus build`); anything
else is a path (relative paths are taken relative to the scenario's folder). Extractions and parsed model descriptions are cached per
process; the extractions live in a folder of the process in TMPDIR, removed at exit (those
of killed processes by `remove_stale_extractions`).
"""
from __future__ import annotations

import importlib.metadata
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
import fmpy
from fmpy.model_description import ModelDescription, ScalarVariable

import contract
from orchestrator import scratch
from orchestrator.errors import ScenarioError, nearest_names, require_file

BUILTIN_FMUS = (contract.PLANT_MODEL, contract.CONTROLLER_MODEL)
FMU_DIR_ENV = "USV_COSIM_FMU_DIR"
REPO_ROOT = Path(__file__).resolve().parents[2]
# the native C FMUs `make fmus` builds (docs/interface.md, "Names that later work keeps stable")
NATIVE_MODELS = (contract.PLANT_MODEL, contract.HIFI_PLANT_MODEL, contract.CONTROLLER_MODEL)
NATIVE_FMUS = tuple(f"native/fmi{version}/{model}" for version in (2, 3) for model in NATIVE_MODELS)
INTERFACES = CO_SIMULATION, MODEL_EXCHANGE = ("co_simulation", "model_exchange")  # a scenario's `interface`

# Per-process caches keyed by (path, mtime_ns, size): one extraction and one parsed
# model description per FMU file per process, removed when the process exits.
_extracted: dict[tuple, str] = {}
_descriptions: dict[tuple, ModelDescription] = {}


def in_source_checkout() -> bool:
    """Whether the package runs from the repository (an editable install), not from a wheel."""
    return (REPO_ROOT / "pyproject.toml").is_file() and (REPO_ROOT / "fmus" / "build" / "python.py").is_file()


def builtin_dir() -> Path:
    """The folder holding the built-in FMUs (see the module's docstring)."""
    env = os.environ.get(FMU_DIR_ENV)
    if env:
        return Path(env)
    if in_source_checkout():
        return REPO_ROOT / "build" / "fmus"
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    try:
        version = importlib.metadata.version("usv-cosim")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    return Path(cache) / "usv-cosim" / version / "fmus"


def build_command() -> str:
    """The command that builds the built-in FMUs into builtin_dir()."""
    return "`make fmus`" if in_source_checkout() and not os.environ.get(FMU_DIR_ENV) else "`usv-cosim fmus build`"


def resolve_fmu(ref: str, base_dir: Path | None = None) -> Path:
    """Absolute path of an FMU given a built-in name or a path; ScenarioError if missing.

    The built-in names are the Python FMUs (BUILTIN_FMUS) and the native ones (NATIVE_FMUS:
    `native/fmi2/USVPlant`, `native/fmi3/USVPlantHiFi`, ...), all in builtin_dir().
    """
    if ref in BUILTIN_FMUS + NATIVE_FMUS:
        path = builtin_dir() / f"{ref}.fmu"
        if not path.is_file():
            raise ScenarioError(
                f"built-in FMU {ref!r} not found at {path}: build it with {build_command()} "
                f"(or point {FMU_DIR_ENV} at a folder holding {ref}.fmu)"
            )
        return path
    path = Path(ref).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    require_file(path, f"FMU file {str(path)!r}",
                 f"give an existing .fmu path or a built-in name ({', '.join(BUILTIN_FMUS + NATIVE_FMUS)})", ScenarioError)
    return path.resolve()


def _key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


def model_description(path: Path) -> ModelDescription:
    """The parsed modelDescription.xml of an FMI 2.0 or 3.0 FMU (cached per process)."""
    key = _key(Path(path))
    if key not in _descriptions:
        try:
            _descriptions[key] = fmpy.read_model_description(str(path), validate=False)
        except Exception as exc:
            raise ScenarioError(f"cannot read FMU {str(path)!r} ({exc}): give an FMU file, "
                                "a zip archive holding modelDescription.xml") from exc
    md = _descriptions[key]
    if md.fmiVersion != "2.0" and not md.fmiVersion.startswith("3."):
        raise ScenarioError(f"FMU {str(path)!r} is an FMI {md.fmiVersion} FMU: usv-cosim runs FMI 2.0 and 3.0 "
                            "FMUs (export the model as one)")
    if not interfaces(md):
        raise ScenarioError(f"FMU {str(path)!r} offers neither co-simulation nor model exchange: usv-cosim "
                            "runs those two interfaces (export the model with one of them)")
    return md


def interfaces(md: ModelDescription) -> tuple[str, ...]:
    """The interfaces the FMU offers, of INTERFACES (co-simulation first)."""
    return tuple(name for name, offered in ((CO_SIMULATION, md.coSimulation), (MODEL_EXCHANGE, md.modelExchange))
                 if offered is not None)


def default_interface(md: ModelDescription) -> str:
    """Co-simulation if the FMU offers it, else model exchange."""
    return interfaces(md)[0]


def fmi3(md: ModelDescription) -> bool:
    """True for an FMI 3.0 FMU (else FMI 2.0)."""
    return md.fmiVersion.startswith("3.")


def extracted_dir(path: Path) -> str:
    """A folder holding the extracted FMU, shared by the runs of this process (in its
    extraction root, `extraction_root`); ScenarioError if the FMU cannot be extracted: it
    would take more than MAX_EXTRACTED_BYTES, it is not a valid zip archive, or the disk
    is full (saying where)."""
    key = _key(Path(path))
    if key not in _extracted:
        _check_extracted_size(Path(path))
        folder = Path(tempfile.mkdtemp(prefix=f"{Path(path).stem}-", dir=extraction_root()))
        try:
            _extracted[key] = str(fmpy.extract(str(path), unzipdir=str(folder)))
        except OSError as exc:  # the disk, not the FMU
            shutil.rmtree(folder, ignore_errors=True)
            raise ScenarioError(f"cannot extract FMU {str(path)!r} into {str(folder.parent)!r}: "
                                f"{scratch.tmpdir_problem(exc)}") from None
        except Exception as exc:  # fmpy raises a bare Exception for illegal member names
            shutil.rmtree(folder, ignore_errors=True)
            raise ScenarioError(f"cannot extract FMU {str(path)!r} ({exc}): give a valid FMU file") from None
    return _extracted[key]


MAX_EXTRACTED_BYTES = 2**30  # the files of one FMU, extracted


def _check_extracted_size(path: Path) -> None:
    """ScenarioError if the FMU's files (zipfile reads no more than their declared sizes)
    would take more than MAX_EXTRACTED_BYTES."""
    try:
        with zipfile.ZipFile(path) as archive:
            total = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise ScenarioError(f"cannot extract FMU {str(path)!r} ({exc}): give a valid FMU file") from None
    if total > MAX_EXTRACTED_BYTES:
        raise ScenarioError(f"FMU {str(path)!r} would extract to {total} bytes, more than the {MAX_EXTRACTED_BYTES} "
                            "usv-cosim extracts of one FMU: give an FMU without its large resources/ files")


# The extractions of a process live in its scratch folder (orchestrator/scratch.py),
# removed at exit, those of killed processes by `remove_stale_extractions`.
EXTRACTION_PREFIX = scratch.PREFIX
remove_stale_extractions = scratch.remove_stale
_owner: int | None = None  # the process whose extractions `_extracted` lists


def extraction_root() -> Path:
    """This process's extraction root: its scratch folder."""
    global _owner
    if _owner != os.getpid():  # none yet, or inherited through fork: the parent's are not ours
        _extracted.clear()
        _owner = os.getpid()
    return scratch.process_folder()


def variables(md: ModelDescription) -> dict[str, ScalarVariable]:
    """The model variables of an FMU by name."""
    return {v.name: v for v in md.modelVariables}


def lookup(md: ModelDescription, name: str, what: str, instance: str,
           causalities: tuple[str, ...] | None = None) -> ScalarVariable:
    """The variable `name` of an FMU, or a ScenarioError listing the nearest names.

    causalities: the causalities allowed for this use (None: any).
    """
    var = variables(md).get(name)
    if var is None or (causalities is not None and var.causality not in causalities):
        candidates = [v.name for v in md.modelVariables if causalities is None or v.causality in causalities]
        kind = "/".join(causalities) if causalities else "variable"
        problem = f"has no {kind} {name!r}" if var is None else \
            f"has {name!r} with causality {var.causality!r}, not {kind}"
        raise ScenarioError(f"{what}: FMU instance {instance!r} ({md.modelName}) {problem}; "
                            f"{nearest_names(name, candidates)}")
    return var


def validate(path: Path) -> list[str]:
    """fmpy's problems with the FMU's model description (empty: none)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))


def validate_ssp(path: Path) -> list[str]:
    """fmpy's problems with an SSP archive (empty: none): its reader validates
    SystemStructure.ssd and every .ssv file a ParameterBinding names against the SSP 1.0
    XML schemas fmpy ships."""
    from fmpy.ssp.ssd import read_ssd

    try:
        read_ssd(str(path), validate=True)
    except Exception as exc:  # fmpy raises a bare Exception listing the schema errors
        return [str(exc)]
    return []


def simulate_briefly(path: Path, stop_time: float = 0.3, step_size: float = 0.1) -> str | None:
    """Simulate the FMU alone with fmpy for `stop_time` s through each interface it offers;
    the failure as text, None if it ran."""
    for interface in interfaces(model_description(path)):
        try:
            fmpy.simulate_fmu(str(path), stop_time=stop_time, step_size=step_size, output_interval=step_size,
                              fmi_type="CoSimulation" if interface == CO_SIMULATION else "ModelExchange")
        except Exception as exc:  # report the failure as a problem of the FMU
            return f"{interface.replace('co_', 'co-').replace('_', ' ')}: {exc}"
    return None


def info(path: Path) -> str:
    """fmpy's text about the FMU: model information, default experiment, variables."""
    from fmpy.util import fmu_info

    return fmu_info(str(path))
