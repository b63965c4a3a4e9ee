"""The FMU interface contract as data: names, causalities, units, default connections and
result columns (docs/interface.md explains them). Pure data, no imports of the project:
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

#: {role: its variables}: what a scenario's mapping may rename
ROLE_VARIABLES = {"plant": PLANT_VARIABLES, "controller": CONTROLLER_VARIABLES}

#: {model identifier: {variable: causality}}: what `usv-cosim validate` checks
CONTRACTS = {
    PLANT_MODEL: {v.name: v.causality for v in PLANT_VARIABLES},
    CONTROLLER_MODEL: {v.name: v.causality for v in CONTROLLER_VARIABLES},
}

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
