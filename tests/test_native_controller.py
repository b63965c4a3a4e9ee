"""The C controller core (fmus/c/models/USVController/) against the Python controller
(controller/).

The core is compiled into a shared library and driven through ctypes (fmus/build/controller_core.py
Core). Tie tests: the Python controller runs a short closed loop (a scipy stand-in plant with
the paper's disturbance, measurements delayed and noisy for the HIL variants); its recorded
inputs are replayed through the C controller and the commands compared at every step (and for
the wave disturbance model, method = "best", the estimate tau_d_hat and the locked frequency).
"""
import ctypes
import math
import os

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp
from scipy.interpolate import make_interp_spline

from controller import trajectory as tr
from controller.terminal import TerminalCost, TerminalSettings, kappa_limit, lqr_gain, lyapunov_terminal
from controller.tracking import TrackingController, preset
from controller.vessel import VesselParams, dynamics
import native_states
from fmu_support import isolated
from fmus.build import controller_core as nc

CHI0 = (-1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
LINE = dict(trajectory_kind="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
TRAJECTORIES = {"line": tr.line(0.6, 0.3, 4.0), "sine": tr.sine(0.5, 10.0, 0.1, 2.0)}
NOISE = np.array([0.02, 0.02, 0.005, 0.01, 0.01, 0.005])  # scenarios/case2_hil.toml
RTOL = 1e-6


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    return nc.Core(nc.ensure_shared_library(tmp_path_factory.getbasetemp().parent / "native-core"))


def disturbance(t):
    s = math.sin(0.2 * t)
    return np.array([5 + 5 * s, 1 + s, 5 + 5 * s])


def record(traj, config, T, delay=0, seed=None):
    """Closed loop of the Python controller over [0, T]: [(t, measured state, command)] per sample.

    delay (samples) and seed (Gaussian sensor noise of case2_hil.toml) impair the measurements; each
    command reaches the plant the controller's actuation_delay late (the loop it is made for)."""
    rng = None if seed is None else np.random.default_rng(seed)
    ctrl = TrackingController(traj, config, np.array(CHI0))
    h, chi, history, out = config.sample_time, np.array(CHI0), [np.array(CHI0)] * (delay + 1), []
    commands = [np.zeros(2)] * config.actuation_samples
    for k in range(int(round(T / h))):
        t = k * h
        measured = history[-1 - delay] + (0.0 if rng is None else rng.normal(0.0, NOISE))
        out.append((t, measured, ctrl.step(t, measured).tau.copy()))
        commands.append(out[-1][2])
        tau = commands.pop(0)
        chi = solve_ivp(lambda s, x: dynamics(x, tau, config.params, disturbance(s)), (t, t + h), chi,
                        rtol=1e-8, atol=1e-9).y[:, -1]
        history.append(chi)
    return out


def replay(controller, recorded):
    """Commands (n, 2) of `controller` (C, or a Python TrackingController) on the recorded inputs."""
    step = controller.step
    return np.array([np.array(step(t, measured).tau[:]) for t, measured, _ in recorded])


def relative_error(a, b):
    """max |a - b| / max(|b|, 1 N): relative to the command, absolute below 1 N (N, N.m)."""
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)))


CASES = {  # name: (trajectory, FMU parameters, ControllerConfig preset and overrides, delay, noise seed)
    "case_I_proposed": ("line", {}, ("proposed", {}), 0, None),
    "case_II_proposed": ("sine", {}, ("proposed", {}), 0, None),
    "case_II_method_I": ("sine", {"method": "method_I"}, ("method_I", {}), 0, None),
    "case_II_method_II": ("sine", {"method": "method_II"}, ("method_II", {}), 0, None),
    "case_II_method_III": ("sine", {"method": "method_III"}, ("method_III", {}), 0, None),
    "case_II_sway": ("sine", {"reference_model": "sway_consistent"}, ("proposed", {"reference_model": "sway_consistent"}),
                     0, None),
    "hil_delay_compensated": ("sine", {"measurement_delay": 0.2}, ("proposed", {"measurement_delay": 0.2}), 2, 2022),
    "case_I_best": ("line", {"method": "best"}, ("best", {}), 0, None),
    "case_II_best": ("sine", {"method": "best"}, ("best", {}), 0, None),
    "case_II_wave_model_only": ("sine", {"disturbance_model": "wave"}, ("proposed", {"disturbance_model": "wave"}),
                                0, None),
    "hil_best_delay_compensated": ("sine", {"method": "best", "measurement_delay": 0.2},
                                   ("best", {"measurement_delay": 0.2}), 2, 2022),
    "jacobi_best_actuation_delay": ("sine", {"method": "best", "actuation_delay": 0.1},
                                    ("best", {"actuation_delay": 0.1}), 0, None),
    "jacobi_proposed_actuation_delay": ("line", {"actuation_delay": 0.1}, ("proposed", {"actuation_delay": 0.1}), 0,
                                        None),
    "best_two_sample_actuation_delay": ("sine", {"method": "best", "actuation_delay": 0.2},
                                        ("best", {"actuation_delay": 0.2}), 0, None),
    "both_delays": ("sine", {"measurement_delay": 0.2, "actuation_delay": 0.1},
                    ("proposed", {"measurement_delay": 0.2, "actuation_delay": 0.1}), 2, 2022),
}


# Cases compared over a shorter run: beyond it the Python controller fed inputs one ulp apart drifts
# from itself by more than RTOL (both_delays: from 13 s; compared over 20 s in the test below).
RECORD_TIME = {"both_delays": 12.0}


@pytest.mark.parametrize("name", CASES)
def test_commands_match_the_python_controller_on_recorded_inputs(core, name):
    kind, params, (method, overrides), delay, seed = CASES[name]
    recorded = record(TRAJECTORIES[kind], preset(method, **overrides), RECORD_TIME.get(name, 20.0), delay, seed)
    native = core.controller({**(LINE if kind == "line" else SINE), **params}, CHI0)
    commands = replay(native, recorded)
    assert relative_error(commands, np.array([tau for *_, tau in recorded])) < RTOL


WAVE_RTOL = 1e-9  # tau_d_hat and omega: measured 1e-11 and 1e-12 over 30 s (the commands: 1e-11)


@pytest.mark.parametrize("kind, params, overrides", [
    ("sine", {"method": "best"}, {}), ("line", {"method": "best"}, {}),
    ("sine", {"method": "best", "use_observer": False}, {"use_observer": False}),  # estimated, not compensated
    ("sine", {"method": "best", "wave_frequency_gain": 0.0, "wave_frequency": 0.25}, {"wave_frequency_gain": 0.0,
                                                                                     "wave_frequency": 0.25}),
])
def test_wave_model_estimate_and_locked_frequency_match_the_python_controller(core, kind, params, overrides):
    """Over 30 s the frequency lock (from sample 125: the 2.5 s start and 10 s of the narrow-band
    observer's settling) moves omega away from its first guess; tau_d_hat, omega and the commands
    agree at every sample."""
    config = preset("best", **overrides)
    recorded = record(TRAJECTORIES[kind], config, 30.0)
    python = TrackingController(TRAJECTORIES[kind], config, np.array(CHI0))
    native = core.controller({**(LINE if kind == "line" else SINE), **params}, CHI0)
    ours, theirs = [], []
    for t, measured, _ in recorded:
        a, b = python.step(t, measured), native.step(t, measured)
        theirs.append([*a.tau, *a.disturbance_estimate, a.wave_frequency])
        ours.append([*b.tau, *b.disturbance_estimate, b.wave_frequency])
    ours, theirs = np.array(ours), np.array(theirs)
    assert relative_error(ours[:, :2], theirs[:, :2]) < RTOL
    assert relative_error(ours[:, 2:5], theirs[:, 2:5]) < WAVE_RTOL
    assert np.max(np.abs(ours[:, 5] / theirs[:, 5] - 1.0)) < WAVE_RTOL
    omega0 = config.wave_frequency
    assert ours[0, 5] == omega0
    if config.wave_frequency_gain > 0:
        assert abs(ours[-1, 5] - omega0) > 1e-3  # the lock has moved it (to 0.192 rad/s here)
    else:
        assert np.all(ours[:, 5] == omega0)
    assert np.ptp(ours[:, 3]) > 0.5  # the estimate follows the wave (sway: 1 + sin(0.2 t) N)


def test_the_consistency_monitors_blending_back_match_the_python_controller(core):
    """Case II on the CyberShip II model with its identified diagonal model in the controller, `best`,
    40 s (test_controller_sway: both monitors turn their parts off, through blends): the commands,
    the weights and the monitors' ratios agree at every sample. The start saturates both thrusters,
    where the QPs amplify rounding (the Python controller fed inputs one ulp apart: 1.5e-5
    relative in the commands); the C controller's commands: 3.9e-4 relative."""
    import hifi_model
    from test_controller_sway import HIFI_PAPER_DISTURBANCE, IDENTIFIED_HIFI
    python = TrackingController(TRAJECTORIES["sine"], preset("best", params=IDENTIFIED_HIFI), np.array(CHI0))
    model = {name: getattr(IDENTIFIED_HIFI, name) for name in ("m11", "m22", "m33", "d11", "d22", "d33")}
    native = core.controller({**SINE, "method": "best", **model}, CHI0)
    state, ours, theirs = np.concatenate([CHI0, [0.0, 0.0]]), [], []
    for k in range(400):
        t = 0.1 * k
        a, b = python.step(t, state[:6]), native.step(t, state[:6])
        theirs.append([*a.tau, a.sway_weight, a.wave_weight, a.sway_ratio, a.wave_ratio])
        ours.append([*b.tau, b.sway_weight, b.wave_weight, b.sway_ratio, b.wave_ratio])
        state = hifi_model.step(t, state, a.tau, 0.1, HIFI_PAPER_DISTURBANCE, rtol=1e-8, atol=1e-9)
    ours, theirs = np.array(ours), np.array(theirs)
    assert relative_error(ours[:, :2], theirs[:, :2]) < 2e-3
    assert np.max(np.abs(ours[:, 2:] - theirs[:, 2:])) < 1e-3
    for weights in (ours, theirs):  # both parts blended and off (the sway one on again from 37 s)
        assert np.any(weights[:, 2] == 0.0) and weights[-1, 3] == 0.0
        assert np.any((weights[:, 2] > 0.0) & (weights[:, 2] < 1.0)) and np.any((weights[:, 3] > 0.0) & (weights[:, 3] < 1.0))


@pytest.mark.parametrize("params, overrides, T", [
    ({"R_r": 100.0}, {"R": (1.0, 100.0)}, 15.0),
    ({"measurement_delay": 0.2, "actuation_delay": 0.1}, {"measurement_delay": 0.2, "actuation_delay": 0.1}, 20.0)])
def test_ill_conditioned_hil_variant_matches_within_the_python_controllers_own_reproducibility(core, params, overrides,
                                                                                                T):
    """case2_hil proposed_slow_yaw (0.2 s delay uncompensated, noise, R_r = 100), and the 0.2 s delay
    compensated with a Jacobi step on top (noise): here the QP's ADMM path is so sensitive that the
    Python controller fed inputs one ulp apart drifts apart by more than 1e-6 (the adapted rho
    carries the difference from sample to sample). The C controller must stay as close to the
    Python one as the Python one stays to itself."""
    config = preset("proposed", **overrides)
    recorded = record(TRAJECTORIES["sine"], config, T, delay=2, seed=2022)
    python = np.array([tau for *_, tau in recorded])
    nudged = [(t, np.nextafter(measured, np.inf), tau) for t, measured, tau in recorded]
    own = relative_error(replay(TrackingController(TRAJECTORIES["sine"], config, np.array(CHI0)), nudged), python)
    native = relative_error(replay(core.controller({**SINE, **params}, CHI0), recorded), python)
    assert own > RTOL  # the premise: the variant is not reproducible to 1e-6 by the Python controller itself
    assert native < 3.0 * own


def test_two_controllers_side_by_side_each_give_their_solo_result(core):
    line, sine = record(TRAJECTORIES["line"], preset("proposed"), 10.0), record(TRAJECTORIES["sine"], preset("proposed"), 10.0)
    solo = [replay(core.controller(LINE, CHI0), line), replay(core.controller(SINE, CHI0), sine)]
    a, b = core.controller(LINE, CHI0), core.controller(SINE, CHI0)
    together = [[], []]
    for (t, chi_a, _), (_, chi_b, _) in zip(line, sine):  # interleaved steps, one process
        together[0].append(np.array(a.step(t, chi_a).tau[:]))
        together[1].append(np.array(b.step(t, chi_b).tau[:]))
    np.testing.assert_array_equal(np.array(together[0]), solo[0])
    np.testing.assert_array_equal(np.array(together[1]), solo[1])


@pytest.mark.parametrize("params", [SINE, {**SINE, "reference_model": "sway_consistent", "measurement_delay": 0.2},
                                    {**SINE, "method": "best", "actuation_delay": 0.2},
                                    {**SINE, "method": "best"}])
def test_restored_state_reproduces_outputs_bit_for_bit(core, params):
    """Saved at 18 s: for method = best the frequency lock is running then (from 16.5 s: the
    transition hands over at 4 s, the bias-only start lasts 2.5 s more, the lock waits 10 s)."""
    recorded = record(TRAJECTORIES["sine"], preset("proposed"), 23.0)

    def run(controller, part):  # commands, tau_d_hat and omega
        return np.array([[*o.tau, *o.disturbance_estimate, o.wave_frequency]
                         for o in (controller.step(t, measured) for t, measured, _ in part)])

    ctrl = core.controller(params, CHI0)
    first = run(ctrl, recorded[:180])
    saved = ctrl.get_state()
    rest = run(ctrl, recorded[180:])
    fresh = core.controller(params, CHI0)
    fresh.set_state(saved)
    np.testing.assert_array_equal(run(fresh, recorded[180:]), rest)
    ctrl.set_state(saved)  # a rollback of the same instance
    np.testing.assert_array_equal(run(ctrl, recorded[180:]), rest)
    assert first.shape == (180, 6)
    if params.get("method") == "best":
        assert first[-1, 5] != first[-2, 5] != 0.2  # the lock moves omega at every sample


@pytest.fixture(scope="module")
def core_without_lookahead(tmp_path_factory):
    """The core built with USVC_LOOKAHEAD = 0: every terminal-cost refresh solved in its own sample."""
    dest = tmp_path_factory.mktemp("core-without-lookahead")
    objects = nc.compile_objects(nc.core_files(), dest, extra=("-DUSVC_LOOKAHEAD=0",))
    nc._run(["cc", "-shared", "-o", str(dest / "libusvc.so"), *map(str, objects), "-lm"])
    return nc.Core(dest / "libusvc.so")


def lookahead_counts(core, controller):
    """(refreshes taken from those prepared ahead, refreshes solved in their own sample)."""
    core.lib.usvc_terminal_ahead_counts.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_long)]
    counts = (ctypes.c_long * 2)()
    core.lib.usvc_terminal_ahead_counts(controller.handle, counts)
    return tuple(counts)


@pytest.mark.parametrize("name", ["case_I_proposed", "case_II_proposed", "case_II_method_I", "both_delays"])
def test_refreshes_prepared_ahead_change_no_output_bit(core, core_without_lookahead, name):
    """The look-ahead moves the terminal cost's solves to earlier samples (the transition's ramp to
    initialisation): the commands are those of every refresh solved in its sample, bit for bit, and
    all but the one at the transition's latch (not predictable from the reference) come prepared."""
    kind, params, (method, overrides), delay, seed = CASES[name]
    recorded = record(TRAJECTORIES[kind], preset(method, **overrides), 30.0, delay, seed)
    config = {**(LINE if kind == "line" else SINE), **params}
    ahead, in_sample = core.controller(config, CHI0), core_without_lookahead.controller(config, CHI0)
    np.testing.assert_array_equal(replay(ahead, recorded), replay(in_sample, recorded))
    assert ahead.terminal_counts() == in_sample.terminal_counts()
    hits, misses = lookahead_counts(core, ahead)
    assert hits + misses == lookahead_counts(core_without_lookahead, in_sample)[1] > 20
    assert misses <= 1 and lookahead_counts(core_without_lookahead, in_sample)[0] == 0


def test_a_state_restored_in_the_transitions_ramp_continues_bit_for_bit(core, core_without_lookahead):
    """Restored at sample 20 into a new controller: its refreshes prepared at initialisation serve it."""
    recorded = record(TRAJECTORIES["sine"], preset("proposed"), 8.0)
    ctrl = core.controller(SINE, CHI0)
    replay(ctrl, recorded[:20])
    fresh = core.controller(SINE, CHI0)
    fresh.set_state(ctrl.get_state())
    reference = core_without_lookahead.controller(SINE, CHI0)
    replay(reference, recorded[:20])
    np.testing.assert_array_equal(replay(fresh, recorded[20:]), replay(reference, recorded[20:]))
    assert lookahead_counts(core, fresh)[0] > 10


def test_a_reset_controller_is_a_new_one(core):
    recorded = record(TRAJECTORIES["sine"], preset("proposed"), 8.0)
    used = core.controller(SINE, (3.0, 1.0, 0.5, 0.2, 0.0, 0.0), t0=2.0)
    replay(used, recorded[:40])
    used.reset(CHI0, 0.0)
    np.testing.assert_array_equal(replay(used, recorded), replay(core.controller(SINE, CHI0), recorded))


def test_the_library_constants_reach_the_generated_header():
    from controller import wave_observer
    from fmus.build import controller_table
    header = controller_table.c_files()["usvc_parameters.h"]
    assert f"#define USVC_WAVE_START_TIME_CONSTANTS {wave_observer.START_TIME_CONSTANTS!r}" in header
    assert f"#define USVC_WAVE_LOCK_TIME_CONSTANTS {wave_observer.LOCK_TIME_CONSTANTS!r}" in header


@pytest.mark.parametrize("omega", [0.05, 0.2, 1.0])
def test_wave_observer_gains_place_the_poles_as_scipy_does(core, omega):
    """usvc_wave_gains (Ackermann in closed form) against scipy.signal.place_poles on distinct
    poles, and a triple pole (which place_poles refuses) by the characteristic polynomial."""
    import scipy.signal
    from controller.wave_observer import observer_gains, transition
    Phi, H = transition(omega, 0.1)
    poles = [[0.74, 0.95, 0.9], [0.8] * 3]
    K = _doubles(np.zeros(6))
    core.lib.usvc_wave_gains(ctypes.c_double(Phi[1, 1]), ctypes.c_double(Phi[1, 2]), _doubles(H), _doubles(poles),
                             2, K)
    K = np.array(K[:]).reshape(2, 3)
    np.testing.assert_allclose(K[0], scipy.signal.place_poles(Phi.T, H[:, None], poles[0]).gain_matrix.ravel(),
                               rtol=1e-8)
    np.testing.assert_allclose(np.poly(Phi - np.outer(K[1], H)), np.poly(poles[1]), atol=1e-10)
    np.testing.assert_allclose(K, observer_gains(Phi, H, poles), rtol=1e-12)


def test_foreign_or_corrupt_state_is_refused(core):
    ctrl = core.controller(SINE, CHI0)
    ctrl.step(0.0, CHI0)
    state = ctrl.get_state()
    with pytest.raises(nc.CoreError, match="not one of this controller"):
        core.controller({**SINE, "kappa": 1.005}, CHI0).set_state(state)
    with pytest.raises(nc.CoreError, match="not one of this controller"):
        ctrl.set_state(state[:-1])
    corrupt = list(state)
    corrupt[7 + 4] = 0.5  # the `latched` flag
    with pytest.raises(nc.CoreError, match="latched"):
        ctrl.set_state(corrupt)
    corrupt = list(state)
    corrupt[-1] = math.inf
    with pytest.raises(nc.CoreError, match="invalid"):
        ctrl.set_state(corrupt)
    for huge in (1e300, 2.0 ** 63, -1.0):  # a count beyond its type (a long here) is undefined behaviour when cast
        corrupt = list(state)
        corrupt[-1] = huge  # the terminal's kappa reductions
        with pytest.raises(nc.CoreError, match="invalid terminal kappa_reductions"):
            ctrl.set_state(corrupt)
        corrupt = list(state)
        corrupt[-94] = huge  # the MPC's count of failed solves (an int), before the terminal's 93 values
        with pytest.raises(nc.CoreError, match="invalid mpc failures"):
            ctrl.set_state(corrupt)
    np.testing.assert_array_equal(ctrl.get_state(), state)  # unchanged by the refused loads
    wave = core.controller({**SINE, "method": "best"}, CHI0)
    wave.step(0.0, CHI0)
    state = wave.get_state()
    assert len(state) == len(ctrl.get_state()) + 33 + 27  # the wave observer: X 18, omega, C, D, samples,
    #   start_samples, nu, n, tau 3 each, flag; the monitors (sway, wave) 12 each and the paper's estimate 3
    corrupt = list(state)
    corrupt[7 + 5 + 9 + 1 + 18] = 1.5  # omega, beyond wave_frequency_max = 1 rad/s
    with pytest.raises(nc.CoreError, match="invalid wave omega"):
        wave.set_state(corrupt)
    corrupt = list(state)
    corrupt[7 + 5 + 10 + 33 + 2 + 7 + 1 + 5 + 11] = 1.5  # the sway monitor's weight, after the trend, heading, sway
    with pytest.raises(nc.CoreError, match="invalid sway_monitor weight"):
        wave.set_state(corrupt)
    np.testing.assert_array_equal(wave.get_state(), state)


def test_a_new_state_field_is_one_line_of_its_components_table(core, tmp_path_factory, tmp_path):
    """One line added to observer.c's table (its gains beta, 3 values, as if they were state) and
    nothing else: the state is 3 values longer, and they are saved, checked (named in a refusal)
    and restored; a restored state continues bit for bit. Only observer.c is compiled again."""
    built = nc.ensure_shared_library(tmp_path_factory.getbasetemp().parent / "native-core").parent  # core's
    source = (built / "src" / "observer.c").read_text()
    line = "    {USVC_STATE_FIELD(usvc_observer, tau_prev, 3, USVC_STATE_FINITE)},\n"
    assert source.count(line) == 1
    (tmp_path / "observer.c").write_text(source.replace(line, line + line.replace("tau_prev", "beta")))
    nc._run(["cc", *nc.CFLAGS, *nc.WARNINGS, f"-I{built / 'src'}", "-c", str(tmp_path / "observer.c"), "-o",
             str(tmp_path / "observer.o")])
    objects = [str(o) for o in sorted((built / "obj").glob("*.o")) if o.name != "observer.o"]
    nc._run(["cc", "-shared", "-o", str(tmp_path / "libusvc.so"), *objects, str(tmp_path / "observer.o"), "-lm"])
    grown = nc.Core(tmp_path / "libusvc.so")
    recorded = record(TRAJECTORIES["sine"], preset("proposed"), 3.0)
    ctrl, plain = grown.controller(SINE, CHI0), core.controller(SINE, CHI0)
    replay(ctrl, recorded[:20])
    replay(plain, recorded[:20])
    state, plain_state = ctrl.get_state(), plain.get_state()
    observer = 7 + 4 + 1  # after the header, the transition process and the latch
    assert len(state) == len(plain_state) + 3
    assert state[:observer + 9] + state[observer + 12:] == plain_state
    assert all(0.0 < b < 1.0 for b in state[observer + 9:observer + 12])  # the gains, saved as they are
    corrupt = list(state)
    corrupt[observer + 10] = math.nan
    with pytest.raises(nc.CoreError, match="invalid observer beta"):
        ctrl.set_state(corrupt)
    fresh = grown.controller(SINE, CHI0)
    fresh.set_state(state)
    np.testing.assert_array_equal(replay(fresh, recorded[20:]), replay(plain, recorded[20:]))


STATE_REL_TOL = 1e-9  # of an output's largest magnitude over the samples: far above last-bit differences


@pytest.mark.parametrize("name", native_states.CASES)
def test_a_state_saved_by_an_earlier_build_restores_and_continues_as_it_did(core, name):
    """tests/data/native_states/<name>.json (tests/native_states.py): a state saved by the build of
    the hand-written walk and assign loads bit for bit, and the next samples give the outputs that
    build gave (integers exactly, the rest to STATE_REL_TOL); without it they are far off."""
    data = native_states.load(name)
    ctrl = core.controller(data["parameters"], data["chi0"])
    ctrl.set_state(list(data["state"]))
    np.testing.assert_array_equal(np.array(ctrl.get_state()).view(np.uint64), data["state"].view(np.uint64))
    expected = data["outputs"]
    scale = np.maximum(np.max(np.abs(expected), axis=0), 1e-300)
    tol = np.where(np.isin(np.arange(expected.shape[1]), native_states.EXACT), 0.0, STATE_REL_TOL * scale)

    def continued(controller):
        return np.array([native_states.outputs(controller.step(t, chi)) for t, *chi in data["inputs"]])

    assert np.all(np.abs(continued(ctrl) - expected) <= tol)
    unrestored = continued(core.controller(data["parameters"], data["chi0"]))
    assert np.max(np.abs(unrestored - expected)[:, :2] / scale[:2]) > 1e3 * STATE_REL_TOL


@pytest.mark.parametrize("params, message", [
    ({"kappa": 1.05}, "kappa = 1.05: eq. 21 has no positive-definite solution"),
    ({"kappa": 1.0}, "kappa = 1.0: must be a finite number > 1 \\(eq. 21 needs kappa > 1"),
    ({"Np": 5, "Nc": 8}, "Nc = 8 > Np = 5"),
    ({"sample_time": 0.0}, "sample_time = 0.0: must be a finite number > 0"),
    ({"m22": -1.0}, "m22 = -1.0: must be a finite number > 0"),
    ({"Q_y": math.nan}, "Q = \\(100.0, nan"),
    ({"tau_min_u": 1.0}, "tau_min = \\(1.0, -48.0\\): every entry must be a finite number < 0, the u entry is 1.0"),
    ({"method": 6}, r"method = 6 is not an item of Method; use one of 1 \(proposed\), 2 \(method_I\), 3 \(method_II\), "
                    r"4 \(method_III\), 5 \(best\)"),
    ({"method_name": "method_IV"}, r"method_name = 'method_IV' is not an item of Method; use one of proposed, "),
    ({"method": "best", "method_name": "method_I"}, r"method = 5 \(best\) and method_name = 'method_I' disagree"),
    ({"reference_model_name": "exact"}, "reference_model_name = 'exact' is not an item"),
    ({"disturbance_model_name": "waves"}, r"disturbance_model_name = 'waves' is not an item of DisturbanceModel; "
                                          r"use one of constant, wave \(or ''"),
    ({"trajectory_kind_name": "circle"}, "trajectory_kind_name = 'circle' is not an item"),
    ({"trajectory_kind": "waypoints", "trajectory_file": ""}, "needs trajectory_file"),
    ({"trajectory_kind": "waypoints", "trajectory_file": "no/such.csv"}, "trajectory_file = 'no/such.csv' cannot be read"),
    ({"trajectory_speed": math.inf}, "trajectory_speed = inf: must be a finite number"),
    ({"reference_model": "sway_consistent", "m22": 20.0}, "needs m22 > m11"),
])
def test_bad_parameter_is_refused_with_its_name(core, params, message):
    with pytest.raises(nc.CoreError, match=message):
        core.controller({**SINE, **params}, CHI0)


@pytest.mark.parametrize("fmu, config", [
    ({"wave_frequency_max": 20.0}, {"wave_frequency_max": 20.0}),
    ({"wave_frequency_min": 0.0}, {"wave_frequency_min": 0.0}),
    ({"wave_frequency": 1.5}, {"wave_frequency": 1.5}),
    ({"wave_frequency_gain": -1.0}, {"wave_frequency_gain": -1.0}),
    ({"wave_frequency_gain": math.nan}, {"wave_frequency_gain": math.nan}),
    ({"wave_oscillator_ratio": 0.0}, {"wave_oscillator_ratio": 0.0}),
    ({"wave_lock_ratio": math.inf}, {"wave_lock_ratio": math.inf}),
    ({"wave_bandwidth_v": 0.0}, {"wave_bandwidth": (2.0, 0.0, 2.0)}),
    ({"wave_bandwidth_r": math.nan}, {"wave_bandwidth": (2.0, 2.0, math.nan)}),
])
def test_bad_wave_parameter_is_refused_with_the_python_controllers_message(core, fmu, config):
    with pytest.raises(ValueError) as python:
        preset("best", **config)
    with pytest.raises(nc.CoreError) as native:
        core.controller({**SINE, "method": "best", **fmu}, CHI0)
    assert str(native.value) == str(python.value)


@pytest.mark.parametrize("fmu, config", [
    ({"Q_x": 1e300}, {"Q": (1e300,) + (100.0,) * 5}),
    ({"R_u": 1e-300}, {"R": (1e-300, 1.0)}),
    ({"speed_floor": 1e3}, {"speed_floor": 1e3}),
    ({"measurement_delay": 50.0}, {"measurement_delay": 50.0}),
    ({"actuation_delay": 50.0}, {"actuation_delay": 50.0}),
    ({"actuation_delay": 6.0, "measurement_delay": 6.0}, {"actuation_delay": 6.0, "measurement_delay": 6.0}),
    ({"osqp_max_iter": 2147483647}, {"osqp_max_iter": 2147483647}),
    ({"osqp_eps": 1e-300}, {"osqp_eps": 1e-300}),
    ({"Np": 201, "Nc": 10}, {"Np": 201, "Nc": 10}),
])
def test_a_parameter_beyond_its_named_limit_is_refused_with_the_python_controllers_message(core, fmu, config):
    with pytest.raises(ValueError) as python:
        preset("proposed", **config)
    with pytest.raises(nc.CoreError) as native:
        core.controller({**SINE, **fmu}, CHI0)
    assert str(native.value) == str(python.value)


def test_the_slowest_osqp_settings_the_limits_admit_still_return_a_sample(core):
    from controller.tracking import MAX_OSQP_ITERATIONS, MIN_OSQP_EPS
    ctrl = core.controller({**SINE, "osqp_max_iter": MAX_OSQP_ITERATIONS, "osqp_eps": MIN_OSQP_EPS}, CHI0)
    assert np.isfinite(ctrl.step(0.0, CHI0).tau[:]).all()  # OSQP's time limit stops a solve that would not


def test_a_trajectory_faster_than_a_vessel_is_refused_with_the_python_controllers_message(core):
    with pytest.raises(ValueError) as python:
        TrackingController(tr.sine(1e6, 10.0, 0.1, 2.0), preset("proposed"), np.array(CHI0))
    with pytest.raises(nc.CoreError) as native:
        core.controller({**SINE, "trajectory_speed": 1e6}, CHI0)
    assert str(native.value) == str(python.value) and "beyond the limit of 100 m/s" in str(native.value)


def test_non_finite_measurement_is_refused(core):
    ctrl = core.controller(SINE, CHI0)
    with pytest.raises(nc.CoreError, match="measured_state = .*nan"):
        ctrl.step(0.0, (0.0, 0.0, math.nan, 0.0, 0.0, 0.0))


# -- the terminal cost's linear algebra against scipy ------------------------------------------------
def _doubles(values):
    flat = np.ascontiguousarray(values, dtype=float).ravel()
    return (ctypes.c_double * len(flat))(*flat)


@pytest.mark.parametrize("u, r", [(0.1, 0.0), (0.5, 0.05), (1.2, -0.2)])
def test_dare_gain_eq21_and_kappa_limit_agree_with_scipy(core, u, r):
    cost = TerminalCost(TerminalSettings(VesselParams(), (100.0,) * 6, (1.0, 1.0), 1.01, 0.1, 0.05, 0.02), 0.1)
    At, Bt = cost.system(u, r, 0.0)
    Qhat, R = cost.Qhat, cost.R
    lib = core.lib
    X = _doubles(np.zeros((8, 8)))
    assert lib.usvc_dare(_doubles(At), _doubles(Bt), _doubles(Qhat), _doubles(R), X) == 0
    X_ref = sla.solve_discrete_are(At, Bt, Qhat, R)
    np.testing.assert_allclose(np.array(X[:]).reshape(8, 8), X_ref, rtol=1e-9, atol=1e-9 * np.abs(X_ref).max())
    K = _doubles(np.zeros((2, 8)))
    assert lib.usvc_lqr_gain(_doubles(At), _doubles(Bt), _doubles(Qhat), _doubles(R), K) == 0
    K_ref = lqr_gain(At, Bt, Qhat, R)
    np.testing.assert_allclose(np.array(K[:]).reshape(2, 8), K_ref, rtol=1e-9, atol=1e-12)
    P, work = _doubles(np.zeros((8, 8))), _doubles(np.zeros(36 * 36))
    assert lib.usvc_lyapunov_terminal(_doubles(At), _doubles(Bt), K, _doubles(Qhat), _doubles(R),
                                      ctypes.c_double(1.01), P, work) == 0
    P_ref = lyapunov_terminal(At, Bt, K_ref, Qhat, R, 1.01)
    P_sci = sla.solve_discrete_lyapunov(1.01 * (At + Bt @ K_ref).T, Qhat + K_ref.T @ R @ K_ref)
    scale = 1e-10 * np.abs(P_ref).max()  # the couplings that vanish by symmetry are round-off in scipy's
    np.testing.assert_allclose(np.array(P[:]).reshape(8, 8), P_ref, rtol=1e-8, atol=scale)
    np.testing.assert_allclose(P_ref, P_sci, rtol=1e-8, atol=scale)
    lib.usvc_kappa_limit.restype = ctypes.c_double
    limit = lib.usvc_kappa_limit(_doubles(At), _doubles(Bt), K)
    assert limit == pytest.approx(kappa_limit(At, Bt, K_ref), rel=1e-12)
    beyond = 1.001 * limit  # eq. 21 has no positive-definite solution beyond the window
    assert lib.usvc_lyapunov_terminal(_doubles(At), _doubles(Bt), K, _doubles(Qhat), _doubles(R),
                                      ctypes.c_double(beyond), P, work) == -1


# -- waypoints: the spline against scipy -----------------------------------------------------------
def test_waypoint_spline_agrees_with_scipy_to_the_third_derivative(core, tmp_path):
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(2.0, 6.0, 25))
    x, y = 0.5 * t + rng.normal(0, 1.0, 25), 3.0 * np.sin(0.1 * t) + rng.normal(0, 0.5, 25)
    path = tmp_path / "route.csv"
    path.write_text("t, x ,y\n" + "\n".join(f"{float(a)!r},{float(b)!r}, {float(c)!r}" for a, b, c in zip(t, x, y)) + "\n\n")
    python = tr.waypoints_from_csv(path)
    spline = make_interp_spline(t, np.column_stack([x, y]), k=5)
    native = core.controller({**SINE, "trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0)
    samples = np.concatenate([np.linspace(t[0] - 1.0, t[-1] + 1.0, 400), t])
    c_eval = _spline_evaluator(core, path)
    for s in samples:
        ours, ref = c_eval(s), python.evaluate(s)
        scale = np.abs(np.array([spline(np.clip(s, t[0], t[-1]), nu=n) for n in range(4)])).max(axis=1, keepdims=True)
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9 * max(1.0, float(scale.max())))
    assert native.step(t[0], CHI0).qp_status == 0


def _spline_evaluator(core, path):
    class Spline(ctypes.Structure):
        _fields_ = [("n", ctypes.c_int), ("knots", ctypes.c_void_p), ("coef", ctypes.c_void_p * 4),
                    ("t_start", ctypes.c_double), ("t_end", ctypes.c_double)]

    spline, message = Spline(), ctypes.create_string_buffer(512)
    assert core.lib.usvc_spline_from_csv(ctypes.byref(spline), str(path).encode(), message, 512) == 0, message.value

    def evaluate(t):
        out = (ctypes.c_double * 8)()
        core.lib.usvc_spline_evaluate(ctypes.byref(spline), ctypes.c_double(t), out)
        return np.array(out[:]).reshape(4, 2)

    return evaluate


@pytest.mark.parametrize("text, message", [
    ("a,b,c\n1,2,3\n", "bad.csv: the first line is not the header: expected exactly t,x,y$"),  # not echoed
    ("t,x,y\n", "no waypoint rows after the header"),
    ("t,x,y\n0,0,0\n1,1\n", "bad.csv: data row 1 does not hold three numbers t,x,y$"),
    ("t,x,y\n" + "".join(f"{i},{i},0\n" for i in range(5)), "5 rows given, a quintic spline needs at least 6"),
    ("t,x,y\n" + "".join(f"{i % 4},{i},0\n" for i in range(8)), "row 4: t = 0 is not after row 3"),
    ("t,x,y\n" + "".join(f"{i},{'nan' if i == 2 else i},0\n" for i in range(8)), "row 2: .* is not finite"),
])
def test_bad_waypoint_file_is_refused_with_the_problem(core, tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(nc.CoreError, match=message):
        core.controller({**SINE, "trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0)


ROWS = "t,x,y\n" + "".join(f"{i},{i},0\n" for i in range(8))


@pytest.mark.parametrize("text, row", [
    (ROWS.replace("1,1,0", "1,0x3,0"), 1),  # Python's float() takes no hexadecimal
    (ROWS.replace("1,1,0", "1,1_0,0").replace("2,2,0", "2,2__0,0"), 2),  # but an underscore between digits
    (ROWS + "8,\0,0\n", 8),  # a NUL byte is data, not the end of the file
    (ROWS + "\0\n9,9,0\n", 8),
])
def test_a_field_pythons_float_refuses_is_refused_by_both_controllers(core, tmp_path, text, row):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    message = f"data row {row} does not hold three numbers t,x,y"
    with pytest.raises(nc.CoreError, match=message):
        core.controller({**SINE, "trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0)
    with pytest.raises(ValueError, match=message):
        tr.waypoints_from_csv(path)


def _waypoint_refusal(core, path) -> str:
    """The message with which the core refuses `path` as waypoint file ('' if it accepts it)."""
    try:
        core.controller({**SINE, "trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0).close()
        return ""
    except nc.CoreError as exc:
        return str(exc)


def test_a_fifo_or_a_device_as_waypoint_file_is_refused_without_reading_it(core, tmp_path):
    fifo = tmp_path / "route.csv"
    os.mkfifo(fifo)  # no writer: opening it for reading would block for ever
    for path in (fifo, "/dev/zero"):  # /dev/zero would be read until the memory runs out
        message = isolated(_waypoint_refusal, core, path, hang=60.0)
        assert f"trajectory_file = '{path}' is not a file (a folder?); give a CSV of t,x,y rows" in message


def test_a_waypoint_file_beyond_the_size_limit_is_refused_by_both_controllers(core, tmp_path):
    path = tmp_path / "huge.csv"
    with open(path, "wb") as f:  # sparse: no disk space
        f.write(b"t,x,y\n")
        f.truncate(tr.MAX_WAYPOINT_FILE_BYTES + 1)
    with pytest.raises(ValueError) as python:
        tr.waypoints_from_csv(path)
    with pytest.raises(nc.CoreError) as native:
        core.controller({**SINE, "trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0)
    assert str(native.value) == str(python.value)
    assert f"the file has {tr.MAX_WAYPOINT_FILE_BYTES + 1} bytes, beyond the limit" in str(native.value)


def test_a_day_of_10_hz_waypoints_is_fitted_and_interpolates_every_row(core, tmp_path):
    """10^6 rows: the knot search is a bisection (a linear scan made the fit quadratic: minutes here)."""
    n = 10 ** 6
    path = tmp_path / "day.csv"
    path.write_text("t,x,y\n" + "".join(f"{i // 10}.{i % 10},{i},{i * 7919 % 1000}\n" for i in range(n)))
    evaluate = _spline_evaluator(core, path)
    for i in np.random.default_rng(5).integers(1, n - 1, 500):
        np.testing.assert_allclose(evaluate(float(f"{i // 10}.{i % 10}"))[0], (i, i * 7919 % 1000), rtol=1e-9, atol=1e-9)


def test_waypoint_commands_match_the_python_controller(core, tmp_path):
    t = np.linspace(0.0, 40.0, 11)
    path = tmp_path / "route.csv"
    path.write_text("t,x,y\n" + "".join(f"{float(a)!r},{float(0.5 * a)!r},{float(3.0 + 2.0 * np.sin(0.1 * a))!r}\n" for a in t))
    recorded = record(tr.waypoints_from_csv(path), preset("proposed"), 20.0)
    native = core.controller({"trajectory_kind": "waypoints", "trajectory_file": str(path)}, CHI0)
    assert relative_error(replay(native, recorded), np.array([tau for *_, tau in recorded])) < RTOL
