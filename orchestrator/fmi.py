"""The one module that touches fmpy: FMU files, the guarded slave, and `Instance`.

FMU files: a built-in name (`USVPlant`, `USVController`) resolves to `<dir>/<name>.fmu`
with `<dir>` the environment variable `USV_COSIM_FMU_DIR` if set, else `build/fmus` of the
repository; anything else is a path (relative paths are taken relative to the scenario's
folder). Extractions and parsed model descriptions are cached per process; the
extractions live in a folder of the process in TMPDIR, removed at exit (those of killed
processes by `remove_stale_extractions`).

`Instance` is one instance of an FMI 2.0 or 3.0 FMU, through its co-simulation or its
model-exchange interface, for the master and for tests and benchmarks that drive an FMU by
hand: `Instance(path, "plant").initialize(x0=-1.0)`, `.step(t, h)`, `.get("x", "y")`,
`.set(tau_u=1.0)`, `.close()`; `messages` holds the FMU's log. Inside `with
instance.calls(t):` a failed FMI call becomes an FMUError naming the instance, the FMI
function, the time and the log (the master uses nothing else); outside it the by-name
methods raise fmpy's FMICallException, as FMU tests expect. A model-exchange instance is
stepped like a co-simulation one: `ContinuousTime` integrates it from one communication
point to the next with fmpy's CVode wrapper (the solver of fmpy's `simulate_fmu`).
"""
from __future__ import annotations

import atexit
import collections
import contextlib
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
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Fatal)
from fmpy.fmi3 import FMU3Model, FMU3Slave
from fmpy.logging import addLoggerProxy
from fmpy.sundials import CVodeSolver
from fmpy.model_description import ModelDescription, ScalarVariable  # noqa: F401 (also for bind)

import contract
from orchestrator.errors import FMUError, ScenarioError, require_file
from orchestrator.spec import checks
from orchestrator.spec.scenario import INTERFACES

BUILTIN_FMUS = (contract.PLANT_MODEL, contract.CONTROLLER_MODEL)
FMU_DIR_ENV = "USV_COSIM_FMU_DIR"
REPO_ROOT = Path(__file__).resolve().parents[1]
STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
NUMERIC = ("Real", "Integer", "Enumeration", "Boolean")
# the native C FMUs `make fmus` builds (docs/interface.md, "Names that later work keeps stable")
NATIVE_MODELS = (contract.PLANT_MODEL, contract.HIFI_PLANT_MODEL, contract.CONTROLLER_MODEL)
NATIVE_FMUS = tuple(f"native/fmi{version}/{model}" for version in (2, 3) for model in NATIVE_MODELS)
CO_SIMULATION, MODEL_EXCHANGE = INTERFACES
DEFAULT_RELATIVE_TOLERANCE = 1e-6  # of CVode for a model-exchange unit (fmpy's simulate_fmu: 1e-5)

# Per-process caches keyed by (path, mtime_ns, size): one extraction and one parsed
# model description per FMU file per process, removed when the process exits.
_extracted: dict[tuple, str] = {}
_descriptions: dict[tuple, ModelDescription] = {}


def builtin_dir() -> Path:
    """The folder holding the built-in FMUs."""
    env = os.environ.get(FMU_DIR_ENV)
    return Path(env) if env else REPO_ROOT / "build" / "fmus"


def resolve_fmu(ref: str, base_dir: Path | None = None) -> Path:
    """Absolute path of an FMU given a built-in name or a path; ScenarioError if missing.

    The built-in names are the Python FMUs (BUILTIN_FMUS) and the native ones (NATIVE_FMUS:
    `native/fmi2/USVPlant`, `native/fmi3/USVPlantHiFi`, ...), all in builtin_dir().
    """
    if ref in BUILTIN_FMUS + NATIVE_FMUS:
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


class _Guarded:
    """Mixin for fmpy's FMU classes: remembers in `fatal` whether any call answered Fatal.

    FMI 2.0 (sec. 2.1.3) and 3.0 (sec. 2.2.4) allow no call after Fatal, not even
    freeInstance, and a pythonfmu 0.7 FMU freed after a Python exception escaped it
    releases live objects (it crashes the process later, unless it was built with
    `fmus.build.entry_module_source`). Hosts skip terminate/freeInstance when `fatal` is
    set; the instance is leaked. (fmpy picks the FMI version by the class name, which must
    start with "FMU2" or "FMU3"; fmi3Fatal is fmi2Fatal, 4.)
    """

    fatal = False

    def _call(self, fname: str, *args):
        try:
            return super()._call(fname, *args)
        except FMICallException as exc:
            if exc.status == fmi2Fatal:
                self.fatal = True
            raise


class FMU2GuardedSlave(_Guarded, FMU2Slave):
    """fmpy's FMU2Slave (FMI 2.0 co-simulation), guarded (`_Guarded`)."""


class FMU2GuardedModel(_Guarded, FMU2Model):
    """fmpy's FMU2Model (FMI 2.0 model exchange), guarded (`_Guarded`)."""


class FMU3GuardedSlave(_Guarded, FMU3Slave):
    """fmpy's FMU3Slave (FMI 3.0 co-simulation), guarded (`_Guarded`)."""


class FMU3GuardedModel(_Guarded, FMU3Model):
    """fmpy's FMU3Model (FMI 3.0 model exchange), guarded (`_Guarded`)."""


_FMU_CLASSES = {(False, CO_SIMULATION): FMU2GuardedSlave, (False, MODEL_EXCHANGE): FMU2GuardedModel,
                (True, CO_SIMULATION): FMU3GuardedSlave, (True, MODEL_EXCHANGE): FMU3GuardedModel}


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
    """Preallocated ctypes arrays for the raw get/set calls (fmi2GetReal, fmi3SetFloat64, ...)
    of a fixed list of numeric variables, one call per type (fmpy's getReal/setReal rebuild
    their arrays on every call). The values are ordered by type (FMI 2.0: Real, Integer,
    Boolean; FMI 3.0: Float64, ..., Boolean); `order[i]` is the position in `names` of the
    i-th value.
    """

    def __init__(self, instance: Instance, names: list[str]):
        fmu = instance.slave
        prefix = "fmi3" if instance.fmi3 else "fmi2"
        self._instance = instance
        self._event_mode = any(instance.needs_event_mode(instance.variables[n]) for n in names)
        self._groups = []
        self.order: list[int] = []
        accessors = [_accessor(instance.variables[n], instance.fmi3) for n in names]
        for accessor in sorted(set(accessors), key=[a for v, a in _CTYPES if v == instance.fmi3].index):
            group = [(j, instance.variables[n]) for j, n in enumerate(names) if accessors[j] == accessor]
            n = len(group)
            vr = (ctypes.c_uint * n)(*[v.valueReference for _, v in group])
            buf = (_CTYPES[instance.fmi3, accessor] * n)()
            args = (fmu.component, vr, n, buf) + ((n,) if instance.fmi3 else ())  # FMI 3.0: nValues
            self._groups.append((value_kind(group[0][1]), n, getattr(fmu, f"{prefix}Set{accessor}"),
                                 getattr(fmu, f"{prefix}Get{accessor}"), args, buf))
            self.order += [j for j, _ in group]

    def set(self, values: list) -> None:
        """Set the variables to `values` (ordered as `order`; Integer rounded, Boolean truthy);
        in event mode when one of them needs it (Instance.needs_event_mode)."""
        continuous_time = self._instance.continuous_time
        if self._event_mode and continuous_time is not None:
            with continuous_time.event_mode():
                self._set(values)
        else:
            self._set(values)

    def _set(self, values: list) -> None:
        i = 0
        for kind, n, setter, _, args, buf in self._groups:
            for j in range(n):
                value = values[i + j]
                buf[j] = (value if kind == "Real" else
                          int(round(value)) if kind in ("Integer", "Enumeration") else bool(value))
            setter(*args)
            i += n

    def get_into(self, out: list[float]) -> None:
        """Get the variables into out[order[i]] as floats."""
        order, i = self.order, 0
        for _, n, _, getter, args, buf in self._groups:
            getter(*args)
            for j in range(n):
                out[order[i + j]] = float(buf[j])
            i += n


_FMI3_KINDS = {"Float32": "Real", "Float64": "Real", "Boolean": "Boolean", "String": "String",
               "Enumeration": "Enumeration", "Binary": "Binary", "Clock": "Clock"}
_CTYPES = {(False, "Real"): ctypes.c_double, (False, "Integer"): ctypes.c_int, (False, "Boolean"): ctypes.c_int,
           (True, "Float64"): ctypes.c_double, (True, "Float32"): ctypes.c_float, (True, "Boolean"): ctypes.c_bool,
           **{(True, f"{u}Int{bits}"): getattr(ctypes, f"c_{u.lower()}int{bits}")
              for u in ("", "U") for bits in (8, 16, 32, 64)}}


def value_kind(var: ScalarVariable) -> str:
    """The FMI 2.0 type name of a variable of either version (Real, Integer, Enumeration,
    Boolean, String; FMI 3.0: Float32/64 are Real, [U]Int8..64 Integer; Binary, Clock and
    arrays, which the master does not exchange, as "Binary", "Clock", "Array")."""
    if getattr(var, "dimensions", None):  # (the FMI 3.0 arrays; also duck-typed variables)
        return "Array"
    return _FMI3_KINDS.get(var.type, "Integer" if "Int" in var.type else var.type)


def _accessor(var: ScalarVariable, fmi3: bool) -> str:
    """The type part of the FMU's get/set function names for a variable: FMI 2.0 Real,
    Integer (also Enumeration), Boolean, String; FMI 3.0 its type (Enumeration: Int64)."""
    if fmi3:
        return "Int64" if var.type == "Enumeration" else var.type
    return "Integer" if var.type == "Enumeration" else var.type


class Instance:
    """One instance of the FMI 2.0 or 3.0 FMU at `fmu`, named `name`.

    unzip_dir: an extracted copy of the FMU (default: this process's shared extraction);
    description: its parsed model description (default: read from `fmu`); log_size: how
    many log messages `messages` keeps ((status label, text), newest last; None: all).
    interface: CO_SIMULATION or MODEL_EXCHANGE (None: `default_interface`);
    relative_tolerance: the tolerance of the CVode integration of a model-exchange
    instance (None: DEFAULT_RELATIVE_TOLERANCE), also passed to the FMU when the experiment
    is set up (for a co-simulation instance only if given); logging_on: instantiate's
    loggingOn (the FMU's debug logging). `slave` is the fmpy FMU object
    (FMU2Slave, FMU2Model, FMU3Slave or FMU3Model, guarded). Numeric outputs are cached in
    `outputs` (order of `output_names`) by `read_outputs`; connections and observers read
    that cache. A failed instantiation raises FMUError with the FMU's log.
    """

    def __init__(self, fmu: str | Path, name: str, unzip_dir: str | None = None, *,
                 description: ModelDescription | None = None, log_size: int | None = None,
                 interface: str | None = None, relative_tolerance: float | None = None, logging_on: bool = True):
        self.name = name
        self.path = Path(fmu)
        self.md = description if description is not None else model_description(self.path)
        self.unzip_dir = unzip_dir or extracted_dir(self.path)
        self.fmi3 = fmi3(self.md)
        self.interface = interface or default_interface(self.md)
        self.relative_tolerance = relative_tolerance
        self.variables = variables(self.md)
        self.messages: collections.deque[tuple[str, str]] = collections.deque(maxlen=log_size)
        outs = [v for v in self.md.modelVariables if v.causality == "output" and value_kind(v) in NUMERIC]
        self.output_names = [v.name for v in outs]
        self.output_index = {n: i for i, n in enumerate(self.output_names)}
        self.outputs: list[float] = [0.0] * len(outs)
        self.continuous_time: ContinuousTime | None = None  # a model-exchange instance's, after initialisation
        options = self.md.coSimulation if self.interface == CO_SIMULATION else self.md.modelExchange
        self.slave = _FMU_CLASSES[self.fmi3, self.interface](
            guid=self.md.guid, unzipDirectory=self.unzip_dir, modelIdentifier=options.modelIdentifier,
            instanceName=name)
        self._key = next(_keys)
        _logs[self._key] = self.messages
        try:
            if self.fmi3:
                self.slave.instantiate(loggingOn=logging_on, logMessage=self._log_fmi3)
            else:
                self._callbacks = fmi2CallbackFunctions()
                self._callbacks.logger = _LOGGER
                self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
                self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
                self._callbacks.componentEnvironment = self._key
                addLoggerProxy(byref(self._callbacks))
                self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as exc:  # fmpy raises a bare Exception when instantiation returns NULL
            _logs.pop(self._key, None)
            raise FMUError(f"FMU instance {name!r} ({self.path.name}) failed to instantiate ({exc}); "
                           f"FMU log:\n  {self.log_text()}") from None
        self._alive = True
        self._output_batch = Batch(self, self.output_names)

    def _log_fmi3(self, environment, status, category, message) -> None:
        """The FMI 3.0 logger of this instance (its own callback: FMI 3.0 messages are plain
        text, not printf formats, so fmpy's logger proxy is not needed)."""
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        if self._key in _logs:
            self.messages.append((label, message.decode("utf-8", "replace")))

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
            value = checks.of_type(value_kind(var), value, f"{self.name}.{name}")
            setter = getattr(self.slave, f"set{_accessor(var, self.fmi3)}")
            if self.continuous_time is not None and self.needs_event_mode(var):
                with self.continuous_time.event_mode():
                    setter([var.valueReference], [value])
            else:
                setter([var.valueReference], [value])

    def needs_event_mode(self, var: ScalarVariable) -> bool:
        """True if setting `var` after initialisation needs event mode: anything but a
        continuous input of a model-exchange instance (FMI 2.0 sec. 3.2.3, FMI 3.0 sec. 3.2)."""
        return self.interface == MODEL_EXCHANGE and not (var.causality == "input" and
                                                         var.variability == "continuous")

    def get(self, *names: str) -> list:
        """Values of the named variables, in order (Boolean as bool, String as str)."""
        out = []
        for name in names:
            var = self.variable(name)
            kind = value_kind(var)
            values = getattr(self.slave, f"get{_accessor(var, self.fmi3)}")([var.valueReference])
            out += [bool(v) for v in values] if kind == "Boolean" else \
                [v.decode() if isinstance(v, bytes) else v for v in values] if kind == "String" else list(values)
        return out

    def initialize(self, start_time: float = 0.0, **parameters) -> None:
        """Enter initialisation mode (FMI 2.0: after setupExperiment), set `parameters`, exit it."""
        self.enter_initialization(start_time)
        self.set(**parameters)
        self.exit_initialization()

    def step(self, t: float, h: float) -> None:
        """One communication step from t over h (s): `do_step`."""
        self.do_step(t, h)

    # ---- the FMI calls of a run, for either version and interface ------------------

    def enter_initialization(self, start_time: float, stop_time: float | None = None) -> None:
        """Set up the experiment and enter initialisation mode (FMI 2.0: fmi2SetupExperiment
        and fmi2EnterInitializationMode; FMI 3.0: fmi3EnterInitializationMode)."""
        tolerance = self.relative_tolerance
        if tolerance is None and self.interface == MODEL_EXCHANGE:
            tolerance = DEFAULT_RELATIVE_TOLERANCE
        if self.fmi3:
            self.slave.enterInitializationMode(tolerance=tolerance, startTime=start_time, stopTime=stop_time)
        else:
            self.slave.setupExperiment(tolerance=tolerance, startTime=start_time, stopTime=stop_time)
            self.slave.enterInitializationMode()
        self._start_time = start_time

    def exit_initialization(self) -> None:
        """Exit initialisation mode; a model-exchange instance then settles its discrete
        states (the event iteration), enters continuous-time mode and gets its integrator."""
        self.slave.exitInitializationMode()
        if self.interface == MODEL_EXCHANGE:
            self.continuous_time = ContinuousTime(self, self._start_time)

    def do_step(self, t: float, h: float) -> None:
        """Advance from t to t + h (s): doStep, or for model exchange the integration."""
        if self.continuous_time is not None:
            self.continuous_time.advance(t, t + h)
        elif self.fmi3:
            terminate = self.slave.doStep(t, h)[1]
            if terminate:
                raise self.failure("fmi3DoStep", t, "the FMU asked to terminate the simulation")
        else:
            self.slave.doStep(t, h)

    def get_state(self) -> object:
        """A copy of the instance's FMU state (fmi2GetFMUstate / fmi3GetFMUState), with a
        model-exchange instance's time and next time event; give it to `set_state`, free it
        with `free_state`."""
        ct = self.continuous_time
        return self.slave.getFMUState(), ((ct.next_event, ct.time) if ct is not None else None)

    def set_state(self, state: object) -> None:
        """Back to a state of `get_state` (the integrator restarts from its continuous
        states at the next step); `outputs` refreshed."""
        fmu_state, events = state
        self.slave.setFMUState(fmu_state)
        if self.continuous_time is not None:
            self.continuous_time.next_event, self.continuous_time.time = events
        self.read_outputs()

    def free_state(self, state: object) -> None:
        """Free a state of `get_state`."""
        self.slave.freeFMUState(state[0])

    def close(self) -> None:
        """terminate (if possible) and free the instance; nothing after an fmi2Fatal (FMI
        2.0 sec. 2.1.3). An error of terminate is raised after the instance is freed."""
        if not self._alive:
            return
        self._alive = False
        _logs.pop(self._key, None)
        self.continuous_time = None  # frees the integrator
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

    def failure(self, function: str, t: float, problem: str) -> FMUError:
        """The FMUError for a problem of this instance in `function` at time t (s), with the FMU's log."""
        return FMUError(f"FMU instance {self.name!r} ({self.path.name}): {problem} in {function} "
                        f"at t = {t:.6g} s; FMU log:\n  {self.log_text()}")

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


class _HeldInputs:
    """The inputs of a model-exchange unit between communication points: held (the master
    sets them at each point), so fmpy's CVodeSolver has nothing to apply."""

    def apply(self, time: float, **_) -> None:
        pass


class _CVode(CVodeSolver):
    """fmpy's CVodeSolver whose right-hand side and root functions stop the integration
    when an FMI call fails (CVode callbacks cannot raise: fmpy's would go on with garbage
    derivatives); the FMICallException is kept in `failure`."""

    failure: FMICallException | None = None

    def f(self, t, y, ydot, user_data):
        try:
            return super().f(t, y, ydot, user_data)
        except FMICallException as exc:
            self.failure = exc
            return -1  # unrecoverable: CVode returns CV_RHSFUNC_FAIL

    def g(self, t, y, gout, user_data):
        try:
            return super().g(t, y, gout, user_data)
        except FMICallException as exc:
            self.failure = exc
            return -1


class ContinuousTime:
    """A model-exchange instance in continuous-time mode, integrated from one communication
    point to the next by CVode (fmpy.sundials, set up as fmpy's simulate_fmu sets it up:
    BDF, dense Newton, abstol = rtol x the states' nominals) with the instance's
    relative_tolerance (DEFAULT_RELATIVE_TOLERANCE if None).

    Events as the FMU declares them (FMI 2.0 sec. 3.1, FMI 3.0 sec. 3.1): time events
    (nextEventTime), state events (event indicators, CVode's root finding) and step events
    (completedIntegratorStep when needsCompletedIntegratorStep) stop the integration at
    their time, then event mode and the discrete-state iteration run and the integration
    restarts. CVode also restarts at every communication point, where the inputs may jump.
    An FMU asking to terminate or a failing integration stops the run with an FMUError.
    """

    def __init__(self, instance: Instance, t: float):
        self.instance = instance
        self.fmu = fmu = instance.slave
        md = instance.md
        self.next_event: float | None = None
        self.time = t  # s: the FMU's time
        self._update = fmu.updateDiscreteStates if instance.fmi3 else fmu.newDiscreteStates
        self._step_events = bool(md.modelExchange.needsCompletedIntegratorStep)
        self._discrete_update(t)
        tolerance = instance.relative_tolerance or DEFAULT_RELATIVE_TOLERANCE
        try:
            self.solver = _CVode(nx=md.numberOfContinuousStates, nz=md.numberOfEventIndicators,
                                 get_x=fmu.getContinuousStates, set_x=fmu.setContinuousStates,
                                 get_dx=fmu.getContinuousStateDerivatives if instance.fmi3 else fmu.getDerivatives,
                                 get_z=fmu.getEventIndicators, get_nominals=fmu.getNominalsOfContinuousStates,
                                 set_time=fmu.setTime, input=_HeldInputs(), startTime=t,
                                 relativeTolerance=tolerance)
        except FMICallException:
            raise
        except Exception as exc:  # fmpy raises a bare Exception when a CVode set-up call fails
            raise instance.failure("CVode's set-up", t, f"the integrator could not start ({exc})") from None

    @contextlib.contextmanager
    def event_mode(self):
        """`with continuous_time.event_mode():` set what needs event mode (at the FMU's
        current time); then the event iteration and back to continuous-time mode."""
        self.fmu.enterEventMode()
        yield
        self._discrete_update(self.time)

    def _discrete_update(self, t: float) -> None:
        """The event iteration (the FMU is in event mode), then continuous-time mode."""
        again = True
        while again:
            again, terminate, _, _, defined, next_time = self._update()
            if terminate:
                raise self.instance.failure("the event iteration", t, "the FMU asked to terminate the simulation")
        if defined and next_time <= t + 1e-12 * max(1.0, abs(t)):
            raise self.instance.failure("the event iteration", t, f"the FMU set its next time event to "
                                        f"t = {next_time:.6g} s, not after the current time")
        self.next_event = next_time if defined else None
        self.fmu.enterContinuousTimeMode()

    def advance(self, t: float, t_end: float) -> None:
        """Integrate from t to t_end (s) with the inputs held, stopping at every event."""
        solver, eps = self.solver, 1e-12 * max(1.0, abs(t_end))
        solver.reset(t)  # the inputs may have jumped at t
        time = t
        while time < t_end - eps:
            time_event = self.next_event is not None and self.next_event <= t_end + eps
            target = max(self.next_event, time) if time_event else t_end
            state_event = step_event = False
            if target > time + eps:  # else a time event now
                state_event, time = self._integrate(time, target)
                step_event = self._step_events and self._completed_step(time)
            time_event = time_event and time >= target - eps
            if time_event or state_event or step_event:
                self.fmu.enterEventMode()
                self._discrete_update(time)
                solver.reset(time)
        self.fmu.setTime(t_end)
        self.time = t_end

    def _completed_step(self, t: float) -> bool:
        """completedIntegratorStep: True if the FMU asks for event mode."""
        enter_event_mode, terminate = self.fmu.completedIntegratorStep()
        if terminate:
            raise self.instance.failure("completedIntegratorStep", t, "the FMU asked to terminate the simulation")
        return enter_event_mode

    def _integrate(self, t: float, target: float) -> tuple[bool, float]:
        """CVode from t towards target: (a state event stopped it, the time reached)."""
        try:
            state_event, _, time = self.solver.step(t, target)
        except FMICallException:
            raise
        except Exception as exc:  # CVode failed (fmpy raises RuntimeError, or fails to format it)
            failure, self.solver.failure = self.solver.failure, None
            if failure is not None:
                raise failure from None
            raise self.instance.failure("CVode", t, f"the integration failed ({exc}): a smaller "
                                        "relative_tolerance or step_size may help") from None
        self.fmu.setTime(time)
        return state_event, time
