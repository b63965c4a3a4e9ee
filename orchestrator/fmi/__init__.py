"""The one package that touches fmpy: FMU files (orchestrator.fmi.files, whose names are
also this package's), the guarded slave, and `Instance`.

`Instance` is one instance of an FMI 2.0 or 3.0 FMU, through its co-simulation or its
model-exchange interface, for the master and for tests and benchmarks that drive an FMU by
hand: `Instance(path, "plant").initialize(x0=-1.0)`, `.step(t, h)`, `.get("x", "y")`,
`.set(tau_u=1.0)`, `.close()`; `messages` holds the FMU's log. Inside `with
instance.calls(t):` a failed FMI call becomes an FMUError naming the instance, the FMI
function, the time and the log (the master uses nothing else); outside it the by-name
methods raise fmpy's FMICallException, as FMU tests expect. A model-exchange instance is
stepped like a co-simulation one: `ContinuousTime` integrates it from one communication
point to the next with fmpy's CVode wrapper (orchestrator.fmi.model_exchange). An instance
tracks its FMI state (`state`): a call the FMI state machine forbids there is an
FMIStateError naming the call and the state before it reaches the FMU, and `close` calls
terminate only where it is allowed.
"""
from __future__ import annotations

import collections
import ctypes
import itertools
from ctypes import byref
from pathlib import Path

from fmpy.fmi1 import FMICallException, calloc, free
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Discard, fmi2Error, fmi2Fatal)
from fmpy.fmi3 import FMU3Model, FMU3Slave
from fmpy.logging import addLoggerProxy
from fmpy.model_description import ModelDescription, ScalarVariable  # noqa: F401 (also for bind)

from orchestrator.errors import FMUError
from orchestrator.fmi.files import (BUILTIN_FMUS, CO_SIMULATION, EXTRACTION_PREFIX, FMU_DIR_ENV,  # noqa: F401
                                    MODEL_EXCHANGE, NATIVE_FMUS, NATIVE_MODELS, builtin_dir, default_interface,
                                    extracted_dir, extraction_root, fmi3, info, interfaces, lookup, model_description,
                                    remove_stale_extractions, resolve_fmu, simulate_briefly, validate, validate_ssp,
                                    variables)
from orchestrator.fmi.model_exchange import DEFAULT_RELATIVE_TOLERANCE, ContinuousTime
from orchestrator.fmi.values import (NUMERIC, enumeration_items, of_type, typed_value,  # noqa: F401
                                     value_kind)

STATUS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


# The FMI state machine an Instance tracks (FMI 2.0 sec. 3.2.3 and 4.2.4, FMI 3.0 sec. 3.2 and
# 4.2; the names are FMI 3.0's, FMI 2.0's stepComplete is StepMode). FMI 2.0 co-simulation
# only: StepFailed, after fmi2DoStep returned Discard (FMI 3.0: a Discard leaves the state).
INSTANTIATED, INITIALIZATION, STEP, STEP_FAILED = "Instantiated", "InitializationMode", "StepMode", "StepFailed"
EVENT, CONTINUOUS, TERMINATED = "EventMode", "ContinuousTimeMode", "Terminated"
ERROR = "Error (after an Error status: restore an FMU state, reset or free)"
FATAL = "Fatal (after a Fatal status: no call at all)"
FREED = "freed"
_LIVE = frozenset({INSTANTIATED, INITIALIZATION, STEP, STEP_FAILED, EVENT, CONTINUOUS, TERMINATED, ERROR})
_INITIALIZED = frozenset({STEP, EVENT, CONTINUOUS})
# After an Error (or an FMI 2.0 Discard of doStep) FMI expects the host to restore an FMU
# state, reset, terminate (StepFailed) or free. The shipped FMUs refuse a bad value or step
# without changing anything and go on (their tests drive them on), so calls in these states
# are left to the FMU's own state machine (which must answer Error where it does not allow
# them: FMI 3.0 sec. 2.2.3); only `Instance.close` does not terminate after an Error.
_FMU_DECIDES = frozenset({ERROR, STEP_FAILED})


def _allowed_states(fmi3: bool) -> dict[str, frozenset]:
    """The states in which each FMI call is allowed, by function name without its "fmi2"/"fmi3"
    prefix; the tables of the FMI 2.0 state machines (as the Reference-FMUs' fmi2Functions.c
    masks them) and the FMI 3.0 ones (the masks of their fmi3Functions.c). Calls not listed
    (directional derivatives, clocks, ...) are left to the FMU."""
    readable = {INITIALIZATION, TERMINATED} | _INITIALIZED | (set() if fmi3 else {STEP_FAILED, ERROR})
    writable = {INSTANTIATED, INITIALIZATION, STEP, EVENT} | ({TERMINATED} if fmi3 else set())
    equations = {INITIALIZATION, EVENT, CONTINUOUS, TERMINATED} | (set() if fmi3 else {ERROR})
    table = {
        "SetupExperiment": {INSTANTIATED}, "EnterInitializationMode": {INSTANTIATED},
        "ExitInitializationMode": {INITIALIZATION},
        "Terminate": _INITIALIZED | (set() if fmi3 else {STEP_FAILED}),
        "Reset": _LIVE, "FreeInstance": _LIVE, "SetDebugLogging": _LIVE,
        **dict.fromkeys(["GetFMUstate", "SetFMUstate", "FreeFMUstate", "SerializedFMUstateSize",
                         "SerializeFMUstate", "DeSerializeFMUstate"], _LIVE),
        "DoStep": {STEP},
        "EnterEventMode": {EVENT, CONTINUOUS}, "EnterContinuousTimeMode": {EVENT},
        "NewDiscreteStates": {EVENT}, "UpdateDiscreteStates": {EVENT},
        "CompletedIntegratorStep": {CONTINUOUS}, "SetTime": {EVENT, CONTINUOUS},
        "SetContinuousStates": {CONTINUOUS} if fmi3 else {EVENT, CONTINUOUS},
        **dict.fromkeys(["GetDerivatives", "GetContinuousStateDerivatives", "GetEventIndicators",
                         "GetContinuousStates", "GetNominalsOfContinuousStates"], equations),
    }
    if fmi3:
        kinds = ["Float32", "Float64", "Boolean", "String", "Binary"] + [f"{u}Int{b}" for u in ("", "U")
                                                                       for b in (8, 16, 32, 64)]
        table.update({f"Get{k}": readable for k in kinds})
        table.update({f"Set{k}": writable | ({CONTINUOUS} if k.startswith("Float") else set()) for k in kinds})
        table = {name.replace("FMUstate", "FMUState").replace("DeSerialize", "Deserialize"): states
                 for name, states in table.items()}
    else:
        table.update({f"Get{k}": readable for k in ("Real", "Integer", "Boolean", "String")})
        table.update({f"Set{k}": writable | ({CONTINUOUS} if k == "Real" else set())
                      for k in ("Real", "Integer", "Boolean", "String")})
        table.update(dict.fromkeys(["GetStatus", "GetRealStatus", "GetIntegerStatus", "GetBooleanStatus",
                                    "GetStringStatus"], {STEP, STEP_FAILED, TERMINATED}))
    prefix = "fmi3" if fmi3 else "fmi2"
    return {prefix + name: frozenset(states) for name, states in table.items()}


_ALLOWED = {False: _allowed_states(False), True: _allowed_states(True)}
# The calls (without their fmi2/fmi3 prefix) after which `_Guarded._advance` may change the state.
_STATE_CHANGING = frozenset({"EnterInitializationMode", "ExitInitializationMode", "EnterEventMode",
                             "EnterContinuousTimeMode", "Terminate", "Reset", "FreeInstance", "GetFMUstate",
                             "GetFMUState", "SetFMUstate", "SetFMUState", "FreeFMUstate", "FreeFMUState"})


class FMIStateError(FMICallException):
    """An FMI call the host refused before it reached the FMU: the instance is in a state in
    which the FMI state machine does not allow it. (An FMICallException with status Error, the
    status the FMU would have to return, so hosts handle it as any failed call.)"""

    def __init__(self, function: str, state: str, allowed: frozenset, instance: str, fmi3: bool):
        super().__init__(function=function, status=3)
        states = ", ".join(sorted(s.split(" (")[0] for s in allowed)) or "no state"
        self.message = (f"FMU instance {instance!r}: {function} called in state {state}; FMI "
                        f"{'3.0' if fmi3 else '2.0'} allows it only in: {states} (the call did not reach the FMU)")

    def __str__(self) -> str:
        return self.message


def _pointer(arg) -> int | None:
    """The address an FMUstate argument holds (fmpy passes byref(state) or the state)."""
    return getattr(getattr(arg, "_obj", arg), "value", None)


class _Guarded:
    """Mixin for fmpy's FMU classes: tracks the instance's FMI state (`state`) through every
    FMI call and refuses, with an FMIStateError before the FMU sees it, a call the FMI state
    machine does not allow in that state (after an Error: see _FMU_DECIDES; `check_calls =
    False` lets a test reach the FMU's own checks, as a host that ignores FMI would). Any Error status leaves the instance in
    ERROR until a call that changes the state succeeds, Fatal in FATAL; a successful
    SetFMUstate returns it to the state its FMU state was taken in (a deserialised one: the
    state of an initialised instance, StepMode or ContinuousTimeMode).

    FMI 2.0 (sec. 2.1.3) and 3.0 (sec. 2.2.4) allow no call after Fatal, not even
    freeInstance, and a pythonfmu 0.7 FMU freed after a Python exception escaped it
    releases live objects (it crashes the process later, unless it was built with
    `fmus.build.entry_module_source`). Hosts skip terminate/freeInstance when `fatal` is
    set; the instance is leaked. (fmpy picks the FMI version by the class name, which must
    start with "FMU2" or "FMU3"; fmi3Fatal is fmi2Fatal, 4.)
    """

    version3 = False  # (not "fmi3...": fmpy loads every fmi3* member as an FMI function)
    allowed = _ALLOWED[False]  # the table of this class's FMI version, set per class (`__init_subclass__`)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.allowed = _ALLOWED[cls.version3]
    model_exchange = False
    state = INSTANTIATED
    check_calls = True

    @property
    def fatal(self) -> bool:
        """True once a call answered Fatal."""
        return self.state == FATAL

    def _call(self, fname: str, *args):
        state = self.state
        if state not in self.allowed.get(fname, (state,)) and self.check_calls and state not in _FMU_DECIDES:
            raise FMIStateError(fname, state, self.allowed[fname], self.instanceName, self.version3)
        try:
            result = super()._call(fname, *args)
        except FMICallException as exc:
            if exc.status == fmi2Fatal:
                self.state = FATAL
            elif exc.status == fmi2Error:
                self.state = ERROR
            elif exc.status == fmi2Discard and fname == "fmi2DoStep":
                self.state = STEP_FAILED
            raise
        if fname[4:] in _STATE_CHANGING:  # not get, set, doStep, derivatives: the hot path keeps the state
            self._advance(fname[4:], args)
        return result

    def _advance(self, call: str, args: tuple) -> None:
        """The state after a successful `call` (its name without the fmi2/fmi3 prefix)."""
        resting = CONTINUOUS if self.model_exchange else STEP
        if call == "EnterInitializationMode":
            self.state = INITIALIZATION
        elif call == "ExitInitializationMode":
            self.state = EVENT if self.model_exchange else STEP
        elif call in ("EnterEventMode", "EnterContinuousTimeMode", "Terminate", "Reset", "FreeInstance"):
            self.state = {"EnterEventMode": EVENT, "EnterContinuousTimeMode": CONTINUOUS, "Terminate": TERMINATED,
                          "Reset": INSTANTIATED, "FreeInstance": FREED}[call]
        elif call in ("GetFMUstate", "GetFMUState"):
            self.__dict__.setdefault("_snapshots", {})[_pointer(args[1])] = self.state
        elif call in ("SetFMUstate", "SetFMUState"):
            self.state = self.__dict__.get("_snapshots", {}).get(_pointer(args[1]), resting)
        elif call in ("FreeFMUstate", "FreeFMUState"):
            self.__dict__.get("_snapshots", {}).pop(_pointer(args[1]), None)


class FMU2GuardedSlave(_Guarded, FMU2Slave):
    """fmpy's FMU2Slave (FMI 2.0 co-simulation), guarded (`_Guarded`)."""


class FMU2GuardedModel(_Guarded, FMU2Model):
    """fmpy's FMU2Model (FMI 2.0 model exchange), guarded (`_Guarded`)."""

    model_exchange = True


class FMU3GuardedSlave(_Guarded, FMU3Slave):
    """fmpy's FMU3Slave (FMI 3.0 co-simulation), guarded (`_Guarded`)."""

    version3 = True


class FMU3GuardedModel(_Guarded, FMU3Model):
    """fmpy's FMU3Model (FMI 3.0 model exchange), guarded (`_Guarded`)."""

    version3 = model_exchange = True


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


_CTYPES = {(False, "Real"): ctypes.c_double, (False, "Integer"): ctypes.c_int, (False, "Boolean"): ctypes.c_int,
           (True, "Float64"): ctypes.c_double, (True, "Float32"): ctypes.c_float, (True, "Boolean"): ctypes.c_bool,
           **{(True, f"{u}Int{bits}"): getattr(ctypes, f"c_{u.lower()}int{bits}")
              for u in ("", "U") for bits in (8, 16, 32, 64)}}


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
            value = typed_value(var, value, f"{self.name}.{name}")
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
        """Terminate the instance where the FMI state machine allows it (initialised, not
        after an Error: FMI 2.0 sec. 4.2.4, FMI 3.0 sec. 4.2) and free it; nothing after a
        Fatal (FMI 2.0 sec. 2.1.3). An error of terminate is raised after the instance is freed."""
        if not self._alive:
            return
        self._alive = False
        _logs.pop(self._key, None)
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
