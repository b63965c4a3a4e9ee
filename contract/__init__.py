"""The FMU interface contract as data: names, causalities, units, the parameters the
orchestrator relies on, default connections and result columns (docs/interface.md explains
them). Pure data, no imports of the project:
`fmus`, `controller` and `orchestrator` may all import it.

SI units throughout, angles in rad; eta = [x, y, psi] in the earth frame, nu = [u, v, r]
in the body frame.
"""
from __future__ import annotations

from typing import NamedTuple


class Variable(NamedTuple):
    """One variable of the contract: name, causality ("input"/"output"), SI unit ("" if
    dimensionless), meaning."""

    name: str
    causality: str
    unit: str
    meaning: str


PLANT_MODEL = "USVPlant"
CONTROLLER_MODEL = "USVController"
HIFI_PLANT_MODEL = "USVPlantHiFi"  # native only: CyberShip II, the contract's plant names
ROLES = ("plant", "controller")

PLANT_VARIABLES = (
    Variable("tau_u", "input", "N", "surge force command"),
    Variable("tau_r", "input", "N.m", "yaw moment command"),
    Variable("x", "output", "m", "north position in the earth frame"),
    Variable("y", "output", "m", "east position in the earth frame"),
    Variable("psi", "output", "rad", "heading (continuous, not wrapped)"),
    Variable("u", "output", "m/s", "surge velocity (body frame)"),
    Variable("v", "output", "m/s", "sway velocity (body frame)"),
    Variable("r", "output", "rad/s", "yaw rate"),
    Variable("tau_du", "output", "N", "surge disturbance acting now (ground truth)"),
    Variable("tau_dv", "output", "N", "sway disturbance acting now (ground truth)"),
    Variable("tau_dr", "output", "N.m", "yaw disturbance acting now (ground truth)"),
)

CONTROLLER_VARIABLES = (
    Variable("x", "input", "m", "measured north position"),
    Variable("y", "input", "m", "measured east position"),
    Variable("psi", "input", "rad", "measured heading"),
    Variable("u", "input", "m/s", "measured surge velocity"),
    Variable("v", "input", "m/s", "measured sway velocity"),
    Variable("r", "input", "rad/s", "measured yaw rate"),
    Variable("tau_u", "output", "N", "surge force command"),
    Variable("tau_r", "output", "N.m", "yaw moment command"),
    Variable("x_ref", "output", "m", "reference north position tracked at this step"),
    Variable("y_ref", "output", "m", "reference east position tracked at this step"),
    Variable("psi_ref", "output", "rad", "reference heading"),
    Variable("u_ref", "output", "m/s", "reference surge velocity"),
    Variable("v_ref", "output", "m/s", "reference sway velocity"),
    Variable("r_ref", "output", "rad/s", "reference yaw rate"),
    Variable("tau_du_hat", "output", "N", "observer estimate of tau_du"),
    Variable("tau_dv_hat", "output", "N", "observer estimate of tau_dv"),
    Variable("tau_dr_hat", "output", "N.m", "observer estimate of tau_dr"),
    Variable("solver_status", "output", "", "QP status of the last solve (0 = solved)"),
    Variable("solve_time", "output", "s", "wall time of the last QP solve"),
)


class Parameter(NamedTuple):
    """A parameter of the contract that the orchestrator sets or reads: name, FMI type, SI
    unit ("" if dimensionless), meaning, and `required`: every FMU in the role must have it
    (else the orchestrator uses it where the FMU has it)."""

    name: str
    type: str
    unit: str
    meaning: str
    required: bool = False


#: the controller's sample period, which the timing report and the export read
SAMPLE_TIME = "sample_time"
#: the controller's measurement-delay compensation, which a scenario with a delayed link sets
MEASUREMENT_DELAY = "measurement_delay"
#: the controller's actuation-delay compensation, which `usv-cosim export` lengthens for Jacobi
ACTUATION_DELAY = "actuation_delay"

CONTROLLER_TIMING = (
    Parameter(SAMPLE_TIME, "Real", "s", "sample period: the controller samples its inputs and sets its command "
              "every sample_time, holding it between samples with a shorter communication step", required=True),
    Parameter(MEASUREMENT_DELAY, "Real", "s", "age of the measured state the controller receives (a sensor or "
              "link delay, whole samples): it predicts the state forward over it"),
    Parameter(ACTUATION_DELAY, "Real", "s", "time from a sample until its command acts on the plant: the "
              "controller predicts the state to then and tracks the reference of that time"),
)

#: the controller's model of the vessel (eq. 1: M = diag(m11, m22, m33), D = diag(d11, d22, d33)),
#: which `usv-cosim identify` fits
CONTROLLER_MODEL_PARAMETERS = (
    Parameter("m11", "Real", "kg", "surge mass (rigid body and added mass)"),
    Parameter("m22", "Real", "kg", "sway mass (rigid body and added mass)"),
    Parameter("m33", "Real", "kg.m2", "yaw moment of inertia (rigid body and added)"),
    Parameter("d11", "Real", "kg/s", "linear surge damping"),
    Parameter("d22", "Real", "kg/s", "linear sway damping"),
    Parameter("d33", "Real", "kg.m2/s", "linear yaw damping"),
)

#: the bounds of the controller's applied command (eq. 27/28), which `usv-cosim identify` observes
CONTROLLER_COMMAND_LIMITS = (
    Parameter("tau_min_u", "Real", "N", "lowest surge force command"),
    Parameter("tau_max_u", "Real", "N", "highest surge force command"),
    Parameter("tau_min_r", "Real", "N.m", "lowest yaw moment command"),
    Parameter("tau_max_r", "Real", "N.m", "highest yaw moment command"),
)

CONTROLLER_PARAMETERS = CONTROLLER_TIMING + CONTROLLER_MODEL_PARAMETERS + CONTROLLER_COMMAND_LIMITS

#: the plant parameters `usv-cosim identify` sets where the plant has them: the disturbance
#: tau_d = bias + amp sin(omega t) per axis, off during its manoeuvres, and the state at rest
PLANT_DISTURBANCE = tuple(Parameter(f"dist_{axis}_{kind}", "Real", unit, f"{axis} disturbance {kind}")
                          for axis, unit in (("u", "N"), ("v", "N"), ("r", "N.m")) for kind in ("bias", "amp"))
PLANT_INITIAL_STATE = (
    Parameter("x0", "Real", "m", "initial north position"),
    Parameter("y0", "Real", "m", "initial east position"),
    Parameter("psi0", "Real", "rad", "initial heading"),
    Parameter("u0", "Real", "m/s", "initial surge velocity"),
    Parameter("v0", "Real", "m/s", "initial sway velocity"),
    Parameter("r0", "Real", "rad/s", "initial yaw rate"),
)
#: the plant's actuator saturation, which `usv-cosim identify` reports beside the limits it observes
PLANT_ACTUATOR_LIMITS = (
    Parameter("tau_u_max", "Real", "N", "surge force saturation"),
    Parameter("tau_r_max", "Real", "N.m", "yaw moment saturation"),
)
PLANT_PARAMETERS = PLANT_DISTURBANCE + PLANT_INITIAL_STATE + PLANT_ACTUATOR_LIMITS

#: {role: its variables}: what a scenario's mapping may rename
ROLE_VARIABLES = {"plant": PLANT_VARIABLES, "controller": CONTROLLER_VARIABLES}

#: {role: the contract's parameters}
ROLE_PARAMETERS = {"plant": PLANT_PARAMETERS, "controller": CONTROLLER_PARAMETERS}

#: {model identifier: {variable: causality}}: what `usv-cosim validate` checks (with the
#: parameters its role requires, `required`)
CONTRACTS = {
    PLANT_MODEL: {v.name: v.causality for v in PLANT_VARIABLES},
    CONTROLLER_MODEL: {v.name: v.causality for v in CONTROLLER_VARIABLES},
}

#: {model identifier: the role it plays}
MODEL_ROLES = {PLANT_MODEL: "plant", CONTROLLER_MODEL: "controller"}

#: the String parameters that name a file the FMU reads (the controller's waypoints: a CSV
#: of t,x,y rows); an SSP archive binds them to a file inside itself
FILE_PARAMETERS = ("trajectory_file",)

#: the default connections (the roles' variables of the same name, through each mapping)
PLANT_TO_CONTROLLER = ("x", "y", "psi", "u", "v", "r")
CONTROLLER_TO_PLANT = ("tau_u", "tau_r")

#: the outputs each role records; metrics and plots read them as "<role>.<name>"
PLANT_SIGNALS = tuple(v.name for v in PLANT_VARIABLES if v.causality == "output")
CONTROLLER_SIGNALS = tuple(v.name for v in CONTROLLER_VARIABLES if v.causality == "output")

#: result files of a run folder; results.csv has the column TIME_COLUMN, then
#: "<instance>.<variable>" for every recorded output
RESULTS_CSV = "results.csv"
METRICS_JSON = "metrics.json"
TIME_COLUMN = "time"


def column(instance: str, variable: str) -> str:
    """The results.csv column of `variable` of FMU instance `instance`."""
    return f"{instance}.{variable}"


def required(role: str | None) -> tuple[Parameter, ...]:
    """The parameters every FMU in `role` must have (none for an FMU without a role)."""
    return tuple(p for p in ROLE_PARAMETERS.get(role, ()) if p.required)
