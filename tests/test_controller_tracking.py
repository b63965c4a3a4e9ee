"""The whole controller (eq. 29) in closed loop with a scipy stand-in plant, presets, state, bad input.

The stand-in plant is the controller's own vessel model (eq. 1) with the paper's
disturbances, integrated by scipy's solve_ivp with the command held over each sample.
"""
import dataclasses
import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller import trajectory as tr
from controller.flatness import reference
from controller.mpc import QP_TIME_LIMIT
from controller.tracking import MAX_OSQP_ITERATIONS, MIN_OSQP_EPS, ControllerConfig, TrackingController, preset
from controller.vessel import VesselParams, dynamics

CHI0 = np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
CASE_I = (tr.line(0.6, 0.3, 4.0), 100.0)
CASE_II = (tr.sine(0.5, 10.0, 0.1, 2.0), 150.0)


def paper_disturbance(t):
    """tau_d of Case I/II: [5 + 5 sin 0.2t, 1 + sin 0.2t, 5 + 5 sin 0.2t] (N, N, N.m)."""
    s = np.sin(0.2 * t)
    return np.array([5 + 5 * s, 1 + s, 5 + 5 * s])


def simulate(traj, T, config: ControllerConfig, chi0=CHI0):
    """Closed loop over [0, T]; arrays over the samples: t, chi (n, 6), tau (n, 2), outputs."""
    ctrl = TrackingController(traj, config, chi0)
    h = config.sample_time
    chi = np.array(chi0, dtype=float)
    log = {"t": [], "chi": [], "tau": [], "ref": [], "est": [], "dist": [], "status": []}
    for k in range(int(round(T / h))):
        t = k * h
        out = ctrl.step(t, chi)
        for key, value in zip(log, (t, chi, out.tau, out.reference, out.disturbance_estimate,
                                    paper_disturbance(t), out.qp_status)):
            log[key].append(value)
        chi = solve_ivp(lambda s, x: dynamics(x, out.tau, config.params, paper_disturbance(s)),
                        (t, t + h), chi, rtol=1e-8, atol=1e-9).y[:, -1]
    log = {k: np.array(v) for k, v in log.items()}
    true = np.array([traj.evaluate(t)[0] for t in log["t"]])
    log["pos_err"] = np.hypot(*(log["chi"][:, :2] - true).T)
    log["controller"] = ctrl
    return log


def _late(log, t0=20.0):
    return log["pos_err"][log["t"] >= t0]


def _rms(x):
    return float(np.sqrt(np.mean(x**2)))


@pytest.mark.parametrize("case", [CASE_I, CASE_II], ids=["case_I_line", "case_II_sine"])
def test_closed_loop_converges_and_ranks_the_methods(case):
    traj, T = case
    logs = {name: simulate(traj, T, preset(name)) for name in ("proposed", "method_I", "method_II", "method_III")}
    for name, log in logs.items():  # all four presets run, every QP solved, the actuator bounds hold
        assert np.all(log["status"] == 0), name
        assert np.all(np.abs(log["tau"]) <= 48.0), name
    prop = logs["proposed"]
    assert _late(prop).max() < 0.5
    assert _rms(_late(prop)) < 0.25
    assert prop["controller"].switch.latched
    assert _rms(_late(prop)) <= 0.5 * _rms(_late(logs["method_I"]))
    assert _rms(_late(prop)) < _rms(_late(logs["method_III"]))
    first = lambda log: np.abs(log["tau"][log["t"] < 10.0, 0]).max()  # noqa: E731
    assert first(prop) < first(logs["method_II"])
    # the observer tracks the paper's disturbance in surge and yaw once the transient is over
    late = prop["t"] >= 20.0
    est_err = np.abs(prop["est"][late] - prop["dist"][late])
    assert est_err[:, 0].max() < 1.0 and est_err[:, 2].max() < 1.0


def test_printed_signs_of_eq_11_and_29_are_measurably_worse():
    traj, _ = CASE_I
    good = simulate(traj, 60.0, preset("proposed"))
    bad = simulate(traj, 60.0, preset("proposed", paper_printed_signs=True))
    assert _rms(_late(bad)) > 3 * _rms(_late(good))
    late = good["t"] >= 20.0
    est = lambda log: np.abs(log["est"][late] - log["dist"][late])[:, [0, 2]].max()  # noqa: E731
    assert est(bad) > 3 * est(good)


def test_transition_starts_at_the_vessel_at_rest_and_hands_over_to_the_trajectory():
    traj, _ = CASE_I
    ctrl = TrackingController(traj, preset("proposed"), CHI0)
    out = ctrl.step(0.0, CHI0)
    np.testing.assert_array_equal(out.reference[:2], CHI0[:2])
    assert out.reference[3] == 0.0 and out.reference[2] == CHI0[2]  # at rest, heading held
    ctrl2 = TrackingController(traj, preset("method_II"), CHI0)
    np.testing.assert_allclose(ctrl2.step(0.0, CHI0).reference[:2], traj.evaluate(0.0)[0])


def test_zero_error_without_disturbance_commands_tau_R():
    traj, _ = CASE_II
    for cfg in (preset("method_II"), preset("method_II", use_terminal_cost=False)):
        ref0 = TrackingController(traj, cfg, CHI0).step(3.0, CHI0).reference  # the reference at t = 3 s
        ctrl = TrackingController(traj, cfg, ref0, t0=3.0)
        out = ctrl.step(3.0, ref0)
        _, tau_R = reference(traj.evaluate(3.0), cfg.params, ref0[2])
        np.testing.assert_array_equal(out.reference, ref0)
        np.testing.assert_allclose(out.tau, tau_R, atol=1e-6)
        assert out.qp_status == 0


@pytest.mark.parametrize("method, reference_model, save", [
    ("proposed", "paper", 60), ("proposed", "sway_consistent", 60), ("best", "sway_consistent", 180)])
def test_restored_state_reproduces_outputs_bit_for_bit(method, reference_model, save):
    traj, _ = CASE_II
    cfg = preset(method, reference_model=reference_model)
    ctrl = TrackingController(traj, cfg, CHI0)
    chi, states, outs = CHI0.copy(), [], []
    for k in range(2 * save):
        if k == save:
            saved = pickle.loads(pickle.dumps(ctrl.get_state()))
        states.append(chi)
        out = ctrl.step(0.1 * k, chi)
        outs.append(out)
        chi = solve_ivp(lambda s, x: dynamics(x, out.tau, cfg.params, paper_disturbance(s)),
                        (0.1 * k, 0.1 * k + 0.1), chi, rtol=1e-8).y[:, -1]
    if reference_model == "sway_consistent":
        assert saved["sway"]["beta"] != 0.0  # the crab angle is part of the saved state
    if method == "best":
        assert saved["observer"]["C"] != 0.0  # the frequency lock runs (from 16.5 s on) and is saved
    for restored in (TrackingController(traj, cfg, CHI0), ctrl):  # a fresh instance, and a rollback
        restored.set_state(saved)
        for k in range(save, 2 * save):
            out = restored.step(0.1 * k, states[k])
            np.testing.assert_array_equal(out.tau, outs[k].tau)
            np.testing.assert_array_equal(out.reference, outs[k].reference)
            np.testing.assert_array_equal(out.disturbance_estimate, outs[k].disturbance_estimate)
            assert out.wave_frequency == outs[k].wave_frequency


def test_state_is_plain_data():
    ctrl = TrackingController(CASE_I[0], preset("proposed"), CHI0)
    ctrl.step(0.0, CHI0)

    def check(value):
        if isinstance(value, dict):
            for v in value.values():
                check(v)
        elif isinstance(value, (tuple, list)):
            for v in value:
                check(v)
        else:
            assert value is None or isinstance(value, (np.ndarray, float, int, bool, np.floating)), type(value)

    check(ctrl.get_state())


def test_presets_switch_the_methods():
    assert preset("proposed") == ControllerConfig()
    assert not preset("method_I").use_observer
    assert not preset("method_II").use_transition
    assert not preset("method_III").use_terminal_cost
    assert preset("proposed", kappa=1.005).kappa == 1.005


def test_every_config_field_carries_its_description_and_units():
    """The controller FMU's parameters come from this metadata (fmus/runtime/controller_fmu.py)."""
    defaults = ControllerConfig()
    for f in dataclasses.fields(ControllerConfig) + dataclasses.fields(VesselParams):
        assert f.metadata["description"], f.name
        value = getattr(defaults if f.name in ControllerConfig.__dataclass_fields__ else defaults.params, f.name)
        unit = f.metadata["unit"]
        if isinstance(unit, tuple):
            assert isinstance(value, tuple) and len(unit) == len(value), f.name
    units = {f.name: f.metadata["unit"] for f in dataclasses.fields(ControllerConfig)}
    assert units["tau_max"] == ("N", "N.m") and units["chi_err_min"][2] == "rad" and units["sample_time"] == "s"


@pytest.mark.parametrize("make, message", [
    (lambda: preset("method_IV"), "valid presets: proposed, method_I, method_II, method_III"),
    (lambda: preset("proposed", horizon=3), "unknown ControllerConfig field"),
    (lambda: preset("proposed", Np=5, Nc=8), "Nc = 8 > Np = 5"),
    (lambda: preset("proposed", kappa=1.0), "kappa = 1.0"),
    (lambda: preset("proposed", kappa=0.5), "kappa = 0.5"),
    (lambda: preset("proposed", sample_time=0.0), "sample_time"),
    (lambda: preset("proposed", Q=(1.0, 2.0)), "Q ="),
    (lambda: preset("proposed", params=VesselParams(m22=-1.0)), "m22"),
    (lambda: TrackingController(CASE_I[0], preset("proposed", kappa=1.05), CHI0), "kappa = 1.05"),
    (lambda: TrackingController(CASE_I[0], preset("proposed"), [0, 0, np.nan, 0, 0, 0]), "initial_state"),
])
def test_bad_configuration_is_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("make, words", [
    # a bare MemoryError before
    (lambda: preset("proposed", Np=10000, Nc=10), ["Np = 10000", "must be an integer in [1, 200]"]),
    (lambda: preset("proposed", measurement_delay=1e9), ["measurement_delay = 1e+09 s", "limit of 100 samples",
                                                         "give a delay <= 10 s"]),
    # 6-8 s a sample before
    (lambda: preset("proposed", Np=1000, Nc=1000), ["Np = 1000", "must be an integer in [1, 200]"]),
    # scipy's "Reordering of (A, B) failed ... generalized Schur form" before
    (lambda: TrackingController(tr.line(1e6, 0.3, 4.0), preset("proposed"), CHI0),
     ["reference speed 1.04403e+06 m/s at t = 0 s", "limit of 100 m/s", "lower the trajectory's speed"]),
    (lambda: preset("proposed", speed_floor=1e6), ["speed_floor = 1000000.0", "must be a finite number in (0, 100]"]),
    # "kappa = 1.01: ... choose a smaller kappa" although kappa was inside its window, before
    (lambda: preset("proposed", R=(1e-300, 1.0)), ["R = (1e-300, 1.0)", "span 1e+302", "limit of 1e+12",
                                                   "within a factor 1e12"]),
    # one sample never returned before (OSQP iterated 2^31 - 1 times to a tolerance it cannot reach)
    (lambda: preset("proposed", osqp_max_iter=2147483647), ["osqp_max_iter = 2147483647",
                                                            "must be an integer in [1, 100000]"]),
    (lambda: preset("proposed", osqp_eps=1e-300), ["osqp_eps = 1e-300",
                                                   "must be a finite number >= 1e-12"]),
])
def test_values_that_cannot_be_meant_are_refused_naming_value_limit_and_fix(make, words):
    with pytest.raises(ValueError) as info:
        make()
    assert all(w in str(info.value) for w in words) and "\n" not in str(info.value), str(info.value)


def test_the_limits_admit_what_can_be_meant():
    config = preset("proposed", Np=200, Nc=10, measurement_delay=10.0, R=(1e-8, 1.0), kappa=1.001)
    TrackingController(tr.line(50.0, 0.3, 4.0), config, CHI0).step(0.0, CHI0)


def test_every_qp_solve_has_osqps_time_limit_as_a_safety_stop():
    ctrl = TrackingController(CASE_I[0], preset("proposed", osqp_max_iter=MAX_OSQP_ITERATIONS, osqp_eps=MIN_OSQP_EPS),
                              CHI0)
    out = ctrl.step(0.0, CHI0)  # the slowest settings the limits admit: the sample returns
    assert np.isfinite(out.tau).all()
    for problem in (ctrl.mpc.qp_in, ctrl.mpc.qp_full):
        assert problem.settings["time_limit"] == QP_TIME_LIMIT
    assert ctrl.mpc.qp_in.ext.get_settings().time_limit == QP_TIME_LIMIT  # reached OSQP


def test_a_reference_beyond_the_speed_limit_mid_run_is_a_clear_error():
    # the spline through these waypoints reaches 60 m/s at 40 s and 121 m/s at 42 s
    path = tr.waypoints(np.array([0.0, 10, 20, 30, 40, 50]), np.array([0.0, 5, 10, 15, 20, 3000]), np.zeros(6))
    ctrl = TrackingController(path, preset("proposed", use_transition=False, use_terminal_cost=False), CHI0)
    for t in (0.0, 20.0, 40.0):
        ctrl.step(t, CHI0)
    with pytest.raises(ValueError, match="reference speed 120.809 m/s at t = 42 s is beyond the limit of 100 m/s"):
        ctrl.step(42.0, CHI0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_measurement_is_a_clear_error(bad):
    ctrl = TrackingController(CASE_I[0], preset("proposed"), CHI0)
    state = CHI0.copy()
    state[4] = bad
    with pytest.raises(ValueError, match="measured_state"):
        ctrl.step(0.0, state)


def test_waypoint_trajectory_is_tracked():
    t = np.linspace(0.0, 40.0, 11)
    traj = tr.waypoints(t, 0.5 * t, 3.0 + 2.0 * np.sin(0.1 * t))
    log = simulate(traj, 30.0, preset("proposed"))
    assert np.all(log["status"] == 0)
    assert log["pos_err"][0] > 2.5 and log["pos_err"][log["t"] >= 20.0].max() < 0.5
