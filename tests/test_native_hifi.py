"""The native USVPlantHiFi (CyberShip II; FMI 2.0 and 3.0, CS and ME) under fmpy: the contract's
interface, the equations against the independent numpy model of hifi_model (derivatives and
trajectories), the published model's steady behaviour, the actuators, the current, rejected
parameters, FMU states, and a run in the native host of test_native_host (no allocation,
valgrind). The generic FMI layer itself is tested with the native USVPlant (test_native_plant,
test_native_host)."""
from __future__ import annotations

import ctypes
import math
import subprocess
from pathlib import Path

import hifi_model
import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.validation import validate_fmu
from fmpy.fmi1 import FMICallException
from fmu_support import BUILD, CASE1_DISTURBANCE, errors
from scipy.optimize import brentq
from test_native_host import hosts  # noqa: F401 (the fixture: the native host, compiled)

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native_models.usvplanthifi import ACTUATORS, CURRENT, STATES, TABLE_1, VESSEL
from fmus.build.native import ensure_built, platform_directory
from orchestrator.fmi import CO_SIMULATION, MODEL_EXCHANGE, Instance

VERSIONS = (2, 3)
N = len(STATES)
CURRENT_60 = dict(current_speed=0.2, current_direction=math.radians(60.0))


@pytest.fixture(scope="module")
def fmus():
    built = ensure_built(BUILD / "native", ["USVPlantHiFi"])
    return {version: built["USVPlantHiFi", version] for version in VERSIONS}


def start(fmu, interface=CO_SIMULATION, **params) -> Instance:
    p = Instance(fmu, "hifi", interface=interface)
    p.initialize(**params)
    return p


def set_states(p: Instance, state) -> None:
    p.slave.setContinuousStates((ctypes.c_double * N)(*state), N)


def derivatives(p: Instance) -> np.ndarray:
    dx = (ctypes.c_double * N)()
    (p.slave.getDerivatives if not p.fmi3 else p.slave.getContinuousStateDerivatives)(dx, N)
    return np.array(list(dx))


def cs_run(fmu, commands, h, **params) -> np.ndarray:
    """States (len(commands) + 1, 8) of a CS run holding commands[k] over step k."""
    p = start(fmu, **params)
    try:
        out = [p.get(*STATES)]
        for k, (tau_u, tau_r) in enumerate(commands):
            p.set(tau_u=tau_u, tau_r=tau_r)
            p.step(k * h, h)
            out.append(p.get(*STATES))
        return np.array(out)
    finally:
        p.close()


# -- what the FMUs are -------------------------------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_validate_reports_no_problem(fmus, version):
    assert validate_fmu(str(fmus[version])) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_contract_variables_are_the_python_plants_and_the_vessel_has_its_own(fmus, version):
    md = read_model_description(str(fmus[version]))
    python = read_model_description(str(ensure_python_built(BUILD, ["USVPlant"])["USVPlant"]))
    native = {v.name: v for v in md.modelVariables}
    for pv in python.modelVariables:
        if pv.name in TABLE_1:  # Table 1's m11..d33: this vessel has its own parameters
            assert pv.name not in native
            continue
        nv = native.pop(pv.name)
        for field in ("causality", "variability", "unit"):
            assert getattr(nv, field) == getattr(pv, field), (pv.name, field)
        assert (nv.start is None) == (pv.start is None) and (pv.start is None or float(nv.start) == float(pv.start))
    for table in (VESSEL, ACTUATORS, CURRENT):
        for name, (value, unit, _) in table.items():
            v = native.pop(name)
            assert (v.causality, float(v.start), v.unit) == ("parameter", value, unit), name
            assert v.variability == ("tunable" if table is CURRENT else "fixed"), name
    for name in ("tau_u_act", "tau_r_act", "tau_cu", "tau_cv", "tau_cr"):
        assert native.pop(name).causality == "output"
    assert set(native) == {f"der({s})" for s in STATES} | ({"time"} if version == 3 else set())
    assert [u.variable.name for u in md.derivatives] == [f"der({s})" for s in STATES]
    assert md.coSimulation is not None and md.modelExchange is not None and md.numberOfEventIndicators == 0
    assert "Skjetne, Smogeli and Fossen 2004" in md.description


# -- the equations against the numpy model ---------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_derivatives_and_outputs_are_the_numpy_models(fmus, version):
    rng = np.random.default_rng(13)
    params = dict(**CASE1_DISTURBANCE, **CURRENT_60)
    p = start(fmus[version], MODEL_EXCHANGE, **params)
    reference = hifi_model.params(**params)
    try:
        for trial in range(20):
            # states with every sign of u, v, r; commands inside, beyond the saturation, rate-limited or not
            state = np.concatenate([rng.uniform(-5, 5, 2), rng.uniform(-4, 4, 1), rng.uniform(-1.5, 1.5, 3),
                                    rng.uniform(-40, 40, 2)])
            command = rng.uniform(-70, 70, 2)
            t = float(rng.uniform(0, 30))
            p.slave.setTime(t)
            set_states(p, state)
            p.set(tau_u=command[0], tau_r=command[1])
            expected = hifi_model.rhs(t, state, command, reference)
            np.testing.assert_allclose(derivatives(p), expected, rtol=1e-12, atol=1e-12, err_msg=str(trial))
            np.testing.assert_allclose(p.get("tau_cu", "tau_cv", "tau_cr"), hifi_model.current_force(state, reference),
                                       rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(p.get("tau_du", "tau_dv", "tau_dr"),
                                       hifi_model.additive_disturbance(t, reference), rtol=1e-14, atol=1e-14)
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_trajectory_is_the_numpy_models(fmus, version):
    h, n = 0.1, 60
    t = h * np.arange(n)
    commands = np.column_stack([30 * np.sin(0.7 * t) + 20, 8 * np.sign(np.sin(0.5 * t))])  # jumps: rate limit
    params = dict(x0=-1.0, psi0=0.3, u0=0.2, **CASE1_DISTURBANCE, **CURRENT_60)
    native = cs_run(fmus[version], commands, h, **params)
    reference = hifi_model.params(**{k: v for k, v in params.items() if not k.endswith("0")})
    state = np.array([-1.0, 0.0, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0])
    expected = [state]
    for k in range(n):
        state = hifi_model.step(k * h, state, commands[k], h, reference, rtol=1e-12, atol=1e-12)
        expected.append(state)
    # measured 1.8e-8: GBS at rtol = atol = 1e-9 across the kinks of |u_r|, |v_r|, |r| and the rate clamp
    assert np.abs(native - np.array(expected)).max() < 1e-7
    assert np.abs(native[:, 4]).max() > 0.1 and np.abs(native[:, 5]).max() > 1.0  # sway and yaw excited


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_under_fmpy_cvode_agrees_with_co_simulation(fmus, version):
    start_values = dict(tau_u=20.0, tau_r=2.0, **CASE1_DISTURBANCE, **CURRENT_60)
    runs = {kind: simulate_fmu(str(fmus[version]), fmi_type=kind, stop_time=5.0, output_interval=0.1,
                               relative_tolerance=1e-10, start_values=start_values)
            for kind in ("CoSimulation", "ModelExchange")}
    cs, me = (np.array([runs[k][s][-1] for s in STATES]) for k in ("CoSimulation", "ModelExchange"))
    assert np.abs(cs - me).max() < 1e-6


# -- the published model's behaviour ---------------------------------------------------------
@pytest.mark.parametrize("tau_u", [0.5, 2.0, 10.0])
def test_steady_surge_speed_solves_the_identified_surge_damping(fmus, tau_u):
    """Straight ahead, no current: X_u u + X_|u|u u|u| + X_uuu u^3 + tau_u = 0 (Skjetne et al.)."""
    X = {k: VESSEL[k][0] for k in ("X_u", "X_uu", "X_uuu")}
    u_ss = brentq(lambda u: X["X_u"] * u + X["X_uu"] * u * abs(u) + X["X_uuu"] * u**3 + tau_u, 0.0, 10.0)
    states = cs_run(fmus[2], [(tau_u, 0.0)] * 300, 1.0)  # the slowest (0.5 N) settles in ~30 s
    assert states[-1, 3] == pytest.approx(u_ss, rel=1e-7)
    assert states[-1, 4] == 0.0 and states[-1, 5] == 0.0 and states[-1, 6] == pytest.approx(tau_u, rel=1e-9)
    # measured: 0.5 N -> 0.30 m/s, 2 N -> 0.58 m/s, 10 N -> 1.09 m/s (the model ship's speed range)


def test_turning_circle_is_a_circle_of_radius_speed_over_yaw_rate(fmus):
    """Constant thrust and yaw moment: a steady turn, the ship crabbing out of it (v != 0)."""
    states = cs_run(fmus[2], [(2.0, 0.3)] * 600, 0.1)
    late = states[400:]  # after 40 s
    u, v, r = late[-1, 3:6]
    np.testing.assert_allclose(late[:, 3:6], np.tile([u, v, r], (len(late), 1)), atol=1e-7)  # steady
    radius = math.hypot(u, v) / r
    centre = late[:, :2] + radius * np.column_stack([-np.sin(late[:, 2] + np.arctan2(v, u)),
                                                     np.cos(late[:, 2] + np.arctan2(v, u))])
    assert np.ptp(centre, axis=0).max() < 1e-6  # every point is on one circle
    assert r > 0 and v < 0 and 0.5 < radius < 10.0  # turning left, sliding out (measured: 1.66 m, drift -51 deg)


@pytest.mark.parametrize("version", VERSIONS)
def test_without_thrust_the_vessel_drifts_with_the_current(fmus, version):
    states = cs_run(fmus[version], [(0.0, 0.0)] * 600, 1.0, psi0=0.4, **CURRENT_60)  # time constants ~40 s
    x, y, psi, u, v, r = states[-1, :6]
    ground = [u * math.cos(psi) - v * math.sin(psi), u * math.sin(psi) + v * math.cos(psi)]
    np.testing.assert_allclose(ground, 0.2 * np.array([math.cos(math.radians(60)), math.sin(math.radians(60))]),
                               atol=1e-6)
    assert states[0, 3] == 0.0 and abs(states[-1, 0]) > 5.0  # it started at rest and was carried off


def test_thrust_step_is_rate_limited_then_lags_and_saturates(fmus):
    """Command 100 N from idle: saturated at 48 N, ramp at 100 N/s while (48 - tau) / 0.2 s > 100 N/s,
    i.e. up to 28 N at 0.28 s, then 48 - 20 exp(-(t - 0.28) / 0.2)."""
    h = 0.02
    states = cs_run(fmus[2], [(100.0, -100.0)] * 75, h)
    t = h * np.arange(76)
    expected = np.where(t <= 0.28, 100.0 * t, 48.0 - 20.0 * np.exp(-(t - 0.28) / 0.2))
    np.testing.assert_allclose(states[:, 6], expected, atol=1e-7)
    np.testing.assert_allclose(states[:, 7], -expected, atol=1e-7)


# -- parameters and states -------------------------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name, value, reason", [
    ("m", 0.0, "must be > 0 (the mass)"),
    ("X_udot", 30.0, "m - X_udot must be > 0"),
    ("Y_vdot", 40.0, "sway-yaw block of M_RB + M_A"),
    ("tau_u_lag", 0.0, "must be > 0"),
    ("tau_r_rate_max", -1.0, "must be > 0"),
    ("current_speed", -0.1, "must be >= 0 (a speed)"),
])
def test_unusable_parameters_are_rejected_at_initialisation_with_the_reason(fmus, version, name, value, reason):
    p = Instance(fmus[version], "hifi")
    try:
        with pytest.raises(FMICallException):
            p.initialize(**{name: value})
        assert any(name in m and reason in m for m in errors(p)), p.messages
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_current_is_tunable_while_running_and_a_negative_speed_is_refused(fmus, version):
    p = start(fmus[version])
    try:
        p.step(0.0, 1.0)
        p.set(**CURRENT_60)
        p.step(1.0, 1.0)
        assert p.get("tau_cu")[0] != 0.0 and p.get("x")[0] > 0.0  # the current acts from t = 1 s
        with pytest.raises(FMICallException):
            p.set(current_speed=-1.0)
        assert any("current_speed" in m and ">= 0" in m for m in errors(p)), p.messages
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_restored_state_continues_exactly_with_the_actuator_states(fmus, version):
    p = start(fmus[version], **CASE1_DISTURBANCE, **CURRENT_60)
    try:
        p.set(tau_u=30.0, tau_r=5.0)
        p.step(0.0, 0.1)  # the actuators are mid-ramp
        saved = p.slave.getFMUState() if version == 2 else p.slave.getFMUState()
        p.step(0.1, 0.5)
        after = p.get(*STATES)
        p.slave.setFMUState(saved)
        assert p.get("tau_u_act")[0] == pytest.approx(10.0, rel=1e-9)  # 100 N/s for 0.1 s
        p.step(0.1, 0.5)
        assert p.get(*STATES) == after
    finally:
        p.close()


# -- in a native host (tests/native_host/host.c: dlopen, no Python) ------------------------------
@pytest.fixture(scope="module")
def hifi_libraries(fmus) -> dict[int, tuple[str, str, dict]]:
    """{FMI version: (shared library, token, {variable: value reference})}, for host_command."""
    out = {}
    for version, fmu in fmus.items():
        md = read_model_description(str(fmu))
        [library] = Path(extract(str(fmu))).glob(f"binaries/{platform_directory(version)}/USVPlantHiFi.so")
        out[version] = (str(library), md.guid, {v.name: v.valueReference for v in md.modelVariables})
    return out


def hifi_host_command(host, library, version, mode, h, T) -> list[str]:
    path, token, vr = library
    params = dict(x0=-1.0, **CASE1_DISTURBANCE, **CURRENT_60)
    return [str(host), str(version), mode, path, token, repr(h), repr(T), ",".join(str(vr[s]) for s in STATES),
            f"{vr['tau_u']},{vr['tau_r']}", "20.0,2.0", *(f"{vr[name]}={value!r}" for name, value in params.items())]


@pytest.mark.parametrize("version, mode", [(2, "cs"), (3, "me")])
def test_in_a_native_host_it_runs_without_allocating_and_agrees_with_the_numpy_model(hosts, hifi_libraries,
                                                                                   version, mode):
    result = subprocess.run(hifi_host_command(hosts["counting"], hifi_libraries[version], version, mode,
                                              0.1 if mode == "cs" else 0.002, 5.0), capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    out = result.stdout.splitlines()
    reference = hifi_model.params(**CASE1_DISTURBANCE, **CURRENT_60)
    state = np.array([-1.0, 0, 0, 0, 0, 0, 0, 0])
    for k in range(50):
        state = hifi_model.step(0.1 * k, state, (20.0, 2.0), 0.1, reference, rtol=1e-12, atol=1e-12)
    got = np.array([float(x) for x in out[0].split()])
    assert np.abs(got - state).max() < (1e-7 if mode == "cs" else 1e-5)  # CS: GBS at 1e-9 (measured 1.6e-8); ME: RK4
    assert out[1:] == ["allocations 0", "errors 0"]


@pytest.mark.needs("valgrind")
@pytest.mark.parametrize("version, mode", [(2, "state"), (3, "me")])
def test_valgrind_finds_no_invalid_access_and_no_leak(hosts, hifi_libraries, version, mode):
    command = ["valgrind", "--quiet", "--error-exitcode=99", "--leak-check=full", "--show-leak-kinds=definite,indirect",
               "--errors-for-leak-kinds=definite,indirect",
               *hifi_host_command(hosts["plain"], hifi_libraries[version], version, mode, 0.1, 1.0)]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Invalid" not in result.stderr and "definitely lost" not in result.stderr
