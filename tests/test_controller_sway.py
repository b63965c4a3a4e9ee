"""The sway-consistent reference (ControllerConfig.reference_model = "sway_consistent").

Eq. 5 along the reference, the start below the speed floor, the lateral force's lag, closed
loop against the paper's reference (v_R = 0) with the scipy stand-in plant of
test_controller_tracking and with the CyberShip II model of hifi_model (a vessel the diagonal
Table 1 model does not describe), bad input, and the controller FMU's reference_model
parameter (state restore: test_controller_tracking). The consistency monitors of `best`
(controller/monitor.py) blending both parts back on CyberShip II with an identified diagonal
model whose sway the vessel does not follow.
"""
from pathlib import Path

import hifi_model
import numpy as np
import pytest
from test_controller_tracking import CASE_I, CASE_II, CHI0, simulate

from controller.flatness import reference as paper_reference
from controller.monitor import BLEND_TIME, OFF_RATIO
from controller.sway_reference import BETA_MAX, ESTIMATE_RATE_SCALE, RATE_SMOOTHING, SwayReference, SwaySettings
from controller.tracking import TrackingController, preset
from controller.vessel import VesselParams
from orchestrator.fmi import resolve_fmu
from orchestrator.runner import run_scenario

P = VesselParams()


def _eq5_residuals(refs, taus, tau_dv, h):
    """Residuals (n-2, 5) of eq. 5 along sampled references, by central differences over h:
    x_dot, y_dot (m/s), surge (N), sway (N), yaw (N.m)."""
    x, y, psi, u, v, r = refs.T
    d = lambda a: (a[2:] - a[:-2]) / (2 * h)  # noqa: E731
    c, s = np.cos(psi[1:-1]), np.sin(psi[1:-1])
    u0, v0, r0 = u[1:-1], v[1:-1], r[1:-1]
    return np.column_stack([
        d(x) - (u0 * c - v0 * s),
        d(y) - (u0 * s + v0 * c),
        P.m11 * d(u) - P.m22 * v0 * r0 + P.d11 * u0 - taus[1:-1, 0],
        P.m22 * d(v) + P.m11 * u0 * r0 + P.d22 * v0 - tau_dv,
        P.m33 * d(r) - (P.m11 - P.m22) * u0 * v0 + P.d33 * r0 - taus[1:-1, 1],
    ])


def test_reference_satisfies_all_three_equations_of_eq_5_along_the_case_II_sine():
    traj, h, tau_dv = CASE_II[0], 0.02, 1.5  # a constant lateral estimate: tau_dv of eq. 5 (N)
    sway, heading = SwayReference(SwaySettings(P, speed_floor=0.1), h), 0.0
    sway.set_state({**sway.get_state(), "estimate": tau_dv})  # the observer has held it
    refs, taus, paper_refs, paper_taus = [], [], [], []
    for k in range(int(round(60.0 / h))):
        derivs = traj.evaluate(k * h)
        chi_R, tau_R = sway.reference(derivs, tau_dv, heading)
        heading = chi_R[2]
        refs.append(chi_R), taus.append(tau_R)
        chi_P, tau_P = paper_reference(derivs, P, heading)
        paper_refs.append(chi_P), paper_taus.append(tau_P)
    # from 25 s on: the handover's step to the estimate (a jump, followed at about T_v = 2 s) and
    # the crab-angle transient (0.47 s) are over, the lag's memory of the jump (5 s) is gone
    start = int(round(25.0 / h))
    refs, taus = np.array(refs)[start:], np.array(taus)[start:]
    res = np.abs(_eq5_residuals(refs, taus, tau_dv, h))
    assert res[:, :2].max() < 1e-6  # m/s: the path point moves with the body velocity at psi_R
    assert res[:, 2:].max() < 1e-4  # N, N, N.m (measured 2.4e-6: central differences over 0.02 s)
    assert np.abs(refs[:, 4]).max() > 0.05  # v_R != 0: the vessel crabs
    paper = np.abs(_eq5_residuals(np.array(paper_refs)[start:], np.array(paper_taus)[start:], tau_dv, h))
    assert paper[:, 3].max() > 1.0  # the paper's v_R = 0 breaks the sway equation by more than 1 N


def test_below_the_speed_floor_the_reference_is_the_papers_and_the_ode_starts_at_beta_zero():
    sway = SwayReference(SwaySettings(P, speed_floor=0.1), 0.1)
    sway.set_state({**sway.get_state(), "estimate": 2.0})  # the observer has held 2 N: no lag
    slow = np.array([[1.0, 2.0], [0.05, 0.02], [0.1, 0.0], [0.0, 0.0]])
    chi_R, tau_R = sway.reference(slow, 2.0, 0.3)
    chi_P, tau_P = paper_reference(slow, P, 0.3)
    np.testing.assert_array_equal(chi_R, chi_P)
    np.testing.assert_array_equal(tau_R, tau_P)
    assert sway.beta == 0.0
    fast = np.array([[1.0, 2.0], [0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    chi_R, _ = sway.reference(fast, 2.0, 0.0, hold=True)  # transition process active: the paper's
    np.testing.assert_array_equal(chi_R, paper_reference(fast, P, 0.0)[0])
    assert sway.beta == 0.0
    chi_R, _ = sway.reference(fast, 2.0, 0.0)
    assert chi_R[2] == 0.0 and chi_R[4] == 0.0  # psi_R continuous: the ODE starts at beta = 0
    for _ in range(100):  # straight path at 0.5 m/s, side force 2 N: beta -> the holding crab angle
        chi_R, _ = sway.reference(fast, 2.0, chi_R[2])
    # equilibrium of the sway equation on a straight line: d22 v_R = tau_dv
    assert chi_R[4] == pytest.approx(2.0 / P.d22, rel=1e-6)


def test_lateral_force_follows_a_slow_estimate_at_once_and_a_jump_at_the_sway_time_constant():
    h, line = 0.1, np.array([[0.0, 0.0], [0.6, 0.0], [0.0, 0.0], [0.0, 0.0]])
    sway, heading = SwayReference(SwaySettings(P, speed_floor=0.1), h), 0.0
    sway.set_state({**sway.get_state(), "estimate": 1.0})  # the observer has converged
    for _ in range(300):  # 30 s of a constant estimate: the handover's step to it is followed, then forgotten
        heading = sway.reference(line, 1.0, heading)[0][2]
    assert sway.force == pytest.approx(1.0, abs=1e-9)
    for k in range(300):  # the paper's wave, 1 + sin(0.2 t): at most 0.2 N/s
        estimate = 1.0 + np.sin(0.2 * k * h)
        heading = sway.reference(line, estimate, heading)[0][2]
        assert sway.force == pytest.approx(estimate, abs=1e-9)
    assert sway.lag() < 0.01 * P.m22 / P.d22
    jump = estimate + 10.0  # an estimate that jumps by 10 N in one sample
    smoothed = sway.estimate  # the low-pass of the estimate, whose rate is measured
    sway.reference(line, jump, heading)
    T_v = P.m22 / P.d22
    rate = (jump - smoothed) * -np.expm1(-h / RATE_SMOOTHING) / h  # 9.5 N/s
    q = (rate / ESTIMATE_RATE_SCALE) ** 4
    assert sway.lag() == pytest.approx(T_v * q / (1.0 + q), rel=1e-12)
    assert sway.lag() > 0.99 * T_v  # about the nominal sway time constant
    assert sway.force - estimate == pytest.approx(10.0 * -np.expm1(-h / sway.lag()), rel=1e-12)
    for _ in range(400):  # 40 s later the jump has been forgotten and followed
        heading = sway.reference(line, jump, heading)[0][2]
    assert sway.lag() < 1e-6 and sway.force == pytest.approx(jump, abs=1e-6)


def test_an_estimate_beyond_any_balanceable_force_holds_beta_at_the_limit_without_yaw_rate():
    """500 N of side force at 0.6 m/s (the most a crab angle within pi/4 balances: 7.2 N): beta
    reaches the limit and stays, r_R is the path's (0 on a line), not f of an unbalanceable force."""
    h, line = 0.1, np.array([[0.0, 0.0], [0.6, 0.0], [0.0, 0.0], [0.0, 0.0]])
    sway, heading = SwayReference(SwaySettings(P, speed_floor=0.1), h), 0.0
    for _ in range(200):
        chi_R, tau_R = sway.reference(line, 500.0, heading)
        heading = chi_R[2]
    assert sway.beta == pytest.approx(-BETA_MAX, abs=1e-12) and chi_R[2] == pytest.approx(-BETA_MAX, abs=1e-12)
    assert chi_R[5] == pytest.approx(0.0, abs=1e-9)  # no yaw rate at the limit (unclipped: -460 rad/s)
    # tau_rR: the held crab angle's Munk moment only
    assert tau_R[1] == pytest.approx(-(P.m11 - P.m22) * chi_R[3] * chi_R[4], abs=1e-9)


def _cross_track(traj, T, positions):
    path = np.array([traj.evaluate(t)[0] for t in np.arange(0.0, T + 20.0, 0.01)])
    return np.array([np.hypot(*(path - p).T).min() for p in positions])


@pytest.mark.parametrize("case", [CASE_I, CASE_II], ids=["case_I_line", "case_II_sine"])
def test_closed_loop_beats_the_paper_reference(case):
    traj, T = case
    figures = {}
    for model in ("paper", "sway_consistent"):
        log = simulate(traj, T, preset("proposed", reference_model=model))
        assert np.all(log["status"] == 0) and np.all(np.abs(log["tau"]) <= 48.0), model
        late = log["t"] >= 20.0
        figures[model] = (np.sqrt(np.mean(log["pos_err"][late] ** 2)),
                          _cross_track(traj, T, log["chi"][late, :2]).mean(), np.abs(log["tau"][:, 1]).max())
    # measured (m): Case I RMS 0.132 -> 0.032, cross-track 0.103 -> 0.027;
    # Case II RMS 0.148 -> 0.032, cross-track 0.123 -> 0.027
    # peak |tau_r| (N.m): 15.3 -> 15.3 (Case I), 13.5 -> 13.5 (Case II): the ODE starts after the transition
    (rms_paper, ct_paper, peak_paper), (rms_sway, ct_sway, peak_sway) = figures["paper"], figures["sway_consistent"]
    assert rms_sway * 3.0 < rms_paper
    assert ct_sway * 3.0 < ct_paper
    assert peak_sway < 1.25 * peak_paper


def test_on_cybership_ii_the_sway_mode_keeps_tracking_and_beats_the_papers_reference():
    """Case I over 40 s on the CyberShip II model with the paper's disturbance, controller on Table 1.

    Before the lateral force was filtered, the sway mode left the track here (37 m RMS over
    100 s): the estimate fed back on itself through the reference yaw rate.
    """
    traj = CASE_I[0]
    p = hifi_model.params(**{f"dist_{a}_{k}": v for a, (b, amp) in zip("uvr", ((5, 5), (1, 1), (5, 5)))
                             for k, v in (("bias", b), ("amp", amp), ("omega", 0.2))})
    rms = {}
    for model in ("paper", "sway_consistent"):
        ctrl = TrackingController(traj, preset("proposed", reference_model=model), CHI0)
        state, err = np.concatenate([CHI0, [0.0, 0.0]]), []
        for k in range(400):
            t = 0.1 * k
            out = ctrl.step(t, state[:6])
            assert out.qp_status == 0, (model, t)
            err.append(np.hypot(*(state[:2] - traj.evaluate(t)[0])))
            state = hifi_model.step(t, state, out.tau, 0.1, p, rtol=1e-8, atol=1e-9)
        late = np.array(err[200:])
        rms[model] = np.sqrt(np.mean(late ** 2))
        assert late.max() < 0.5, model
    # measured: paper 0.249 m, sway_consistent 0.126 m (max 0.47, 0.26 m)
    assert rms["sway_consistent"] < 0.6 * rms["paper"]


def test_default_is_the_paper_reference():
    assert preset("proposed").reference_model == "paper"
    ctrl = TrackingController(CASE_II[0], preset("proposed"), CHI0)
    assert ctrl.sway is None and ctrl.get_state()["sway"] is None


@pytest.mark.parametrize("make, message", [
    (lambda: preset("proposed", reference_model="flat"), "reference_model = 'flat' is unknown; use one of paper"),
    (lambda: TrackingController(CASE_I[0], preset("proposed", reference_model="sway_consistent",
                                                  params=VesselParams(m11=40.0)), CHI0), "needs m22 > m11"),
])
def test_bad_reference_model_is_a_clear_error(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_controller_fmu_takes_the_reference_model_parameter():
    """The shipped Case II through the built FMUs (`make fmus`), over [0, 60 s]."""
    for name in ("USVPlant", "USVController"):
        resolve_fmu(name)  # fails with the fix when the FMUs have not been built
    scenario = Path(__file__).resolve().parents[1] / "scenarios" / "case2_sine.toml"
    metrics = {}
    for model in ("paper", "sway_consistent"):
        res = run_scenario(scenario, variant="proposed",
                           overrides={"controller.reference_model": model, "stop_time": 60.0})
        assert res.status == "ok", res.error
        metrics[model] = res.metrics
    assert metrics["sway_consistent"]["rms_position_error"] * 3.0 < metrics["paper"]["rms_position_error"]
    assert metrics["sway_consistent"]["mean_cross_track_error"] * 3.0 < metrics["paper"]["mean_cross_track_error"]


# CyberShip II's diagonal model as `usv-cosim identify` fits it (docs/identify.md): it describes
# the vessel's open-loop manoeuvres, not its sway along a track (proposed_sway 0.98 m RMS on
# Case II against proposed's 0.21 m without the monitors)
IDENTIFIED_HIFI = VesselParams(m11=17.19, m22=26.04, m33=1.888, d11=4.907, d22=5.777, d33=4.882)
HIFI_PAPER_DISTURBANCE = hifi_model.params(**{f"dist_{a}_{k}": v for a, (b, amp) in zip("uvr", ((5, 5), (1, 1), (5, 5)))
                                              for k, v in (("bias", b), ("amp", amp), ("omega", 0.2))})


def test_on_a_vessel_the_model_does_not_describe_both_monitors_of_best_blend_back():
    """Case II on the CyberShip II model, the controller on IDENTIFIED_HIFI, `best`, 40 s: each monitor
    turns its part off within 20 s (measured: 10.6 s and 16.1 s), its ratio above 0.9; the weight then
    falls to 0 at 1 / BLEND_TIME per second and stays there for 10 s at least (the hysteresis: the
    sway part's ratio, while the paper's reference is used, falls below 0.4 at 37 s and it blends in
    again; the wave part's stays near 1.15)."""
    traj = CASE_II[0]
    p = HIFI_PAPER_DISTURBANCE
    ctrl = TrackingController(traj, preset("best", params=IDENTIFIED_HIFI), CHI0)
    state, outs = np.concatenate([CHI0, [0.0, 0.0]]), []
    for k in range(400):
        t = 0.1 * k
        outs.append(ctrl.step(t, state[:6]))
        state = hifi_model.step(t, state, outs[-1].tau, 0.1, p, rtol=1e-8, atol=1e-9)
    weights = np.array([[o.sway_weight, o.wave_weight] for o in outs])
    ratios = np.array([[o.sway_ratio, o.wave_ratio] for o in outs])
    assert np.all((weights >= 0.0) & (weights <= 1.0))
    assert np.max(np.abs(np.diff(weights[60:], axis=0))) <= 0.1 / BLEND_TIME + 1e-12  # from the handover on
    for part in (0, 1):
        off = int(np.argmax(weights[:, part] < 1.0))  # the sample its monitor turned the part off
        assert 0 < off < 200 and ratios[off, part] > OFF_RATIO, part
        assert np.all(weights[off + int(BLEND_TIME / 0.1):off + 150, part] == 0.0), part  # the paper's method
    assert not ctrl.wave_monitor.active
