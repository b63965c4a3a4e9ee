"""USVPlant in C: the variables of the Python plant (fmus/plant_fmu.py), taken from it, so
the two FMUs offer the same interface; the states of eq. 1 for model exchange."""
from fmus.native.spec import ModelSpec, pythonfmu_variables
from fmus.plant_fmu import ATOL, H_MAX, RTOL, STATE, USVPlant

MODEL = ModelSpec(
    name="USVPlant",
    description=USVPlant.description + " (native C, no Python at run time)",
    variables=pythonfmu_variables(USVPlant),
    states=STATE,
    constants={"STEP_MAX": H_MAX, "RTOL": RTOL, "ATOL": ATOL},  # the Python plant's integrator settings
    default_experiment={"startTime": USVPlant.default_experiment.start_time,
                        "stopTime": USVPlant.default_experiment.stop_time,
                        "stepSize": USVPlant.default_experiment.step_size},
)
