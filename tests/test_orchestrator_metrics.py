"""Metrics on synthetic recordings whose values are known in closed form."""
from __future__ import annotations

import math

import numpy as np
import pytest

from orchestrator.report.metrics import compute_metrics, path_distance

H = 0.1
T = np.arange(0, 301) * H  # 0 .. 30 s
SIGNALS = {f"plant.{n}": f"p.{n}" for n in ("x", "y", "tau_du", "tau_dv", "tau_dr")}
SIGNALS.update({f"controller.{n}": f"c.{n}" for n in (
    "x_ref", "y_ref", "tau_u", "tau_r", "tau_du_hat", "tau_dv_hat", "tau_dr_hat", "solve_time", "solver_status")})


def recording(offset):
    """Reference x_R = t, y_R = 0 computed by the controller at the sample before each row;
    the plant at (t, offset(t)); observer estimates 0.5 N above the truth one row later."""
    true = 5 + 5 * np.sin(0.2 * T)
    return {
        "p.x": T.copy(), "p.y": offset(T),
        "c.x_ref": T - H, "c.y_ref": np.zeros_like(T),  # row k + 1 holds the reference of t_k
        "c.tau_u": np.minimum(T, 3.0), "c.tau_r": -2 * np.minimum(T, 1.0),
        "p.tau_du": true, "p.tau_dv": true / 5, "p.tau_dr": true,
        "c.tau_du_hat": np.r_[0.0, true[:-1] + 0.5], "c.tau_dv_hat": np.r_[0.0, true[:-1] / 5],
        "c.tau_dr_hat": np.r_[0.0, true[:-1] - 0.5],
        "c.solve_time": np.r_[0.0, np.linspace(1e-4, 2e-4, len(T) - 1)],
        "c.solver_status": np.r_[0, np.where(np.arange(len(T) - 1) % 100 == 0, 2, 0)],
    }


def test_constant_offset():
    m = compute_metrics(T, recording(lambda t: np.full_like(t, 0.1)), SIGNALS, t_settle=20.0)
    assert m["rms_position_error"] == pytest.approx(0.1)
    assert m["max_position_error"] == pytest.approx(0.1)
    assert m["mean_cross_track_error"] == pytest.approx(0.1)
    assert m["settling_time"] == 0.0  # always inside 0.2 m
    assert m["peak_tau_u"] == 3.0 and m["peak_tau_r"] == 2.0
    assert m["max_dtau_u"] == pytest.approx(H) and m["max_dtau_r"] == pytest.approx(2 * H)
    assert m["observer_rms_error_u"] == pytest.approx(0.5)
    assert m["observer_rms_error_v"] == pytest.approx(0.0, abs=1e-12)
    assert m["observer_rms_error_r"] == pytest.approx(0.5)
    assert m["solve_time_max"] == pytest.approx(2e-4)
    assert m["solve_time_median"] == pytest.approx(1.5e-4, rel=1e-2)
    assert m["solver_failures"] == 3  # rows 1, 101, 201


def test_decaying_error_settles_when_it_stays_below_the_band():
    m = compute_metrics(T, recording(lambda t: np.exp(-t)), SIGNALS, t_settle=20.0)
    # exp(-t) < 0.2 from t > ln 5 = 1.609 s: the first sample after is 1.7 s
    assert m["settling_time"] == pytest.approx(math.ceil(math.log(5) / H) * H)
    assert m["max_position_error"] == pytest.approx(math.exp(-20.0))


def test_error_that_never_settles_gives_nan():
    m = compute_metrics(T, recording(lambda t: 0.1 + 0.2 * (t > 29.5)), SIGNALS, t_settle=20.0)
    assert math.isnan(m["settling_time"])
    assert m["max_position_error"] == pytest.approx(0.3)


def test_missing_signals_give_nan_not_an_error():
    m = compute_metrics(T, {"p.x": T}, SIGNALS, t_settle=20.0)
    assert all(math.isnan(v) for v in m.values())


def test_path_distance_to_a_polyline():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    points = np.array([[5.0, 1.0], [11.0, 5.0], [-3.0, 4.0], [10.0, 0.0]])
    np.testing.assert_allclose(path_distance(points, path), [1.0, 1.0, 5.0, 0.0])
