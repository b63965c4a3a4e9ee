"""The wave disturbance model (ControllerConfig.disturbance_model = "wave", controller/wave_observer.py).

The observer on a known sinusoid with a known and an unknown frequency (bounds from its design),
its gains against scipy, its forecast against the exact mean of the modelled disturbance, the
MPC's prediction carrying the forecast, and a short closed loop of Case II: `best` against
`proposed`; the consistency monitor (controller/monitor.py): its hysteresis, and that it stays
on on the paper's vessel (where it acts: test_controller_sway). Long measurements (convergence
from a factor 2, the frequency sweep, the mission library): docs/beyond_the_paper.md, docs/missions.md.
"""
import math

import numpy as np
import pytest
import scipy.signal
from scipy.integrate import quad, solve_ivp
from test_controller_tracking import CASE_II, CHI0, simulate

from controller.monitor import MEMORY, ON_RATIO, ConsistencyMonitor
from controller.mpc import augment
from controller.observer import DisturbanceObserver, ObserverSettings
from controller.tracking import TrackingController, preset
from controller.vessel import VesselParams, dynamics
from controller.wave_observer import LOCK_TIME_CONSTANTS, WaveObserver, WaveSettings, observer_gains, transition

P = VesselParams()
H_S = 0.1  # s, the sample time
W = 0.2  # rad/s, the paper's wave frequency
BIAS, AMP = np.array([5.0, 1.0, 5.0]), np.array([5.0, 1.0, 5.0])  # the paper's disturbance (N, N, N.m)


def wave(t, w=W):
    return BIAS + AMP * np.sin(w * t)


def observe(observer, T, w=W):
    """The observer on the nominal vessel under wave(t), a known input held per sample (as in
    test_controller_observer); sample times, estimate errors (n, 3) and the frequency (n,)."""
    chi = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    times, errors, omegas = [], [], []
    for k in range(int(round(T / H_S))):
        t = k * H_S
        d = wave(t, w)
        tau = np.array([10.0 - d[0], 0.1 - d[2] - 2.0 * chi[5]])
        errors.append(d - observer.estimate(chi[3:]))
        times.append(t)
        omegas.append(getattr(observer, "omega", np.nan))
        observer.hold(chi[3:], np.array([tau[0], 0.0, tau[1]]))
        chi = solve_ivp(lambda s, x: dynamics(x, tau, P, wave(s, w)), (t, t + H_S), chi,
                        rtol=1e-10, atol=1e-10).y[:, -1]
    return np.array(times), np.array(errors), np.array(omegas)


def wave_observer(omega0, gain, l=2.0):
    return WaveObserver(WaveSettings(P, (l,) * 3, omega0, gain, 0.02, 1.0, False, 1.5, 1.5), H_S)


@pytest.mark.parametrize("omega", [0.05, 0.2, 1.0])
def test_gains_place_the_poles_as_scipy_does(omega):
    Phi, H = transition(omega, H_S)
    distinct = [0.74, 0.95, 0.9]
    K = observer_gains(Phi, H, [distinct, [0.8] * 3])
    np.testing.assert_allclose(K[0], scipy.signal.place_poles(Phi.T, H[:, None], distinct).gain_matrix.ravel(),
                               rtol=1e-8)
    # a triple pole (which place_poles refuses): the characteristic polynomial of Phi - K H
    np.testing.assert_allclose(np.poly(Phi - np.outer(K[1], H)), np.poly([0.8] * 3), atol=1e-10)


def test_known_frequency_estimate_converges_on_a_sinusoid():
    times, err, _ = observe(wave_observer(W, 0.0), 60.0)
    _, ndo, _ = observe(DisturbanceObserver(ObserverSettings(P, (3.0,) * 3, False), H_S, [0.5, 0.0, 0.0]), 60.0)
    obs = wave_observer(W, 0.0)
    # design: 5/l of the bias-only start, then the slowest pole, double, at l_w = c omega (c = 1:
    # 0.2 1/s): after eight of its time constants the error is below (1 + 8) e^-8 = 0.3 % of the
    # amplitude it started from
    l_w = min(obs.ratio * W, 2.0 / 3.0)
    settled = times > obs.start_samples * H_S + 8.0 / l_w
    assert np.all(np.abs(err[settled]) < 0.01 * AMP)
    # the paper's observer lags: error ~ amp * omega / l (0.33 N in surge at l = 3)
    assert np.abs(err[settled]).max() * 20 < np.abs(ndo[settled]).max()


@pytest.mark.parametrize("omega0", [W / 2, 2 * W])
def test_unknown_frequency_locks_from_a_factor_two(omega0):
    obs = wave_observer(omega0, 0.5)
    times, err, omegas = observe(obs, 100.0)
    # design: the lock starts after the bias-only start and 3/(c_f omega_0); the product average
    # then relaxes with the time constant 1/(kappa w) = 10 s: within 5 % after three of them,
    # allowed twice that (measured 47 s from 0.1 rad/s, 42 s from 0.4 rad/s, start included)
    start = (obs.start_samples + math.ceil(LOCK_TIME_CONSTANTS / (obs.lock_ratio * omega0 * H_S))) * H_S
    converged = times > start + 2 * 3.0 / (0.5 * W)
    assert np.all(np.abs(omegas[converged] - W) < 0.05 * W)
    assert abs(omegas[-1] - W) < 0.01 * W  # measured 0.4 % at 100 s, still closing
    assert np.all(np.abs(err[times > 90.0]) < 0.01 * AMP)  # as with the frequency known


def test_forecast_is_the_models_mean_over_each_sample():
    obs = wave_observer(W, 0.0)
    b, a, phase = np.array([5.0, 1.0, -2.0]), np.array([5.0, 0.5, 3.0]), 0.7
    # the state of b + a sin(W t + phase) at t = 0: q1 = a sin(phase), q2 = a cos(phase) (q1' = W q2)
    obs.X[:] = np.tile(np.column_stack([b, a * np.sin(phase), a * np.cos(phase)]), (2, 1))
    forecast = obs.forecast(12)
    for i in range(12):
        for j in range(3):
            mean = quad(lambda t: b[j] + a[j] * np.sin(W * t + phase), i * H_S, (i + 1) * H_S)[0] / H_S
            assert forecast[i, j] == pytest.approx(mean, abs=1e-12)


def test_mpc_predicts_the_forecast_disturbance_over_its_horizon():
    """The QP's free response X0 is the error model driven by the wave model's forecast, and its input
    band carries the forecast compensation of every control step."""
    cfg = preset("best")
    ctrl = TrackingController(CASE_II[0], cfg, CHI0)
    chi = CHI0.copy()
    for k in range(150):  # 15 s: the transition is over, the oscillators and the lock run
        out = ctrl.step(k * H_S, chi)
        chi = chi + H_S * dynamics(chi, out.tau, cfg.params, wave(k * H_S))
    ctrl.step(150 * H_S, chi)
    after = ctrl.observer.forecast(cfg.Np)  # the forecast of this step (hold does not move the model)
    chi_err, tau_err, Ad, Bd, _, offsets, drift = ctrl.mpc.last["inputs"]
    tau_R = offsets[0] + after[0, [0, 2]]
    np.testing.assert_allclose(offsets, tau_R - after[:cfg.Nc, [0, 2]], atol=1e-12)  # eq. 29 at every step
    # the sway force the reference (which took this sample's forecast) does not balance, Euler as eq. 15
    expected = np.zeros((cfg.Np, 6))
    expected[:, 4] = H_S / P.m22 * (after[:, 1] - after[0, 1])
    np.testing.assert_allclose(drift, expected, atol=1e-15)
    assert np.abs(drift[:, 4]).max() > 1e-4  # m/s: the wave moves within the horizon
    At, _ = augment(Ad, Bd)
    x, free = np.concatenate([chi_err, tau_err]), []
    for n in range(cfg.Np):
        x = At @ x + np.concatenate([drift[n], np.zeros(2)])
        free.append(x)
    np.testing.assert_allclose(ctrl.mpc.last["X0"], np.concatenate(free), rtol=1e-12, atol=1e-12)


def test_closed_loop_case_II_best_beats_proposed_by_5x():
    """40 s of Case II with the scipy stand-in plant (errors over [20 s, 40 s])."""
    traj, _ = CASE_II
    rms = {}
    for method in ("proposed", "best"):
        log = simulate(traj, 40.0, preset(method))
        assert np.all(log["status"] == 0), method
        rms[method] = float(np.sqrt(np.mean(log["pos_err"][log["t"] >= 20.0] ** 2)))
        if method == "proposed":
            peak = np.abs(log["tau"][:, 0]).max()
    # measured: 0.15 m and 0.003 m
    assert rms["best"] * 5.0 < rms["proposed"]
    assert np.abs(log["tau"][:, 0]).max() <= peak  # no more surge thrust than the paper's method


def test_consistency_monitor_turns_off_above_and_on_below_its_ratios_and_blends_at_its_rate():
    m = ConsistencyMonitor(0.1, memory=1.0, off_ratio=0.9, on_ratio=0.6, blend_time=2.0, floor=0.0)
    weights = []
    for model, paper, n in ((0.5, 1.0, 100), (2.0, 1.0, 100), (0.75, 1.0, 200), (0.3, 1.0, 100)):
        for _ in range(n):  # residual ratios 0.5, 2, 0.75 (between the two: hysteresis), 0.3
            m.update((model, 0.0, 0.0), (0.0, paper, 0.0))
            weights.append((m.weight, m.active, m.ratio))
    w, active, ratio = (np.array(x, dtype=float) for x in zip(*weights))
    assert np.all(w[:100] == 1.0) and np.all(active[:100])  # q = 0.5 (the warm-up's first 10 samples too)
    assert ratio[99] == pytest.approx(0.5, rel=1e-3)
    off = 100 + int(np.argmin(active[100:]))  # q crosses 0.9 a few samples into the residual's rise
    assert 100 < off < 110 and ratio[off] > 0.9 >= ratio[off - 1]
    assert np.allclose(np.diff(w[off - 1:off + 20]), -0.05)  # 1 / blend_time per second: 2 s from 1 to 0
    assert np.all(w[off + 20:400] == 0.0) and not np.any(active[off:400])  # held off between the ratios
    back = 400 + int(np.argmax(active[400:]))
    assert ratio[back] < 0.6 <= ratio[back - 1] and w[-1] == 1.0
    with pytest.raises(ValueError, match="need 0 < on_ratio < off_ratio"):
        ConsistencyMonitor(0.1, 1.0, 0.5, 0.6, 2.0, 0.0)


def test_on_the_papers_vessel_neither_monitor_of_best_acts():
    """40 s of Case II, `best` (both parts): each monitor's ratio stays far below the 0.9 that turns
    its part off (measured after the warm-up: wave 0.23, sway 0.4), the weights stay 1."""
    traj, _ = CASE_II
    ctrl = TrackingController(traj, preset("best"), CHI0)
    chi, outs = np.array(CHI0), []
    for k in range(400):
        t = 0.1 * k
        outs.append(ctrl.step(t, chi))
        chi = solve_ivp(lambda s, x: dynamics(x, outs[-1].tau, P, wave(s)), (t, t + 0.1), chi,
                        rtol=1e-8, atol=1e-9).y[:, -1]
    assert all(o.sway_weight == 1.0 and o.wave_weight == 1.0 for o in outs)
    assert ctrl.wave_monitor.updates * 0.1 > 1.5 * MEMORY and ctrl.sway_monitor.updates * 0.1 > 2 * MEMORY
    warmed = outs[-100:]  # both monitors past their warm-up (the wave one's began at 16.6 s)
    assert max(o.wave_ratio for o in warmed) < ON_RATIO and max(o.sway_ratio for o in warmed) < ON_RATIO


def test_the_papers_observer_stays_the_default():
    assert preset("proposed").disturbance_model == "constant"
    ctrl = TrackingController(CASE_II[0], preset("proposed"), CHI0)
    assert isinstance(ctrl.observer, DisturbanceObserver) and ctrl.step(0.0, CHI0).wave_frequency == 0.0


@pytest.mark.parametrize("overrides, message", [
    ({"disturbance_model": "waves"}, "disturbance_model = 'waves' is unknown; use one of constant, wave"),
    ({"wave_frequency": 2.0}, r"wave_frequency = 2.0: must lie in \[wave_frequency_min"),
    ({"wave_frequency_max": 20.0}, r"need 0 < min < max < pi / \(2 sample_time\) = 15.71"),
    ({"wave_frequency_gain": -1.0}, "wave_frequency_gain = -1.0: must be a finite number >= 0"),
    ({"wave_lock_ratio": 0.0}, "wave_lock_ratio = 0.0: must be a finite number > 0"),
    ({"wave_bandwidth": (2.0, 0.0, 2.0)}, "wave_bandwidth = "),
])
def test_bad_wave_model_configuration_is_a_clear_error(overrides, message):
    with pytest.raises(ValueError, match=message):
        preset("best", **overrides)
