"""A toy native model for the tests of the generic FMI layer: every variable type, no
continuous states (co-simulation only), the model's own data in FMU states."""
from fmus.build.spec import ModelSpec, Variable

MODEL = ModelSpec(
    name="Counter",
    description="counts steps and integrates its input (test model of the generic FMI layer)",
    model_exchange=False,
    variables=(
        Variable("u", "Real", "input", "continuous", "the input integrated into total", start=0.0, unit="m"),
        Variable("increment", "Integer", "parameter", "fixed", "added to count every step (>= 0)", start=1),
        Variable("enabled", "Boolean", "parameter", "tunable", "count only while true", start=True),
        Variable("label", "String", "parameter", "fixed", "a name, 1 to 16 bytes", start="counter", max_length=16),
        Variable("count", "Integer", "output", "discrete", "sum of the increments so far", initial="calculated"),
        Variable("total", "Real", "output", "continuous", "integral of u", unit="m", initial="calculated"),
        Variable("steps", "Integer", "output", "discrete", "doStep calls so far (kept in the model's own data)",
                 initial="calculated"),
    ),
)
