"""USVPlantHiFi in C: CyberShip II, a 1:70 model of a supply ship, with the parameters identified
by Skjetne, Smogeli and Fossen (2004), "A nonlinear ship manoeuvering model: identification
and adaptive control with experiments for a model ship", Modeling, Identification and Control
25(1):3-27, doi:10.4173/mic.2004.1.1 (their identified-parameter table of CyberShip II; the
paper's Table 1 is a diagonal simplification of it: m11 = m - X_udot = 25.8, m22 = m - Y_vdot
= 33.8, m33 = Iz - N_rdot = 2.76).

The interface contract (docs/interface.md) is the plant's declaration (fmus/models/usv_plant.py:
the Python plant's names, units, descriptions and limits, and its integrator constants), minus its
Table 1 coefficients m11..d33; this model has its own vessel, current and actuator parameters,
and outputs what the current and the actuators do. VESSEL, ACTUATORS and CURRENT are the one
table of the model's parameters, LIMITS their ranges: the C model reads them as FMU parameters
and checks the ranges with the generated model_check_limits, the tests' numpy model
(tests/hifi_model.py) imports them.
"""
from fmus.models import usv_plant as declared
from fmus.models.usv_plant import Limit
from fmus.build.native_models.usvplant import declared_variables
from fmus.build.spec import ModelSpec, Variable

# name: (value, unit, description). Hydrodynamic derivatives in Fossen's notation; X_uu is
# X_|u|u, Y_rv is Y_|r|v (the force Y_|r|v |r| v), and so on.
VESSEL = {
    "m": (23.8, "kg", "rigid-body mass"),
    "Iz": (1.76, "kg.m2", "rigid-body moment of inertia about z (at the body origin)"),
    "xg": (0.046, "m", "x of the centre of gravity from the body origin"),
    "X_udot": (-2.0, "kg", "added mass in surge: M_A[0,0] = -X_udot"),
    "Y_vdot": (-10.0, "kg", "added mass in sway: M_A[1,1] = -Y_vdot"),
    "Y_rdot": (0.0, "kg.m", "added mass sway-yaw: M_A[1,2] = -Y_rdot"),
    "N_vdot": (0.0, "kg.m", "added mass yaw-sway: M_A[2,1] = -N_vdot"),
    "N_rdot": (-1.0, "kg.m2", "added moment of inertia in yaw: M_A[2,2] = -N_rdot"),
    "X_u": (-0.72253, "kg/s", "linear surge damping: D[0,0] includes -X_u"),
    "X_uu": (-1.32742, "kg/m", "quadratic surge damping X_|u|u: D[0,0] includes -X_uu |u_r|"),
    "X_uuu": (-5.86643, "kg.s/m2", "cubic surge damping X_uuu: D[0,0] includes -X_uuu u_r^2"),
    "Y_v": (-0.88965, "kg/s", "linear sway damping: D[1,1] includes -Y_v"),
    "Y_vv": (-36.47287, "kg/m", "Y_|v|v: D[1,1] includes -Y_vv |v_r|"),
    "Y_rv": (-0.805, "kg", "Y_|r|v: D[1,1] includes -Y_rv |r|"),
    "Y_r": (-7.250, "kg.m/s", "linear sway-yaw damping: D[1,2] includes -Y_r"),
    "Y_vr": (-0.845, "kg", "Y_|v|r: D[1,2] includes -Y_vr |v_r|"),
    "Y_rr": (-3.450, "kg.m", "Y_|r|r: D[1,2] includes -Y_rr |r|"),
    "N_v": (0.03130, "kg.m/s", "linear yaw-sway damping: D[2,1] includes -N_v"),
    "N_vv": (3.95645, "kg", "N_|v|v: D[2,1] includes -N_vv |v_r|"),
    "N_rv": (0.130, "kg.m", "N_|r|v: D[2,1] includes -N_rv |r|"),
    "N_r": (-1.900, "kg.m2/s", "linear yaw damping: D[2,2] includes -N_r"),
    "N_vr": (0.080, "kg.m", "N_|v|r: D[2,2] includes -N_vr |v_r|"),
    "N_rr": (-0.750, "kg.m2", "N_|r|r: D[2,2] includes -N_rr |r|"),
}
# The thrusters: first-order lag towards the saturated command, rate-limited (tau_u_max and
# tau_r_max are the contract's parameters, taken from the Python plant).
ACTUATORS = {
    "tau_u_lag": (0.2, "s", "time constant of the surge thrust's first-order lag behind the saturated command"),
    "tau_r_lag": (0.2, "s", "time constant of the yaw moment's first-order lag behind the saturated command"),
    "tau_u_rate_max": (100.0, "N/s", "rate limit of the surge thrust |d tau_u_act / dt|"),
    "tau_r_rate_max": (100.0, "N.m/s", "rate limit of the yaw moment |d tau_r_act / dt|"),
}
CURRENT = {
    "current_speed": (0.0, "m/s", "ocean current speed, constant in the earth frame (tunable, >= 0)"),
    "current_direction": (0.0, "rad", "direction the current flows towards, from x (north) to y (east) (tunable)"),
}
TUNABLE = set(CURRENT)
POSITIVE = (Limit(">", 0.0, "a time constant or rate limit"),)
LIMITS = {  # the ranges of single parameters; usv_plant_hifi.c checks those that combine several
    "m": (Limit(">", 0.0, "the mass"),),
    "Iz": (Limit(">", 0.0, "the moment of inertia"),),
    **{name: POSITIVE for name in ACTUATORS},
    "current_speed": (Limit(">=", 0.0, "a speed"),),
}
ACTUATOR_STATES = {
    "tau_u_act": ("N", "surge thrust the actuator delivers now (after saturation, lag and rate limit)"),
    "tau_r_act": ("N.m", "yaw moment the actuator delivers now (after saturation, lag and rate limit)"),
}
CURRENT_FORCES = {
    "tau_cu": ("N", "surge force the current adds now (hydrodynamic force at the relative velocity minus that "
                    "in still water, plus M_A nu_c_dot)"),
    "tau_cv": ("N", "sway force the current adds now (as tau_cu)"),
    "tau_cr": ("N.m", "yaw moment the current adds now (as tau_cu)"),
}
STATES = ("x", "y", "psi", "u", "v", "r", *ACTUATOR_STATES)


TABLE_1 = ("m11", "m22", "m33", "d11", "d22", "d33")  # the declaration's vessel, which this one replaces


def _contract() -> list[Variable]:
    """The plant's declared variables without its Table 1 coefficients, the commands described
    as going through the actuators."""
    overrides = {
        "tau_u": {"description": "surge force command (saturated at tau_u_max, then lagged and rate-limited)"},
        "tau_r": {"description": "yaw moment command (saturated at tau_r_max, then lagged and rate-limited)"},
        "tau_u_max": {"description": "surge thrust saturation |tau_u_act| <= tau_u_max (tunable, >= 0)"},
        "tau_r_max": {"description": "yaw moment saturation |tau_r_act| <= tau_r_max (tunable, >= 0)"},
    }
    return [v for v in declared_variables(**overrides) if v.name not in TABLE_1]


def _parameters(table: dict) -> list[Variable]:
    return [Variable(name, "Real", "parameter", "tunable" if name in TUNABLE else "fixed", description,
                     start=value, unit=unit, limits=LIMITS.get(name, ()))
            for name, (value, unit, description) in table.items()]


def _outputs(table: dict) -> list[Variable]:
    return [Variable(name, "Real", "output", "continuous", description, unit=unit, initial="calculated")
            for name, (unit, description) in table.items()]


MODEL = ModelSpec(
    name="USVPlantHiFi",
    description="CyberShip II, 3-DOF with full rigid-body and added-mass matrices, Coriolis, linear and "
                "nonlinear damping (Skjetne, Smogeli and Fossen 2004, Modeling, Identification and Control "
                "25(1), identified-parameter table), ocean current through the relative velocity, thruster "
                "lag, rate limit and saturation, and the contract's additive disturbance (native C)",
    variables=[*_contract(), *_outputs(ACTUATOR_STATES), *_outputs(CURRENT_FORCES), *_parameters(VESSEL),
               *_parameters(ACTUATORS), *_parameters(CURRENT)],
    states=STATES,
    constants=declared.INTEGRATOR,  # the plants' integrator settings
    default_experiment=declared.DEFAULT_EXPERIMENT,
)
