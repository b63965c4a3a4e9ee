"""fmpy's FMU classes guarded by the FMI state machine (orchestrator.fmi.states): one per
FMI version and interface (`FMU_CLASSES`)."""
from __future__ import annotations

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model, FMU2Slave, fmi2Discard, fmi2Error, fmi2Fatal
from fmpy.fmi3 import FMU3Model, FMU3Slave

from orchestrator.fmi.files import CO_SIMULATION, MODEL_EXCHANGE
from orchestrator.fmi.states import (ALLOWED, CONTINUOUS, ERROR, EVENT, FATAL, FMU_DECIDES, FREED, INITIALIZATION,
                                     INSTANTIATED, STATE_CHANGING, STEP, STEP_FAILED, TERMINATED, FMIStateError)


def _pointer(arg) -> int | None:
    """The address an FMUstate argument holds (fmpy passes byref(state) or the state)."""
    return getattr(getattr(arg, "_obj", arg), "value", None)


class _Guarded:
    """Mixin for fmpy's FMU classes: tracks the instance's FMI state (`state`) through every
    FMI call and refuses, with an FMIStateError before the FMU sees it, a call the FMI state
    machine does not allow in that state (after an Error: see FMU_DECIDES; `check_calls =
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
    allowed = ALLOWED[False]  # the table of this class's FMI version, set per class (`__init_subclass__`)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.allowed = ALLOWED[cls.version3]
    model_exchange = False
    state = INSTANTIATED
    check_calls = True

    @property
    def fatal(self) -> bool:
        """True once a call answered Fatal."""
        return self.state == FATAL

    def _call(self, fname: str, *args):
        state = self.state
        if state not in self.allowed.get(fname, (state,)) and self.check_calls and state not in FMU_DECIDES:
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
        if fname[4:] in STATE_CHANGING:  # not get, set, doStep, derivatives: the hot path keeps the state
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


FMU_CLASSES = {(False, CO_SIMULATION): FMU2GuardedSlave, (False, MODEL_EXCHANGE): FMU2GuardedModel,
                (True, CO_SIMULATION): FMU3GuardedSlave, (True, MODEL_EXCHANGE): FMU3GuardedModel}
