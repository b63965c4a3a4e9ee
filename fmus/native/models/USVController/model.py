"""USVController in C: the variables of the Python controller FMU (fmus/controller_fmu.py), taken
from it, so the two FMUs offer the same interface; co-simulation only (a sampled controller).

Besides the model directory's C files the FMU carries OSQP's sources from the osqp package and
the parameter table generated from the Python FMU (fmus/native_controller.py)."""
from fmus import controller_table, native_controller
from fmus.native.spec import ModelSpec, pythonfmu_variables

USVController = controller_table.python_fmu_class()

MODEL = ModelSpec(
    name="USVController",
    description=USVController.description + " (native C with OSQP, no Python at run time)",
    variables=pythonfmu_variables(USVController, trajectory_file={"max_length": 4095}),
    model_exchange=False,
    default_experiment={"startTime": USVController.default_experiment.start_time,
                        "stopTime": USVController.default_experiment.stop_time,
                        "stepSize": USVController.default_experiment.step_size},
)


def extra_sources() -> dict[str, bytes]:
    """Files of sources/ beyond the model directory's: OSQP, the generated parameter table."""
    files = native_controller.osqp_files()
    files.update({name: text.encode() for name, text in controller_table.c_files(with_model_glue=True).items()})
    return files


THIRD_PARTY = native_controller.third_party()  # OSQP's .c files, compiled without -Werror
