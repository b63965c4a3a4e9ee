"""USVController in C: the variables of the controller's declaration (fmus/models/usv_controller.py),
the ones the Python controller FMU registers, so the two FMUs offer the same interface;
co-simulation only (a sampled controller).

Besides the model directory's C files the FMU carries OSQP's sources from the osqp package and
the parameter table generated from the declaration (fmus/build/controller_table.py)."""
from fmus.build import controller_core, controller_table
from fmus.models import usv_controller as declaration
from fmus.build.spec import ModelSpec, Variable

def _variable(v) -> Variable:
    """The native spec's variable of a declared one (as the Python FMU's model description has it)."""
    start = 0.0 if v.causality == "input" else controller_table.c_start(v)
    return Variable(name=v.name, type=v.type, causality=v.causality, variability=v.variability,
                    description=v.description, start=start, unit=v.unit,
                    initial="calculated" if v.causality == "output" else None,
                    declared_type=v.declared_type, items=tuple(v.items.items()) if v.items else (),
                    **({"max_length": v.max_bytes} if v.type == "String" else {}))


MODEL = ModelSpec(
    name=declaration.NAME,
    description=declaration.DESCRIPTION + " (native C with OSQP, no Python at run time)",
    variables=[_variable(v) for v in controller_table.variables()],
    model_exchange=False,
    default_experiment={"startTime": declaration.DEFAULT_EXPERIMENT["start_time"],
                        "stopTime": declaration.DEFAULT_EXPERIMENT["stop_time"],
                        "stepSize": declaration.DEFAULT_EXPERIMENT["step_size"]},
)


def extra_sources() -> dict[str, bytes]:
    """Files of sources/ beyond the model directory's: OSQP, the generated parameter table."""
    files = controller_core.osqp_files()
    files.update({name: text.encode() for name, text in controller_table.c_files(with_model_glue=True).items()})
    return files


THIRD_PARTY = controller_core.third_party()  # OSQP's .c files, compiled without -Werror
