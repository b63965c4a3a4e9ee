"""The FMI state machine an Instance tracks: the states, the calls allowed in each
(`ALLOWED`, by FMI version), and FMIStateError for a call the host refuses."""
from __future__ import annotations

from fmpy.fmi1 import FMICallException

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
FMU_DECIDES = frozenset({ERROR, STEP_FAILED})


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


ALLOWED = {False: _allowed_states(False), True: _allowed_states(True)}
# The calls (without their fmi2/fmi3 prefix) after which `_Guarded._advance` may change the state.
STATE_CHANGING = frozenset({"EnterInitializationMode", "ExitInitializationMode", "EnterEventMode",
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
