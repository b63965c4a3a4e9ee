"""MPC pieces: terminal cost (eq. 21), condensed prediction (eq. 25), the QP (eq. 26-28), fallback."""
import numpy as np
import pytest

from controller.mpc import MPC, MPCSettings, augment, discretise
from controller.settings import settings_of
from controller.terminal import TerminalCost, TerminalSettings, decreases, eq21_residual, kappa_limit, lqr_gain, lyapunov_terminal, rotation
from controller.tracking import preset
from controller.vessel import VesselParams, jacobians

CFG = preset("proposed")
P = VesselParams()
POINTS = [(0.1, 0.0), (0.6, 0.0), (0.5, 0.1), (0.7, -0.08), (1.5, 0.3)]


def _terminal(kappa=CFG.kappa):
    return TerminalCost(TerminalSettings(P, CFG.Q, CFG.R, kappa, CFG.speed_floor, 0.05, 0.02), CFG.sample_time)


def _mpc():
    return MPC(settings_of(MPCSettings, CFG))


def _model(u=0.6, r=0.05, psi=0.4):
    A, B = jacobians(np.array([0.0, 0.0, psi, u, 0.0, r]), np.zeros(2), P)
    return discretise(A, B, CFG.sample_time)


@pytest.mark.parametrize("u, r", POINTS)
def test_terminal_weight_solves_eq_21_and_is_positive_definite(u, r):
    tc = _terminal()
    At, Bt = tc.system(u, r, 0.0)
    K = lqr_gain(At, Bt, tc.Qhat, tc.R)
    assert kappa_limit(At, Bt, K) > CFG.kappa  # the default kappa lies inside the window
    Pt = lyapunov_terminal(At, Bt, K, tc.Qhat, tc.R, CFG.kappa)
    assert eq21_residual(At, Bt, K, Pt, tc.Qhat, tc.R, CFG.kappa) < 1e-9
    assert np.linalg.eigvalsh(Pt).min() > 0


def test_rotated_cached_weight_solves_eq_21_at_the_actual_heading():
    tc = _terminal()
    psi = 2.3
    Pw = tc.weight(0.6, 0.05, psi)
    At, Bt = augment(*_model(0.6, 0.05, psi))
    K = tc.K0 @ rotation(psi)
    assert eq21_residual(At, Bt, K, Pw, tc.Qhat, tc.R, CFG.kappa) < 1e-9
    # and equals the design done directly at that heading
    K_direct = lqr_gain(At, Bt, tc.Qhat, tc.R)
    np.testing.assert_allclose(K, K_direct, rtol=1e-7, atol=1e-7 * np.abs(K).max())


def test_reused_weight_keeps_the_decrease_property_along_a_moving_point():
    tc = _terminal()
    us = 0.6 + 0.1 * np.sin(np.linspace(0, 6, 200))
    rs = 0.08 * np.cos(np.linspace(0, 6, 200))
    for u, r in zip(us, rs):
        Pw = tc.weight(u, r, 0.0)
        At, Bt = tc.system(u, r, 0.0)
        assert decreases(At, Bt, tc.K0, Pw, tc.Qhat, tc.R, 1.0)  # A_K^T P A_K - P + Q + K^T R K < 0
    assert tc.lyapunov_count < 100 and tc.dare_count < 30  # the point of the cache


@pytest.mark.parametrize("kappa", [1.02, 1.2])
def test_kappa_outside_the_window_is_an_error_naming_it(kappa):
    with pytest.raises(ValueError, match=f"kappa = {kappa}"):
        _terminal(kappa).check(0.1, 0.0)


def test_condensed_prediction_equals_forward_simulation():
    Ad, Bd = _model()
    mpc = _mpc()
    rng = np.random.default_rng(1)
    chi_err, tau_err = rng.normal(size=6) * 0.3, rng.normal(size=2)
    mpc.build(chi_err, tau_err, Ad, Bd, None, np.zeros(2))
    dU = rng.normal(size=2 * CFG.Nc)
    X = mpc.last["Gamma"] @ dU + mpc.last["X0"]
    At, Bt = augment(Ad, Bd)
    xi = np.concatenate([chi_err, tau_err])
    for i in range(CFG.Np):
        du = dU[2 * i:2 * i + 2] if i < CFG.Nc else np.zeros(2)
        xi = At @ xi + Bt @ du
        np.testing.assert_allclose(X[8 * i:8 * i + 8], xi, rtol=1e-12, atol=1e-12)


def test_without_active_constraints_the_solution_is_the_analytic_minimiser():
    Ad, Bd = _model()
    mpc = _mpc()
    Pt = _terminal().weight(0.6, 0.05, 0.4)
    res = mpc.solve(np.array([0.05, -0.04, 0.01, 0.02, 0.0, 0.01]), np.zeros(2), Ad, Bd, Pt, np.array([7.0, 0.0]))
    assert res.status == 0 and not res.state_bounds_active
    analytic = -np.linalg.solve(mpc.last["H"], mpc.last["q"])
    assert np.all(np.abs(analytic) < CFG.dtau_max[0])  # really unconstrained
    np.testing.assert_allclose(mpc.plan, analytic, rtol=1e-3, atol=1e-3 * np.abs(analytic).max())


@pytest.mark.parametrize("seed", range(6))
def test_every_solution_meets_the_hard_constraints(seed):
    rng = np.random.default_rng(seed)
    Ad, Bd = _model(u=rng.uniform(0.2, 1.0), r=rng.uniform(-0.1, 0.1), psi=rng.uniform(-3, 3))
    mpc = _mpc()
    Pt = _terminal().weight(0.6, 0.0, 0.0)
    scale = np.array([12.0, 10.0, 2.0, 2.5, 2.5, 2.5])  # errors reaching beyond the soft state bounds
    tol = 1e-3  # OSQP's primal tolerance on inputs of tens of N; the increments are clipped exactly
    for _ in range(5):
        chi_err = rng.uniform(-1, 1, size=6) * scale
        tau_err = rng.uniform(-10, 10, size=2)
        offset = rng.uniform(-30, 30, size=2)  # tau_R minus compensation
        res = mpc.solve(chi_err, tau_err, Ad, Bd, Pt, offset)
        assert res.status in (0, 2), res.status_text
        plan = mpc.plan.reshape(-1, 2)
        assert np.all(plan <= np.array(CFG.dtau_max)) and np.all(plan >= np.array(CFG.dtau_min))
        applied = offset + tau_err + np.cumsum(plan, axis=0)
        assert np.all(applied <= np.array(CFG.tau_max) + tol) and np.all(applied >= np.array(CFG.tau_min) - tol)
        assert np.all(res.slack >= -tol)


def test_osqp_failure_falls_back_to_the_previous_plan_and_recovers(monkeypatch):
    Ad, Bd = _model()
    mpc = _mpc()
    err = np.array([0.5, -0.4, 0.1, 0.2, 0.0, 0.05])
    first = mpc.solve(err, np.zeros(2), Ad, Bd, None, np.zeros(2))
    plan = mpc.plan.copy()
    assert first.status == 0

    class Failed:
        status_val, status = -2, "maximum iterations reached"

    for problem in (mpc.qp_in, mpc.qp_full):
        monkeypatch.setattr(problem, "solve", lambda *a, **k: (False, Failed()))
    res1 = mpc.solve(err, np.zeros(2), Ad, Bd, None, np.zeros(2))
    res2 = mpc.solve(err, np.zeros(2), Ad, Bd, None, np.zeros(2))
    assert res1.status == -2 and res1.status_text == "maximum iterations reached"
    np.testing.assert_array_equal(res1.du0, plan[2:4])
    np.testing.assert_array_equal(res2.du0, plan[4:6])
    monkeypatch.undo()
    res3 = mpc.solve(err, np.zeros(2), Ad, Bd, None, np.zeros(2))
    assert res3.status == 0 and mpc.failures == 0


def test_a_reference_no_vessel_can_turn_is_a_clear_error_not_a_linalg_error():
    """r_R = 1e4 rad/s: scipy's DARE finds no finite solution; the message names the point and the fix."""
    c = preset("proposed")
    terminal = TerminalCost(settings_of(TerminalSettings, c), c.sample_time)
    terminal.weight(1.0, 0.1, 0.0)  # an ordinary point works
    with pytest.raises(ValueError, match=r"no stabilising solution at u_R = 1 m/s, r_R = 1e\+04 rad/s .*smooth"):
        terminal.weight(1.0, 1e4, 0.0)




def test_a_ctrl_c_during_a_solve_reaches_the_hosts_handler_and_the_qp_is_solved(monkeypatch):
    """OSQP installs its own SIGINT handler while it solves: a Ctrl-C landing there used to be
    taken by OSQP (the QP "interrupted", the host never told: its run went on to the end). A
    QP of 200 variables solved to 1e-9 takes milliseconds, so most Ctrl-Cs land in a solve."""
    import os
    import signal
    import threading
    import time

    from controller import mpc as module

    n, rng = 200, np.random.default_rng(0)
    M = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.1)
    P, A = M @ M.T + np.eye(n), np.eye(n)
    problem = module._Problem(np.triu(np.ones((n, n), bool)), np.eye(n, dtype=bool),
                              {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000}, 0)
    passed_on, raise_signal = [], signal.raise_signal
    monkeypatch.setattr(module.signal, "raise_signal", lambda signum: (passed_on.append(signum), raise_signal(signum)))
    seen = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))

    def ctrl_c():
        for _ in range(20):
            time.sleep(0.013)
            os.kill(os.getpid(), signal.SIGINT)

    sender = threading.Thread(target=ctrl_c)
    try:
        sender.start()
        results = []
        while sender.is_alive():
            results.append(problem.solve(P, rng.standard_normal(n), A, -np.ones(n), np.ones(n)))
        sender.join()
        time.sleep(0.05)  # the last one is handled at the next bytecode
    finally:
        signal.signal(signal.SIGINT, previous)
    assert passed_on  # OSQP took Ctrl-Cs (before: about 4 in 5 of them, never passed on)
    assert seen  # and the host's handler got them (simultaneous ones coalesce: no exact count)
    assert all(ok for ok, _ in results) and {info.status_val for _, info in results} <= {1, 2}
