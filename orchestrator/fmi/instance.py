"""`Instance`: one instance of an FMI 2.0 or 3.0 FMU (see orchestrator.fmi), and its preallocated
get/set arrays (`Batch`)."""
from __future__ import annotations

import collections
import ctypes
from ctypes import byref
from pathlib import Path

from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription, ScalarVariable

from orchestrator.errors import FMUError
from orchestrator.fmi.files import (CO_SIMULATION, MODEL_EXCHANGE, default_interface, extracted_dir, fmi3,
                                    model_description, variables)
from orchestrator.fmi.guarded import FMU_CLASSES
from orchestrator.fmi.logs import KEYS, LOGGER, LOGS, STATUS
from orchestrator.fmi.model_exchange import DEFAULT_RELATIVE_TOLERANCE, ContinuousTime
from orchestrator.fmi.states import FMIStateError
from orchestrator.fmi.values import NUMERIC, typed_value, value_kind


CTYPES = {(False, "Real"): ctypes.c_double, (False, "Integer"): ctypes.c_int, (False, "Boolean"): ctypes.c_int,
          (True, "Float64"): ctypes.c_double, (True, "Float32"): ctypes.c_float, (True, "Boolean"): ctypes.c_bool,
          **{(True, f"{u}Int{bits}"): getattr(ctypes, f"c_{u.lower()}int{bits}")
              for u in ("", "U") for bits in (8, 16, 32, 64)}}


def accessor(var: ScalarVariable, fmi3: bool) -> str:
    """The type part of the FMU's get/set function names for a variable: FMI 2.0 Real,
    Integer (also Enumeration), Boolean, String; FMI 3.0 its type (Enumeration: Int64)."""
    if fmi3:
        return "Int64" if var.type == "Enumeration" else var.type
    return "Integer" if var.type == "Enumeration" else var.type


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
        accessors = [accessor(instance.variables[n], instance.fmi3) for n in names]
        for kind in sorted(set(accessors), key=[a for v, a in CTYPES if v == instance.fmi3].index):
            group = [(j, instance.variables[n]) for j, n in enumerate(names) if accessors[j] == kind]
            n = len(group)
            vr = (ctypes.c_uint * n)(*[v.valueReference for _, v in group])
            buf = (CTYPES[instance.fmi3, kind] * n)()
            args = (fmu.component, vr, n, buf) + ((n,) if instance.fmi3 else ())  # FMI 3.0: nValues
            self._groups.append((value_kind(group[0][1]), n, getattr(fmu, f"{prefix}Set{kind}"),
                                 getattr(fmu, f"{prefix}Get{kind}"), args, buf))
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
        self.slave = FMU_CLASSES[self.fmi3, self.interface](
            guid=self.md.guid, unzipDirectory=self.unzip_dir, modelIdentifier=options.modelIdentifier,
            instanceName=name)
        self._key = next(KEYS)
        LOGS[self._key] = self.messages
        try:
            if self.fmi3:
                self.slave.instantiate(loggingOn=logging_on, logMessage=self._log_fmi3)
            else:
                self._callbacks = fmi2CallbackFunctions()
                self._callbacks.logger = LOGGER
                self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
                self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
                self._callbacks.componentEnvironment = self._key
                addLoggerProxy(byref(self._callbacks))
                self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except Exception as exc:  # fmpy raises a bare Exception when instantiation returns NULL
            LOGS.pop(self._key, None)
            raise FMUError(f"FMU instance {name!r} ({self.path.name}) failed to instantiate ({exc}); "
                           f"FMU log:\n  {self.log_text()}") from None
        self._alive = True
        self._output_batch = Batch(self, self.output_names)

    def _log_fmi3(self, environment, status, category, message) -> None:
        """The FMI 3.0 logger of this instance (its own callback: FMI 3.0 messages are plain
        text, not printf formats, so fmpy's logger proxy is not needed)."""
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        if self._key in LOGS:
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
            value = typed_value(var, value, f"{self.name}.{name}")
            setter = getattr(self.slave, f"set{accessor(var, self.fmi3)}")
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
            values = getattr(self.slave, f"get{accessor(var, self.fmi3)}")([var.valueReference])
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
        """Terminate the instance where the FMI state machine allows it (initialised, not
        after an Error: FMI 2.0 sec. 4.2.4, FMI 3.0 sec. 4.2) and free it; nothing after a
        Fatal (FMI 2.0 sec. 2.1.3). An error of terminate is raised after the instance is freed."""
        if not self._alive:
            return
        self._alive = False
        LOGS.pop(self._key, None)
        self.continuous_time = None  # frees the integrator
        slave = self.slave
        if slave.fatal:
            return
        try:
            if slave.state in slave.allowed["fmi3Terminate" if self.fmi3 else "fmi2Terminate"]:
                slave.terminate()
        finally:
            slave.freeInstance()

    @property
    def state(self) -> str:
        """The instance's FMI state (INSTANTIATED, INITIALIZATION, STEP, ..., ERROR, FATAL, FREED)."""
        return self.slave.state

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
        if isinstance(exc, FMIStateError):
            return FMUError(f"{exc} at t = {t:.6g} s; FMU log:\n  {self.log_text()}")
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
