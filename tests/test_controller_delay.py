"""Measurement-delay compensation (ControllerConfig.measurement_delay) in closed loop with a delayed link.

The stand-in plant is the controller's vessel model (eq. 1) with the paper's disturbances
(scipy solve_ivp, command held over each sample); the controller sees the state d samples late.
"""
import collections
import dataclasses
import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller import trajectory as tr
from controller.mpc import augment, discretise
from controller.predictor import TREND_RATE_SCALE, DisturbanceTrend, predict
from controller.terminal import lqr_gain
from controller.tracking import ControllerConfig, TrackingController, preset
from controller.vessel import VesselParams, dynamics, jacobians

CHI0 = np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
SINE = tr.sine(0.5, 10.0, 0.1, 2.0)  # Case II


def paper_disturbance(t):
    """tau_d of Case I/II (N, N, N.m)."""
    s = np.sin(0.2 * t)
    return np.array([5 + 5 * s, 1 + s, 5 + 5 * s])


def plant_step(chi, tau, params, t, h):
    return solve_ivp(lambda s, x: dynamics(x, tau, params, paper_disturbance(s)),
                     (t, t + h), chi, rtol=1e-8, atol=1e-9).y[:, -1]


def simulate_delayed(config: ControllerConfig, delay_samples: int, T: float):
    """Case II over [0, T] with the measurements delay_samples late; arrays t, pos_err, est, tau, outputs."""
    ctrl = TrackingController(SINE, config, CHI0)
    h = config.sample_time
    chi = CHI0.copy()
    link = collections.deque([CHI0.copy()] * (delay_samples + 1), maxlen=delay_samples + 1)
    log = {"t": [], "pos_err": [], "est": [], "tau": []}
    for k in range(int(round(T / h))):
        t = k * h
        out = ctrl.step(t, link[0])
        for key, value in zip(log, (t, np.hypot(*(chi[:2] - SINE.evaluate(t)[0])), out.disturbance_estimate, out.tau)):
            log[key].append(value)
        chi = plant_step(chi, out.tau, config.params, t, h)
        link.append(chi)
    return {k: np.array(v) for k, v in log.items()}


def _rms(x):
    return float(np.sqrt(np.mean(x**2)))


def test_compensation_recovers_case_II_under_a_0_2_s_delay():
    on = simulate_delayed(preset("proposed", measurement_delay=0.2), 2, 150.0)
    off = simulate_delayed(preset("proposed"), 2, 60.0)  # loses the track by then (RMS ~30 m over [20 s, 60 s])
    late = on["t"] >= 20.0
    assert _rms(on["pos_err"][late]) < 0.25
    window = late & (on["t"] < 60.0)
    assert _rms(on["pos_err"][window]) < 0.1 * _rms(off["pos_err"][off["t"] >= 20.0])
    assert np.all(np.abs(on["tau"]) <= 48.0)
    # the observer, paired with the commands of the measurement's time, estimates tau_d(t - 0.2 s)
    truth = np.array([paper_disturbance(t - 0.2) for t in on["t"][late]])
    err = np.abs(on["est"][late] - truth)
    assert err[:, 0].max() < 1.0 and err[:, 2].max() < 1.0


def test_zero_delay_is_the_default_controller_bit_for_bit():
    # 0.04 s rounds to 0 samples: the compensation is off and every output equals the default's
    ref = simulate_delayed(preset("proposed"), 0, 30.0)
    rounded = simulate_delayed(preset("proposed", measurement_delay=0.04), 0, 30.0)
    for key in ("tau", "est", "pos_err"):
        np.testing.assert_array_equal(rounded[key], ref[key])
    assert preset("proposed", measurement_delay=0.0) == ControllerConfig()


@pytest.mark.parametrize("delay, samples", [(0.0, 0), (0.04, 0), (0.14, 1), (0.2, 2), (0.26, 3)])
def test_delay_is_rounded_to_whole_samples(delay, samples):
    cfg = preset("proposed", measurement_delay=delay)
    assert cfg.delay_samples == samples
    assert TrackingController(SINE, cfg, CHI0).applied.shape == (samples, 2)


def test_restored_state_with_compensation_reproduces_outputs_bit_for_bit():
    cfg = preset("proposed", measurement_delay=0.2)
    ctrl = TrackingController(SINE, cfg, CHI0)
    chi, link, fed, outs = CHI0.copy(), collections.deque([CHI0.copy()] * 3, maxlen=3), [], []
    for k in range(80):
        if k == 40:
            saved = pickle.loads(pickle.dumps(ctrl.get_state()))
        fed.append(link[0])
        outs.append(ctrl.step(0.1 * k, link[0]))
        chi = plant_step(chi, outs[-1].tau, cfg.params, 0.1 * k, 0.1)
        link.append(chi)
    for restored in (TrackingController(SINE, cfg, CHI0), ctrl):  # a fresh instance, and a rollback
        restored.set_state(saved)
        for k in range(40, 80):
            out = restored.step(0.1 * k, fed[k])
            np.testing.assert_array_equal(out.tau, outs[k].tau)
            np.testing.assert_array_equal(out.reference, outs[k].reference)
            np.testing.assert_array_equal(out.disturbance_estimate, outs[k].disturbance_estimate)


def test_prediction_matches_the_model_integrated_by_scipy():
    params = VesselParams()
    chi = np.array([1.0, -2.0, 0.7, 0.8, 0.1, 0.15])
    commands = np.array([[20.0, -3.0], [35.0, 6.0], [-10.0, 12.0]])
    tau_d = np.array([4.0, 1.5, -2.0])
    expected = chi.copy()
    for tau in commands:
        expected = solve_ivp(lambda s, x: dynamics(x, tau, params, tau_d), (0.0, 0.1), expected,
                             rtol=1e-11, atol=1e-12).y[:, -1]
    # RK4 at 0.05 s against a 1e-11 solve_ivp: 1e-6 is far below the sensor noise (cm, mrad)
    np.testing.assert_allclose(predict(chi, commands, tau_d, params, 0.1), expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(predict(chi, np.zeros((0, 2)), tau_d, params, 0.1), chi)


@pytest.mark.parametrize("bad", [-0.1, np.nan, np.inf])
def test_bad_measurement_delay_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="measurement_delay"):
        preset("proposed", measurement_delay=bad)


# ---- actuation delay (ControllerConfig.actuation_delay): the command acts a samples after its sample ----

def simulate_late_commands(config: ControllerConfig, late_samples: int, T: float, plant: VesselParams | None = None):
    """Case II over [0, T], each command reaching the plant (the controller's model, or `plant`)
    late_samples after its sample (a Jacobi master: 1); arrays t, pos_err (the vessel at t against
    the reference at t), ref, tau."""
    ctrl = TrackingController(SINE, config, CHI0)
    h = config.sample_time
    chi = CHI0.copy()
    pending = collections.deque([np.zeros(2)] * late_samples)
    log = {"t": [], "pos_err": [], "ref": [], "tau": []}
    for k in range(int(round(T / h))):
        t = k * h
        out = ctrl.step(t, chi)
        pending.append(out.tau)
        for key, value in zip(log, (t, np.hypot(*(chi[:2] - SINE.evaluate(t)[0])), out.reference, out.tau)):
            log[key].append(value)
        chi = plant_step(chi, pending.popleft(), plant or config.params, t, h)
    return {k: np.array(v) for k, v in log.items()}


def test_actuation_delay_tracks_the_reference_of_when_the_command_acts():
    # one sample late (a Jacobi step): predicting the state only, the old compensation, tracks the
    # reference one sample old (path speed x h ~ 0.05 m behind); predicting to when the command
    # acts, with the disturbance extrapolated to then, and tracking the reference of that time
    # comes within 1.5x of the undelayed (1.30x; 1.6x with the estimate held over the window)
    undelayed = simulate_late_commands(preset("best"), 0, 40.0)
    new = simulate_late_commands(preset("best", actuation_delay=0.1), 1, 40.0)
    old = simulate_late_commands(preset("best", measurement_delay=0.1), 1, 40.0)
    late = undelayed["t"] >= 20.0
    rms = {name: _rms(run["pos_err"][late]) for name, run in (("undelayed", undelayed), ("new", new), ("old", old))}
    assert rms["new"] < 1.5 * rms["undelayed"]
    assert rms["new"] < 0.25 * rms["old"]
    assert np.all(np.abs(new["tau"]) <= 48.0)


def test_actuation_delay_keeps_the_papers_method_within_2_percent_of_the_undelayed():
    # the paper's observer lags the wave by 1/l: the window takes the estimate that far ahead, the
    # command the estimate of when it acts (+0.25 %; +3 % with the estimate held over the window)
    undelayed = simulate_late_commands(preset("proposed"), 0, 40.0)
    new = simulate_late_commands(preset("proposed", actuation_delay=0.1), 1, 40.0)
    late = undelayed["t"] >= 20.0
    assert _rms(new["pos_err"][late]) < 1.02 * _rms(undelayed["pos_err"][late])


def test_the_trend_follows_a_disturbance_and_drops_an_estimate_that_races():
    trend = DisturbanceTrend(0.1)
    assert np.all(trend.update([5.0, 1.0, 5.0]) == 0.0)  # the first sample has no trend
    weight = 1.0 / (1.0 + (1.0 / TREND_RATE_SCALE) ** 4)  # 0.94 at the paper's wave rate, 1 N/s
    for k in range(1, 20):  # a steady 1 N/s ramp: the change per sample, weighted
        got = trend.update([5.0 + 0.1 * k, 1.0, 5.0 - 0.1 * k])
    np.testing.assert_allclose(got, [0.1 * weight, 0.0, -0.1 * weight], rtol=1e-9)
    for k in range(20):  # the light vessel's limit cycle under Jacobi: +-12.5 N a sample (250 N/s)
        got = trend.update([5.0 + 12.5 * (-1) ** k, 1.0, 5.0])
    assert abs(got[0]) < 1e-6 * 25.0 and got[1] == 0.0
    for k in range(1, 301):  # 30 s of the ramp again: the peak has decayed (250 N/s e^(-30 s / 5 s) < 1 N/s)
        got = trend.update([5.0 + 0.1 * k, 1.0, 5.0])
    assert got[0] == pytest.approx(0.1 * weight, rel=1e-9)


def _loop_spectral_radius(plant: VesselParams, model: VesselParams, mode: str) -> float:
    """The error loop of the terminal design's LQR gain (the MPC's unconstrained feedback, eq. 21) about
    Case I's reference, on `plant`, designed and predicted on `model`: Gauss-Seidel ("gs"), each
    command a sample late, predicted to when it acts with `model` ("predicted") or not ("as_is")."""
    def linear(p):
        return discretise(*jacobians(np.array([0.0, 0.0, 0.29, 0.63, 0.0, 0.0]), np.zeros(2), p), 0.1)
    (Ap, Bp), (An, Bn) = linear(plant), linear(model)
    K = lqr_gain(*augment(An, Bn), np.diag([100.0] * 6 + [0.0, 0.0]), np.eye(2))  # Table 1's Q, R
    Kx, Ku, I2 = K[:, :6], K[:, 6:], np.eye(2)
    if mode == "gs":  # z = [x_k, u_(k-1)], u_k = u_(k-1) + K [x_k, u_(k-1)] acts over sample k
        loop = np.block([[Ap + Bp @ Kx, Bp @ (I2 + Ku)], [Kx, I2 + Ku]])
    else:  # u_(k-1) acts over sample k; u_k from the state predicted to k + 1 (or x_k as it is)
        Mx, Mu = (An, Bn) if mode == "predicted" else (np.eye(6), np.zeros((6, 2)))
        loop = np.block([[Ap, Bp], [Kx @ Mx, I2 + Kx @ Mu + Ku]])
    return float(max(abs(np.linalg.eigvals(loop))))


def test_a_vessel_four_times_lighter_than_the_model_is_lost_by_a_late_command_unless_identified():
    # why no Jacobi variant holds masses x 0.25 with the paper's model (docs/ssp.md, "The Jacobi
    # trade"): the commands are 4x too strong; Gauss-Seidel still has the margin for it, a sample of
    # delay does not, compensated by the model's prediction (1.21) or not (1.28); predicted with the
    # identified model the loop is the undelayed one's (0.93)
    paper = VesselParams()
    light = dataclasses.replace(paper, m11=6.45, m22=8.45, m33=0.69)
    assert _loop_spectral_radius(paper, paper, "predicted") == pytest.approx(_loop_spectral_radius(paper, paper, "gs"))
    assert _loop_spectral_radius(light, paper, "gs") < 0.97
    assert _loop_spectral_radius(light, paper, "predicted") > 1.15
    assert _loop_spectral_radius(light, paper, "as_is") > 1.2
    assert _loop_spectral_radius(light, light, "predicted") < 0.95
    half = dataclasses.replace(paper, m11=12.9, m22=16.9, m33=1.38)  # x 0.5: held predicted, lost as it is
    assert _loop_spectral_radius(half, paper, "predicted") < 0.96 < 1.0 < _loop_spectral_radius(half, paper, "as_is")


def test_a_lighter_vessel_under_a_late_command_is_no_worse_with_the_compensation():
    # masses x 0.25: unstable either way (the test above), but over [20 s, 30 s] the compensated
    # loop is still near the track (0.65 m RMS) where the commands taken as they are have lost it (29 m)
    light = dataclasses.replace(VesselParams(), m11=6.45, m22=8.45, m33=0.69)
    runs = {name: simulate_late_commands(preset("proposed", **config), 1, 30.0, plant=light)
            for name, config in (("compensated", {"actuation_delay": 0.1}), ("as_is", {}))}
    late = runs["as_is"]["t"] >= 20.0
    assert _rms(runs["compensated"]["pos_err"][late]) < 0.5 * _rms(runs["as_is"]["pos_err"][late])


def test_the_reported_reference_is_that_of_the_sample_time():
    # without the transition process the reference is the trajectory's: the output at t is its value at t
    # (the first sample reports the first one computed, that of t + h)
    run = simulate_late_commands(preset("method_II", actuation_delay=0.1), 1, 5.0)
    expected = np.array([SINE.evaluate(t)[0] for t in run["t"]])
    np.testing.assert_allclose(run["ref"][1:, :2], expected[1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(run["ref"][0, :2], SINE.evaluate(0.1)[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("measurement, actuation, commands, references", [
    (0.0, 0.0, 0, 0), (0.0, 0.04, 0, 0), (0.0, 0.1, 1, 1), (0.2, 0.14, 3, 1), (0.0, 0.26, 3, 3)])
def test_both_delays_are_rounded_and_predicted_over_together(measurement, actuation, commands, references):
    cfg = preset("proposed", measurement_delay=measurement, actuation_delay=actuation)
    ctrl = TrackingController(SINE, cfg, CHI0)
    assert ctrl.applied.shape == (commands, 2) and ctrl.references.shape == (references, 6)


def test_restored_state_with_actuation_delay_reproduces_outputs_bit_for_bit():
    cfg = preset("best", actuation_delay=0.2, measurement_delay=0.1)
    ctrl = TrackingController(SINE, cfg, CHI0)
    chi, outs, fed = CHI0.copy(), [], []
    for k in range(60):
        if k == 30:
            saved = pickle.loads(pickle.dumps(ctrl.get_state()))
        fed.append(chi)
        outs.append(ctrl.step(0.1 * k, chi))
        chi = plant_step(chi, outs[-1].tau, cfg.params, 0.1 * k, 0.1)
    restored = TrackingController(SINE, cfg, CHI0)
    restored.set_state(saved)
    for k in range(30, 60):
        out = restored.step(0.1 * k, fed[k])
        np.testing.assert_array_equal(out.tau, outs[k].tau)
        np.testing.assert_array_equal(out.reference, outs[k].reference)


@pytest.mark.parametrize("config, words", [
    ({"actuation_delay": -0.1}, ["actuation_delay = -0.1", "must be a finite number >= 0"]),
    ({"actuation_delay": np.nan}, ["actuation_delay = nan"]),
    ({"actuation_delay": 1e9}, ["actuation_delay = 1e+09 s", "limit of 100 samples"]),
    ({"actuation_delay": 6.0, "measurement_delay": 6.0}, ["measurement_delay + actuation_delay = 6 + 6 s",
                                                          "summing to <= 10 s"]),
])
def test_bad_actuation_delay_is_a_clear_error(config, words):
    with pytest.raises(ValueError) as err:
        preset("proposed", **config)
    assert all(w in str(err.value) for w in words)
