"""Closed-loop metrics of one run, from the recorded outputs.

Sample alignment (`sampled`): the controller's outputs recorded at t_{k+1} (its doStep
from t_k) are what it computed at the sample t_k from the plant's state at t_k (reference,
command, observer estimate). So the tracking error at t_k pairs the plant's row k with the
controller's row k + 1, and likewise the observer error. Position error is measured
against the controller's `x_ref`, `y_ref` (the reference after the transition process,
which is the true reference once the vessel is within 1 m of it, eq. 9).
"""
from __future__ import annotations

import numpy as np

from contract import CONTROLLER_SIGNALS, PLANT_SIGNALS
from orchestrator.spec.scenario import Scenario

SETTLE_BAND = 0.2  # m: settling time is when the position error stays below this

METRICS = {
    "rms_position_error": "m, RMS of |(x, y) - (x_ref, y_ref)| over [t_settle, end]",
    "max_position_error": "m, max of the same over [t_settle, end]",
    "mean_cross_track_error": "m, mean distance to the reference path over [t_settle, end]",
    "max_cross_track_error": "m, max distance to the reference path over [t_settle, end]",
    "settling_time": f"s, from when the position error stays below {SETTLE_BAND} m (NaN: never)",
    "peak_tau_u": "N, max |tau_u| commanded",
    "peak_tau_r": "N.m, max |tau_r| commanded",
    "max_dtau_u": "N, max |tau_u change| between steps",
    "max_dtau_r": "N.m, max |tau_r change| between steps",
    "observer_rms_error_u": "N, RMS of tau_du_hat - tau_du over [t_settle, end]",
    "observer_rms_error_v": "N, RMS of tau_dv_hat - tau_dv over [t_settle, end]",
    "observer_rms_error_r": "N.m, RMS of tau_dr_hat - tau_dr over [t_settle, end]",
    "solve_time_median": "s, median QP solve time",
    "solve_time_p95": "s, 95th percentile QP solve time",
    "solve_time_max": "s, max QP solve time",
    "solver_failures": "count of steps whose solver_status is not 0",
}


def signal_columns(scenario: Scenario) -> dict[str, str]:
    """Recorded column of each contract signal: {"plant.x": "plant.north", ...}.

    Keys are `plant.<contract name>` and `controller.<contract name>`; values the
    `<instance>.<variable>` columns through the scenario's roles and mappings.
    """
    out = {}
    for role, names in (("plant", PLANT_SIGNALS), ("controller", CONTROLLER_SIGNALS)):
        for name in names:
            column = scenario.signal(role, name)
            if column is not None:
                out[f"{role}.{name}"] = column
    return out


def signal(outputs: dict[str, np.ndarray], signals: dict[str, str], key: str) -> np.ndarray | None:
    """The recorded column (n,) of the contract signal `key` ("plant.x"), None if not recorded."""
    name = signals.get(key)
    return outputs.get(name) if name is not None else None


def sampled(outputs: dict[str, np.ndarray], signals: dict[str, str], key: str) -> np.ndarray | None:
    """The contract signal `key` at the sample times t_k = time[:-1], shape (n - 1,): the
    plant's rows k, the controller's rows k + 1 (what it computed at t_k); None if not recorded."""
    column = signal(outputs, signals, key)
    if column is None:
        return None
    return column[1:] if key.startswith("controller.") else column[:-1]


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else np.nan


def _max(a: np.ndarray) -> float:
    return float(np.max(a)) if a.size else np.nan


def path_distance(points: np.ndarray, path: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Distance (m) of each of `points` (n, 2) to the polyline `path` (m, 2), shape (n,)."""
    if len(path) < 2:
        return np.linalg.norm(points - path[:1], axis=1) if len(path) else np.full(len(points), np.nan)
    a, b = path[:-1], path[1:]
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    out = np.empty(len(points))
    for s in range(0, len(points), chunk):  # chunks bound the (chunk, m) temporary arrays
        p = points[s:s + chunk, None, :]
        u = np.clip(np.einsum("nmj,mj->nm", p - a, ab) / ab2, 0.0, 1.0)
        d = p - (a + u[..., None] * ab)
        out[s:s + chunk] = np.sqrt(np.min(np.einsum("nmj,nmj->nm", d, d), axis=1))
    return out


def compute_metrics(time: np.ndarray, outputs: dict[str, np.ndarray], signals: dict[str, str],
                    t_settle: float) -> dict[str, float]:
    """The metrics of METRICS (NaN where a signal is missing or the window is empty).

    time: (n,) s; outputs: recorded columns (n,); signals: `signal_columns(scenario)`.
    """
    def at_tk(key):
        return sampled(outputs, signals, key)

    m = {k: np.nan for k in METRICS}
    n = len(time)
    if n < 2:
        return m
    tk = time[:-1]  # the sample times
    window = tk >= t_settle - 1e-9
    x, y, xr, yr = at_tk("plant.x"), at_tk("plant.y"), at_tk("controller.x_ref"), at_tk("controller.y_ref")
    if all(s is not None for s in (x, y, xr, yr)):
        err = np.hypot(x - xr, y - yr)
        m["rms_position_error"] = _rms(err[window])
        m["max_position_error"] = _max(err[window])
        above = np.nonzero(~(err < SETTLE_BAND))[0]
        if len(above) == 0:
            m["settling_time"] = float(tk[0])
        elif above[-1] + 1 < len(err):
            m["settling_time"] = float(tk[above[-1] + 1])
        if window.any():
            pts = np.column_stack([x[window], y[window]])
            ref = np.column_stack([xr[window], yr[window]])
            cte = path_distance(pts, ref)
            m["mean_cross_track_error"] = float(np.mean(cte))
            m["max_cross_track_error"] = float(np.max(cte))
    for axis in ("u", "r"):
        tau, recorded = at_tk(f"controller.tau_{axis}"), signal(outputs, signals, f"controller.tau_{axis}")
        if tau is not None:
            m[f"peak_tau_{axis}"] = float(np.max(np.abs(tau)))
            m[f"max_dtau_{axis}"] = float(np.max(np.abs(np.diff(recorded))))
    for axis in ("u", "v", "r"):
        est, true = at_tk(f"controller.tau_d{axis}_hat"), at_tk(f"plant.tau_d{axis}")
        if est is not None and true is not None:
            m[f"observer_rms_error_{axis}"] = _rms((est - true)[window])
    solve = at_tk("controller.solve_time")
    if solve is not None:
        m["solve_time_median"] = float(np.median(solve))
        m["solve_time_p95"] = float(np.percentile(solve, 95))
        m["solve_time_max"] = float(np.max(solve))
    status = at_tk("controller.solver_status")
    if status is not None:
        m["solver_failures"] = float(np.count_nonzero(status != 0))
    return m
