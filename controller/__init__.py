"""usv-cosim controller: the quasi-infinite-horizon MPC tracking controller of Wang et al. (2022).

Pure Python (numpy, scipy, osqp), no FMI. Modules: vessel, trajectory, flatness,
sway_reference, transition, observer, wave_observer, mpc, terminal, predictor, tracking.
Imports inside the package are relative, so it can be copied elsewhere under another name.
"""
from .tracking import ControlOutput, ControllerConfig, TrackingController, preset
from .trajectory import line, sine, waypoints, waypoints_from_csv
from .vessel import VesselParams, dynamics, jacobians

__all__ = [
    "ControlOutput", "ControllerConfig", "TrackingController", "preset",
    "line", "sine", "waypoints", "waypoints_from_csv",
    "VesselParams", "dynamics", "jacobians",
]
