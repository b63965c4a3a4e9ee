"""The one module that touches fmpy: FMU files, the guarded slave, and `Instance`.

FMU files: a built-in name (`USVPlant`, `USVController`) resolves to `<dir>/<name>.fmu`
with `<dir>` the environment variable `USV_COSIM_FMU_DIR` if set, else `build/fmus` of the
repository; anything else is a path (relative paths are taken relative to the scenario's
folder). Extractions and parsed model descriptions are cached per process; the
extractions live in a folder of the process in TMPDIR, removed at exit (those of killed
processes by `remove_stale_extractions`).

`Instance` is one FMI 2.0 co-simulation instance, for the master and for tests and
benchmarks that drive an FMU by hand: `Instance(path, "plant").initialize(x0=-1.0)`,
`.step(t, h)`, `.get("x", "y")`, `.set(tau_u=1.0)`, `.close()`; `messages` holds the FMU's
log. Inside `with instance.calls(t):` a failed FMI call becomes an FMUError naming the
instance, the FMI function, the time and the log (the master uses nothing else); outside
it the by-name methods raise fmpy's FMICallException, as FMU tests expect.
"""
from __future__ import annotations

import atexit
import collections
import ctypes
import fcntl
import itertools
import os
import shutil
import tempfile
import time
from ctypes import byref
from pathlib import Path
from typing import Any

import fmpy
from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Fatal)
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription, ScalarVariable  # noqa: F401 (also for bind)

import contract
from orchestrator.errors import FMUError, ScenarioError, require_file
from orchestrator.spec import checks

BUILTIN_FMUS = (contract.PLANT_MODEL, contract.CONTROLLER_MODEL)
FMU_DIR_ENV = "USV_COSIM_FMU_DIR"
REPO_ROOT = Path(__file__).resolve().parents[1]
STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
NUMERIC = ("Real", "Integer", "Enumeration", "Boolean")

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
    require_file(path, f"FMU file {str(path)!r}",
                 f"give an existing .fmu path or a built-in name ({', '.join(BUILTIN_FMUS)})", ScenarioError)
    return path.resolve()


def _key(path: Path) -> tuple:
    st = path.stat()
    return (str(path), st.st_mtime_ns, st.st_size)


def model_description(path: Path) -> ModelDescription:
    """The parsed modelDescription.xml of an FMI 2.0 co-simulation FMU (cached per process)."""
    key = _key(Path(path))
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
    """A folder holding the extracted FMU, shared by the runs of this process (in its
    extraction root, `extraction_root`); ScenarioError if the FMU cannot be extracted."""
    key = _key(Path(path))
    if key not in _extracted:
        folder = Path(tempfile.mkdtemp(prefix=f"{Path(path).stem}-", dir=extraction_root()))
        try:
            _extracted[key] = str(fmpy.extract(str(path), unzipdir=str(folder)))
        except Exception as exc:  # fmpy raises a bare Exception for illegal member names
            shutil.rmtree(folder, ignore_errors=True)
            raise ScenarioError(f"cannot extract FMU {str(path)!r} ({exc}): give a valid FMU file") from None
    return _extracted[key]


# The extractions of a process live in one root folder in TMPDIR, `<EXTRACTION_PREFIX>*`, with
# a file `.lock` the process holds an flock on while it lives. The root is removed when the
# process exits; a process that is killed cannot, so `remove_stale_extractions` removes every
# root whose lock nobody holds (called by every process at exit and by a sweep at its end).
EXTRACTION_PREFIX = "usv-cosim-run-"
_LOCK = ".lock"
_root: tuple[int, Path, Any] | None = None  # (pid, folder, the open lock file) of this process


def extraction_root() -> Path:
    """This process's extraction root (created and locked at the first call)."""
    global _root
    if _root is None or _root[0] != os.getpid():  # none yet, or inherited through fork
        folder = Path(tempfile.mkdtemp(prefix=EXTRACTION_PREFIX))
        lock = (folder / _LOCK).open("w")
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        _root = (os.getpid(), folder, lock)
        _extracted.clear()
    return _root[1]


def remove_stale_extractions() -> list[Path]:
    """Remove the extraction roots in TMPDIR left by processes that were killed (no process
    holds their lock; a root without a lock file counts once it is a minute old). Returns them."""
    removed = []
    for folder in Path(tempfile.gettempdir()).glob(f"{EXTRACTION_PREFIX}*"):
        try:
            lock = (folder / _LOCK).open("r+")
        except FileNotFoundError:  # being created right now, or broken
            try:
                stale = time.time() - folder.stat().st_mtime > 60
            except OSError:
                continue
            if stale:
                shutil.rmtree(folder, ignore_errors=True)
                removed.append(folder)
            continue
        except OSError:  # another user's, or not a folder
            continue
        with lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held: its process is alive
                continue
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


@atexit.register
def _cleanup() -> None:
    if _root is not None and _root[0] == os.getpid():
        shutil.rmtree(_root[1], ignore_errors=True)
        _root[2].close()
    remove_stale_extractions()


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
                            f"{checks.nearest_names(name, candidates)}")
    return var


def validate(path: Path) -> list[str]:
    """fmpy's problems with the FMU's model description (empty: none)."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(path)))


def simulate_briefly(path: Path, stop_time: float = 0.3, step_size: float = 0.1) -> str | None:
    """Simulate the FMU alone with fmpy for `stop_time` s; the failure as text, None if it ran."""
    try:
        fmpy.simulate_fmu(str(path), stop_time=stop_time, step_size=step_size, output_interval=step_size,
                          fmi_type="CoSimulation")
    except Exception as exc:  # report the failure as a problem of the FMU
        return str(exc)
    return None


def info(path: Path) -> str:
    """fmpy's text about the FMU: model information, default experiment, variables."""
    from fmpy.util import fmu_info

    return fmu_info(str(path))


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


# fmpy's native logger proxy (which formats the FMU's printf-style messages: our FMUs
# double every "%") keeps one callback per process: the last one registered. So every
# instance registers the same module-level callback, which routes each message to its
# instance's log by the componentEnvironment (the logger's first argument, FMI 2.0
# sec. 2.1.5): a key per instance.
_logs: dict[int, collections.deque] = {}
_keys = itertools.count(1)


def _route_message(environment, instance_name, status, category, message) -> None:
    log = _logs.get(environment)
    if log is not None:
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        log.append((label, message.decode("utf-8", "replace")))


_LOGGER = fmi2CallbackLoggerTYPE(_route_message)


class _Calls:
    """Context manager: an FMICallException inside becomes the instance's FMUError."""

    __slots__ = ("instance", "t", "detail")

    def __init__(self, instance: Instance, t: float, detail: str):
        self.instance, self.t, self.detail = instance, t, detail

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if isinstance(exc, FMICallException):
            raise self.instance.error(exc, self.t, self.detail) from None
        return False


class Batch:
    """Preallocated ctypes arrays for the raw fmi2Get/fmi2Set calls of a fixed list of
    numeric variables, one call per type (fmpy's getReal/setReal rebuild their arrays on
    every call). The values are ordered by type: Real, then Integer, then Boolean;
    `order[i]` is the position in `names` of the i-th value.
    """

    def __init__(self, instance: Instance, names: list[str]):
        self._slave = instance.slave
        self._groups = []
        self.order: list[int] = []
        for kind in ("Real", "Integer", "Boolean"):
            group = [(j, instance.variables[n]) for j, n in enumerate(names) if _kind(instance.variables[n]) == kind]
            if group:
                vr = (ctypes.c_uint * len(group))(*[v.valueReference for _, v in group])
                ctype = ctypes.c_double if kind == "Real" else ctypes.c_int
                self._groups.append((kind, len(group), vr, (ctype * len(group))()))
                self.order += [j for j, _ in group]

    def set(self, values: list) -> None:
        """fmi2Set the variables to `values` (ordered as `order`; Integer rounded, Boolean truthy)."""
        fmu, i = self._slave, 0
        for kind, n, vr, buf in self._groups:
            for j in range(n):
                value = values[i + j]
                buf[j] = (value if kind == "Real" else
                          int(round(value)) if kind == "Integer" else int(bool(value)))
            getattr(fmu, f"fmi2Set{kind}")(fmu.component, vr, n, buf)
            i += n

    def get_into(self, out: list[float]) -> None:
        """fmi2Get the variables into out[order[i]] as floats."""
        fmu, order, i = self._slave, self.order, 0
        for kind, n, vr, buf in self._groups:
            getattr(fmu, f"fmi2Get{kind}")(fmu.component, vr, n, buf)
            for j in range(n):
                out[order[i + j]] = float(buf[j])
            i += n


def _kind(var: ScalarVariable) -> str:
    """The FMI 2.0 get/set type of a variable (an Enumeration is an Integer)."""
    return "Integer" if var.type == "Enumeration" else var.type


class Instance:
    """One FMI 2.0 co-simulation instance of the FMU at `fmu`, named `name`.

    unzip_dir: an extracted copy of the FMU (default: this process's shared extraction);
    description: its parsed model description (default: read from `fmu`); log_size: how
    many log messages `messages` keeps ((status label, text), newest last; None: all).
    `slave` is the fmpy FMU2GuardedSlave. Numeric outputs are cached in `outputs` (order
    of `output_names`) by `read_outputs`; connections and observers read that cache.
    A failed fmi2Instantiate raises FMUError with the FMU's log.
    """

    def __init__(self, fmu: str | Path, name: str, unzip_dir: str | None = None, *,
                 description: ModelDescription | None = None, log_size: int | None = None):
        self.name = name
        self.path = Path(fmu)
        self.md = description if description is not None else model_description(self.path)
        self.unzip_dir = unzip_dir or extracted_dir(self.path)
        self.variables = variables(self.md)
        self.messages: collections.deque[tuple[str, str]] = collections.deque(maxlen=log_size)
        outs = [v for v in self.md.modelVariables if v.causality == "output" and v.type in NUMERIC]
        self.output_names = [v.name for v in outs]
        self.output_index = {n: i for i, n in enumerate(self.output_names)}
        self.outputs: list[float] = [0.0] * len(outs)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._key = next(_keys)
        self._callbacks.componentEnvironment = self._key
        _logs[self._key] = self.messages
        addLoggerProxy(byref(self._callbacks))
        self.slave = FMU2GuardedSlave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        try:
            self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception as exc:  # fmpy raises a bare Exception when fmi2Instantiate returns NULL
            _logs.pop(self._key, None)
            raise FMUError(f"FMU instance {name!r} ({self.path.name}) failed to instantiate ({exc}); "
                           f"FMU log:\n  {self.log_text()}") from None
        self._alive = True
        self._output_batch = Batch(self, self.output_names)

    # ---- by name (tests, benchmarks, manipulators) ---------------------------------

    def variable(self, name: str) -> ScalarVariable:
        """The model variable `name`; KeyError naming the model otherwise."""
        if name not in self.variables:
            raise KeyError(f"{self.md.modelName} has no variable {name!r}")
        return self.variables[name]

    def vr(self, name: str) -> int:
        """The value reference of variable `name`; KeyError naming the model otherwise."""
        return self.variable(name).valueReference

    def set(self, **values) -> None:
        """Set variables by name, each with the setter of its declared type; ScenarioError
        for a value that does not fit the type (e.g. a string for a Real)."""
        for name, value in values.items():
            var = self.variable(name)
            value = checks.of_type(var.type, value, f"{self.name}.{name}")
            getattr(self.slave, f"set{_kind(var)}")([var.valueReference], [value])

    def get(self, *names: str) -> list:
        """Values of the named variables, in order (Boolean as bool, String as str)."""
        out = []
        for name in names:
            var = self.variable(name)
            kind = _kind(var)
            values = getattr(self.slave, f"get{kind}")([var.valueReference])
            out += [bool(v) for v in values] if kind == "Boolean" else \
                [v.decode() for v in values] if kind == "String" else list(values)
        return out

    def initialize(self, start_time: float = 0.0, **parameters) -> None:
        """setupExperiment, enter initialisation mode, set `parameters`, exit it."""
        self.slave.setupExperiment(startTime=start_time)
        self.slave.enterInitializationMode()
        self.set(**parameters)
        self.slave.exitInitializationMode()

    def step(self, t: float, h: float) -> None:
        """fmi2DoStep from t over h (s)."""
        self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        """terminate (if possible) and free the instance; nothing after an fmi2Fatal (FMI
        2.0 sec. 2.1.3). An error of terminate is raised after the instance is freed."""
        if not self._alive:
            return
        self._alive = False
        _logs.pop(self._key, None)
        if self.slave.fatal:
            return
        try:
            self.slave.terminate()
        finally:
            self.slave.freeInstance()

    # ---- for the master ----------------------------------------------------------

    def read_outputs(self) -> None:
        """Refresh `outputs` from the FMU (one fmi2Get call per type)."""
        self._output_batch.get_into(self.outputs)

    def batch(self, names: list[str]) -> Batch:
        """Preallocated get/set arrays of the numeric variables `names`."""
        return Batch(self, names)

    def calls(self, t: float, detail: str = "") -> _Calls:
        """`with instance.calls(t):` turns a failed FMI call into this instance's FMUError."""
        return _Calls(self, t, detail)

    def log_text(self) -> str:
        """The kept log messages, one a line ("(the FMU logged nothing)" if none)."""
        return "\n  ".join(f"[{label}] {text}" for label, text in self.messages) or "(the FMU logged nothing)"

    def error(self, exc: FMICallException, t: float, detail: str = "") -> FMUError:
        """The FMUError for the failed FMI call `exc` at time t (s), with the FMU's log."""
        label = STATUS[exc.status] if 0 <= exc.status < len(STATUS) else str(exc.status)
        call = f"{exc.function} ({detail})" if detail else exc.function
        return FMUError(f"FMU instance {self.name!r} ({self.path.name}) returned {label.capitalize()} "
                        f"from {call} at t = {t:.6g} s; FMU log:\n  {self.log_text()}")

    def free(self) -> None:
        """Terminate and free the instance, ignoring errors (the master's cleanup)."""
        try:
            self.close()
        except Exception:  # a failed FMU may refuse terminate; the instance is freed anyway
            pass
