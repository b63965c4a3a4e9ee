"""The one package that touches fmpy; this module names its parts' public names:
FMU files (files.py), the values of their variables (values.py), the FMI state machine
(states.py), fmpy's FMU classes guarded by it (guarded.py), the FMUs' log routing
(logs.py), `Instance` (instance.py) and model-exchange integration (model_exchange.py).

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

from fmpy.model_description import ModelDescription, ScalarVariable  # noqa: F401 (also for bind)

from orchestrator.fmi.files import (BUILTIN_FMUS, CO_SIMULATION, EXTRACTION_PREFIX, FMU_DIR_ENV,  # noqa: F401
                                    INTERFACES, MODEL_EXCHANGE, NATIVE_FMUS, NATIVE_MODELS, builtin_dir,
                                    default_interface, extracted_dir, extraction_root, fmi3, info, interfaces, lookup,
                                    model_description, remove_stale_extractions, resolve_fmu, simulate_briefly,
                                    validate, validate_ssp, variables)
from orchestrator.fmi.guarded import (FMU2GuardedModel, FMU2GuardedSlave, FMU3GuardedModel,  # noqa: F401
                                      FMU3GuardedSlave)
from orchestrator.fmi.instance import Batch, Instance  # noqa: F401
from orchestrator.fmi.logs import STATUS  # noqa: F401
from orchestrator.fmi.model_exchange import DEFAULT_RELATIVE_TOLERANCE, ContinuousTime  # noqa: F401
from orchestrator.fmi.states import (CONTINUOUS, ERROR, EVENT, FATAL, FREED, INITIALIZATION,  # noqa: F401
                                     INSTANTIATED, STEP, STEP_FAILED, TERMINATED, FMIStateError)
from orchestrator.fmi.values import (NUMERIC, enumeration_items, of_type, typed_value,  # noqa: F401
                                     value_kind)
