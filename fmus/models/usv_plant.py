"""USVPlant, declared once: every variable of the plant of eq. 1 and the integrator's constants.

Data only, standard library only. What is generated or read from it:

- the Python plant (fmus/runtime/plant_fmu.py) registers VARIABLES by a loop and checks LIMITS;
- the native plants (fmus/build/native_models/usvplant.py, usvplanthifi.py: the contract
  part) build their ModelSpec from it: the C struct and variable table, modelDescription.xml,
  MODEL_<NAME> for each entry of INTEGRATOR (fmus/c/fmu/integrator.c), and the C range
  validator `model_check_limits` (fmus/build/generate.py, c_limits) the C plant calls;
- the docs' table of the plant's parameters (fmus/build/parameter_tables.py, docs/other_tools.md).

How it is imported: from the source tree as `fmus.models.usv_plant`; inside the built Python
plant FMU, fmus/build/python.py copies it to `models/usv_plant.py` of the FMU's package, beside
runtime/plant_fmu.py, which imports it relatively (`from ..models.usv_plant import ...`), so that the
FMU never reaches for the source tree.

A limit is (op, bound, why, phase): the value must satisfy `value op bound`; `phase` says
when it is checked: "always" (at the end of initialisation, when a tunable parameter is set
while running, when an FMU state is restored), "initialization" or "running" only. Both plants
check the limits in the order of VARIABLES and name the first parameter that breaks one, with
the message "parameter NAME = VALUE must be OP BOUND (WHY)" (while running, " at t = T s"
follows). A parameter must also be finite, always.
"""
from __future__ import annotations

from typing import NamedTuple

NAME = "USVPlant"
DESCRIPTION = "Underactuated USV, 3-DOF model of Wang et al. 2022 eq. 1, with sinusoidal disturbance"
DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 100.0, "stepSize": 0.1}
STATES = ("x", "y", "psi", "u", "v", "r")  # the continuous states chi of eq. 1, in this order

# The Gragg-Bulirsch-Stoer integrator of both languages (fmus/runtime/plant_fmu.py, integrator.c):
STEP_MAX = 0.1  # s, longest substep of a communication step
RTOL = 1e-9  # the extrapolation's tolerances
ATOL = 1e-9
SEQUENCE = (2, 4, 6, 8, 10, 12)  # midpoint substeps per extrapolation row (harmonic sequence)
MAX_HALVINGS = 10  # a substep that does not converge is halved at most this often (0.1 s / 2**10 ~ 0.1 ms)
INTEGRATOR = {"STEP_MAX": STEP_MAX, "RTOL": RTOL, "ATOL": ATOL, "SEQUENCE": SEQUENCE, "MAX_HALVINGS": MAX_HALVINGS}


class Limit(NamedTuple):
    """`value op bound` must hold (op: >, >=, <, <=), checked in `phase`; `why` ends the message."""

    op: str
    bound: float
    why: str
    phase: str = "always"  # "always", "initialization" or "running"


class Variable(NamedTuple):
    """One variable: FMI 2.0 causality and variability, type, unit (a key of fmus/runtime/guard.py's UNITS),
    start (None for a calculated output), description, limits (parameters only)."""

    name: str
    causality: str
    variability: str
    unit: str
    start: float | None
    description: str
    limits: tuple[Limit, ...] = ()
    type: str = "Real"


INERTIA = (Limit(">", 0.0, "an inertia"),)
DAMPING = (Limit(">=", 0.0, "a damping coefficient"),)
ACTUATOR = (Limit(">", 0.0, "an actuator limit", "initialization"),
            Limit(">=", 0.0, "an actuator limit; 0 = actuator lost", "running"))

VARIABLES = (
    Variable("tau_u", "input", "continuous", "N", 0.0, "surge force command (saturated at tau_u_max)"),
    Variable("tau_r", "input", "continuous", "N.m", 0.0, "yaw moment command (saturated at tau_r_max)"),
    Variable("x", "output", "continuous", "m", None, "position north in the earth frame"),
    Variable("y", "output", "continuous", "m", None, "position east in the earth frame"),
    Variable("psi", "output", "continuous", "rad", None, "heading (not wrapped, continuous)"),
    Variable("u", "output", "continuous", "m/s", None, "surge velocity (body frame)"),
    Variable("v", "output", "continuous", "m/s", None, "sway velocity (body frame)"),
    Variable("r", "output", "continuous", "rad/s", None, "yaw rate"),
    Variable("tau_du", "output", "continuous", "N", None, "surge disturbance acting now (ground truth)"),
    Variable("tau_dv", "output", "continuous", "N", None, "sway disturbance acting now (ground truth)"),
    Variable("tau_dr", "output", "continuous", "N.m", None, "yaw disturbance acting now (ground truth)"),
    # Table 1 of the paper (Do and Pan's model ship)
    Variable("m11", "parameter", "fixed", "kg", 25.8, "inertia incl. added mass m11 (Table 1)", INERTIA),
    Variable("m22", "parameter", "fixed", "kg", 33.8, "inertia incl. added mass m22 (Table 1)", INERTIA),
    Variable("m33", "parameter", "fixed", "kg.m2", 2.76, "inertia incl. added mass m33 (Table 1)", INERTIA),
    Variable("d11", "parameter", "fixed", "kg/s", 12.0, "linear hydrodynamic damping d11 (Table 1)", DAMPING),
    Variable("d22", "parameter", "fixed", "kg/s", 17.0, "linear hydrodynamic damping d22 (Table 1)", DAMPING),
    Variable("d33", "parameter", "fixed", "kg.m2/s", 0.5, "linear hydrodynamic damping d33 (Table 1)", DAMPING),
    Variable("x0", "parameter", "fixed", "m", 0.0, "initial x: position north in the earth frame"),
    Variable("y0", "parameter", "fixed", "m", 0.0, "initial y: position east in the earth frame"),
    Variable("psi0", "parameter", "fixed", "rad", 0.0, "initial psi: heading (not wrapped, continuous)"),
    Variable("u0", "parameter", "fixed", "m/s", 0.0, "initial u: surge velocity (body frame)"),
    Variable("v0", "parameter", "fixed", "m/s", 0.0, "initial v: sway velocity (body frame)"),
    Variable("r0", "parameter", "fixed", "rad/s", 0.0, "initial r: yaw rate"),
    # the contract's disturbance tau_d,a(t) = dist_a_bias + dist_a_amp sin(dist_a_omega t)
    Variable("dist_u_bias", "parameter", "tunable", "N", 0.0,
             "surge disturbance bias: tau_du = bias + amp*sin(omega*t) (tunable)"),
    Variable("dist_u_amp", "parameter", "tunable", "N", 0.0, "surge disturbance amplitude (tunable)"),
    Variable("dist_u_omega", "parameter", "tunable", "rad/s", 0.0, "surge disturbance angular frequency (tunable)"),
    Variable("dist_v_bias", "parameter", "tunable", "N", 0.0,
             "sway disturbance bias: tau_dv = bias + amp*sin(omega*t) (tunable)"),
    Variable("dist_v_amp", "parameter", "tunable", "N", 0.0, "sway disturbance amplitude (tunable)"),
    Variable("dist_v_omega", "parameter", "tunable", "rad/s", 0.0, "sway disturbance angular frequency (tunable)"),
    Variable("dist_r_bias", "parameter", "tunable", "N.m", 0.0,
             "yaw disturbance bias: tau_dr = bias + amp*sin(omega*t) (tunable)"),
    Variable("dist_r_amp", "parameter", "tunable", "N.m", 0.0, "yaw disturbance amplitude (tunable)"),
    Variable("dist_r_omega", "parameter", "tunable", "rad/s", 0.0, "yaw disturbance angular frequency (tunable)"),
    Variable("tau_u_max", "parameter", "tunable", "N", 48.0,
             "surge force saturation |tau_u| <= tau_u_max (Table 1; tunable, >= 0)", ACTUATOR),
    Variable("tau_r_max", "parameter", "tunable", "N.m", 48.0,
             "yaw moment saturation |tau_r| <= tau_r_max (Table 1; tunable, >= 0)", ACTUATOR),
)
