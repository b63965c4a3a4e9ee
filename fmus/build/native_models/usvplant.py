"""USVPlant in C: the variables, limits and integrator constants of the plant's declaration
(fmus/models/usv_plant.py), the same the Python plant registers, so the two FMUs offer the
same interface and refuse the same values; the states of eq. 1 for model exchange."""
from dataclasses import replace

from fmus.models import usv_plant as declared
from fmus.build.spec import ModelSpec, Variable


def declared_variables(**overrides) -> list[Variable]:
    """The declaration's variables as the native spec's (outputs calculated); overrides: {name:
    dict of Variable fields} to change (USVPlantHiFi's descriptions)."""
    out = [Variable(name=v.name, type=v.type, causality=v.causality, variability=v.variability,
                    description=v.description, start=v.start, unit=v.unit,
                    initial="calculated" if v.causality == "output" else None, limits=v.limits)
           for v in declared.VARIABLES]
    unknown = set(overrides) - {v.name for v in out}
    if unknown:
        raise ValueError(f"{declared.NAME} declares no variables {sorted(unknown)}")
    return [replace(v, **overrides.get(v.name, {})) for v in out]


MODEL = ModelSpec(
    name=declared.NAME,
    description=declared.DESCRIPTION + " (native C, no Python at run time)",
    variables=declared_variables(),
    states=declared.STATES,
    constants=declared.INTEGRATOR,
    default_experiment=declared.DEFAULT_EXPERIMENT,
)
