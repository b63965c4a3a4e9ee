"""USVPlant.fmu under fmpy: contract, accuracy against solve_ivp, saturation, state, bad input."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from fmu_support import BUILD, CASE1_DISTURBANCE, STATE, run_plant
from fmus.build import parameter_tables
from fmus.build.python import ensure_built
from fmus.models import usv_plant
from orchestrator.fmi import Instance


@pytest.fixture(scope="module")
def plant_fmu():
    return ensure_built(BUILD, ["USVPlant"])["USVPlant"]


@pytest.fixture(scope="module")
def unzipped(plant_fmu):
    return extract(str(plant_fmu))


def reference_rhs(t, chi, tau, m=(25.8, 33.8, 2.76), d=(12.0, 17.0, 0.5), dist=CASE1_DISTURBANCE):
    """Eq. 1 in matrix form, written independently of the FMU's code."""
    _, _, psi, u, v, r = chi
    J = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    M = np.diag(m)
    C = np.array([[0, 0, -m[1] * v], [0, 0, m[0] * u], [m[1] * v, -m[0] * u, 0]])
    D = np.diag(d)
    tau_d = np.array([dist[f"dist_{a}_bias"] + dist[f"dist_{a}_amp"] * np.sin(dist[f"dist_{a}_omega"] * t)
                      for a in "uvr"])
    nu = np.array([u, v, r])
    nu_dot = np.linalg.solve(M, np.array([tau[0], 0.0, tau[1]]) + tau_d - C @ nu - D @ nu)
    return np.concatenate([J @ nu, nu_dot])


def test_fmpy_validate_reports_no_problem(plant_fmu):
    assert validate_fmu(str(plant_fmu)) == []


def test_every_contract_variable_has_causality_unit_and_description(plant_fmu, unzipped):
    md = Instance(plant_fmu, "probe", unzipped)
    try:
        v = md.variables
        expected_units = {"tau_u": "N", "tau_r": "N.m", "x": "m", "psi": "rad", "u": "m/s", "r": "rad/s",
                          "tau_dv": "N", "tau_dr": "N.m", "m33": "kg.m2", "d11": "kg/s", "d33": "kg.m2/s",
                          "dist_r_omega": "rad/s", "tau_r_max": "N.m"}
        for name, unit in expected_units.items():
            assert v[name].unit == unit, name
        assert {u.name for u in md.md.unitDefinitions} >= set(expected_units.values())
        for name in ["tau_u", "tau_r"]:
            assert v[name].causality == "input" and v[name].start is not None
        for name in STATE + ["tau_du", "tau_dv", "tau_dr"]:
            assert v[name].causality == "output" and v[name].initial == "calculated"
        params = ["m11", "m22", "m33", "d11", "d22", "d33", *(f"{s}0" for s in STATE), "tau_u_max", "tau_r_max",
                  *(f"dist_{a}_{k}" for a in "uvr" for k in ("bias", "amp", "omega"))]
        for name in params:
            assert v[name].causality == "parameter" and v[name].start is not None, name
        assert all(var.description for var in md.md.modelVariables)
        assert float(v["m11"].start) == 25.8 and float(v["d22"].start) == 17.0
    finally:
        md.close()


# 0.25 s is cut into 3 substeps of 1/12 s, 1 s into 10 (the integrator's longest substep is 0.1 s)
@pytest.mark.parametrize("h", [0.01, 0.1, 0.25, 0.5, 1.0])
def test_state_after_10s_matches_solve_ivp_for_any_step(plant_fmu, h):
    x0 = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    got = run_plant(plant_fmu, h, 10.0, x0=-1.0, **CASE1_DISTURBANCE)
    ref = solve_ivp(reference_rhs, (0.0, 10.0), x0, args=((10.0, 1.0),), method="DOP853", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(got - ref.y[:, -1])) < 1e-6


def test_a_step_one_rounding_error_longer_than_0_1_s_is_still_one_substep(plant_fmu, unzipped):
    # a host deriving h from times in s passes 0.4 - 0.3 = 0.10000000000000003 (libcosim does)
    times = [k / 10 for k in range(31)]
    assert max(b - a for a, b in zip(times, times[1:])) > 0.1
    p = Instance(plant_fmu, "plant", unzipped)
    try:
        p.initialize(x0=-1.0, **CASE1_DISTURBANCE)
        p.set(tau_u=10.0, tau_r=1.0)
        for a, b in zip(times, times[1:]):
            p.step(a, b - a)
        got = np.array(p.get(*STATE))
    finally:
        p.close()
    exact_steps = run_plant(plant_fmu, 0.1, 3.0, x0=-1.0, **CASE1_DISTURBANCE)
    np.testing.assert_allclose(got, exact_steps, rtol=0, atol=1e-13)


def test_fast_yaw_time_constant_halves_the_substep_and_keeps_the_accuracy(plant_fmu):
    # m33 / d33 = 2 ms: a 0.1 s extrapolation does not converge, the substep is halved until it does
    x0 = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    got = run_plant(plant_fmu, 0.1, 2.0, x0=-1.0, m33=0.01, d33=5.0, **CASE1_DISTURBANCE)
    ref = solve_ivp(reference_rhs, (0.0, 2.0), x0, args=((10.0, 1.0), (25.8, 33.8, 0.01), (12.0, 17.0, 5.0)),
                    method="DOP853", rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(got - ref.y[:, -1])) < 1e-6


def test_stiff_model_fails_the_step_with_a_clear_error(plant_fmu, unzipped):
    p = Instance(plant_fmu, "stiff", unzipped)
    try:
        p.initialize(m33=1e-6)  # yaw time constant m33 / d33 = 2 us: beyond the explicit integrator
        p.set(tau_u=10.0, tau_r=1.0)
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        errors = [m for s, m in p.messages if s == "ERROR"]
        assert any("did not converge" in m and "t = 0 s" in m and "m11..m33" in m for m in errors), p.messages
    finally:
        p.close()


def test_plant_module_loads_neither_scipy_nor_numpy():
    # scipy.integrate would load scipy.optimize and scipy.fft (and _uarray) into every native host
    code = "import sys, fmus.runtime.plant_fmu; print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'numpy'}))"
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_inputs_saturate_at_tau_max(plant_fmu):
    limited = run_plant(plant_fmu, 0.1, 3.0, tau=(48.0, -48.0))
    commanded = run_plant(plant_fmu, 0.1, 3.0, tau=(500.0, -90.0))
    lower_limit = run_plant(plant_fmu, 0.1, 3.0, tau=(20.0, -10.0), tau_u_max=20.0, tau_r_max=10.0)
    over_lower = run_plant(plant_fmu, 0.1, 3.0, tau=(48.0, -48.0), tau_u_max=20.0, tau_r_max=10.0)
    np.testing.assert_array_equal(commanded, limited)
    np.testing.assert_array_equal(over_lower, lower_limit)
    assert not np.allclose(limited, lower_limit)


def test_disturbance_output_is_ground_truth_now(plant_fmu, unzipped):
    p = Instance(plant_fmu, "plant", unzipped)
    try:
        p.initialize(**CASE1_DISTURBANCE)
        for k in range(7):
            p.step(k * 0.5, 0.5)
        t = 3.5
        np.testing.assert_allclose(p.get("tau_du", "tau_dv", "tau_dr"),
                                   [5 + 5 * np.sin(0.2 * t), 1 + np.sin(0.2 * t), 5 + 5 * np.sin(0.2 * t)], rtol=1e-12)
    finally:
        p.close()


def test_two_instances_are_independent_and_instantiation_repeats(plant_fmu, unzipped):
    solo_a = run_plant(plant_fmu, 0.1, 2.0, tau=(10.0, 1.0))
    solo_b = run_plant(plant_fmu, 0.1, 2.0, tau=(-5.0, 2.0), m11=40.0)
    a, b = Instance(plant_fmu, "vessel_a", unzipped), Instance(plant_fmu, "vessel_b", unzipped)
    try:
        a.initialize()
        b.initialize(m11=40.0)
        a.set(tau_u=10.0, tau_r=1.0)
        b.set(tau_u=-5.0, tau_r=2.0)
        for k in range(20):
            a.step(k * 0.1, 0.1)
            b.step(k * 0.1, 0.1)
        np.testing.assert_array_equal(a.get(*STATE), solo_a)
        np.testing.assert_array_equal(b.get(*STATE), solo_b)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("serialize", [False, True])
def test_state_saved_at_20s_restores_identically(plant_fmu, unzipped, serialize):
    p = Instance(plant_fmu, "plant", unzipped)
    try:
        p.initialize(x0=-1.0, **CASE1_DISTURBANCE)
        h = 0.5
        for k in range(40):
            p.set(tau_u=5.0 + np.sin(k * h), tau_r=np.cos(k * h))
            p.step(k * h, h)
        state = p.slave.getFMUstate()
        if serialize:
            blob = p.slave.serializeFMUstate(state)
            p.slave.freeFMUstate(state)
            state = p.slave.deSerializeFMUstate(blob)

        def run_on():
            out = []
            for k in range(40, 60):
                p.set(tau_u=5.0 + np.sin(k * h), tau_r=np.cos(k * h))
                p.step(k * h, h)
                out.append(p.get(*STATE, "tau_du", "tau_dr"))
            return np.array(out)

        first = run_on()
        p.slave.setFMUstate(state)
        second = run_on()
        p.slave.freeFMUstate(state)
        np.testing.assert_array_equal(first, second)
        assert not np.allclose(first[0], first[-1])
    finally:
        p.close()


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_nonfinite_input_fails_the_step_naming_variable_and_time(plant_fmu, unzipped, value):
    p = Instance(plant_fmu, "plant", unzipped)
    try:
        p.initialize()
        p.step(0.0, 0.1)
        p.set(tau_r=value)
        with pytest.raises(FMICallException):
            p.step(0.1, 0.1)
        errors = [m for s, m in p.messages if s == "ERROR"]
        assert any("tau_r" in m and "t = 0.1" in m for m in errors), p.messages
    finally:
        p.close()


@pytest.mark.parametrize("param, value, why", [("m22", -3.0, "must be > 0"), ("d11", -1.0, "must be >= 0"),
                                                ("tau_u_max", 0.0, "must be > 0")])
def test_invalid_parameter_fails_initialisation_and_host_survives(plant_fmu, unzipped, param, value, why):
    p = Instance(plant_fmu, "bad", unzipped)
    p.slave.setupExperiment(startTime=0.0)
    p.slave.enterInitializationMode()
    p.set(**{param: value})
    p.slave.exitInitializationMode()  # pythonfmu 0.7 can answer only OK here without raising (fmus/runtime/guard.py)
    assert any(s == "ERROR" and "fmi2ExitInitializationMode" in m and param in m and why in m for s, m in p.messages)
    for t in (0.0, 0.0):  # every doStep is refused (Discard), naming the reason
        with pytest.raises(FMICallException, match="discard"):
            p.step(t, 0.1)
        assert "fmi2DoStep" in p.messages[-1][1] and param in p.messages[-1][1] and why in p.messages[-1][1]
    p.close()
    assert not p.slave.fatal
    # the process is intact: a fresh instance runs normally
    assert np.all(np.isfinite(run_plant(plant_fmu, 0.1, 1.0)))


def test_a_value_that_is_not_finite_is_refused_when_set_as_the_native_plant_does(plant_fmu, unzipped):
    p = Instance(plant_fmu, "nan", unzipped)
    p.slave.setupExperiment(startTime=0.0)
    p.slave.enterInitializationMode()
    p.set(dist_v_amp=float("nan"))  # refused with an error logged (pythonfmu 0.7 answers such a set OK)
    assert p.messages[-1][0] == "ERROR" and "parameter dist_v_amp = nan is not finite" in p.messages[-1][1]
    assert p.get("dist_v_amp") == [0.0]
    p.slave.exitInitializationMode()
    assert not any("fmi2ExitInitializationMode" in m for _, m in p.messages)  # the kept value initialises
    p.close()


def test_outputs_follow_the_initial_state_parameters_during_initialisation(plant_fmu, unzipped):
    p = Instance(plant_fmu, "plant", unzipped)
    try:
        p.slave.setupExperiment(startTime=2.0)
        p.slave.enterInitializationMode()
        p.set(x0=-1.0, psi0=0.3, r0=0.1, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2)
        assert p.get("x", "psi", "r", "tau_du") == [-1.0, 0.3, 0.1, 5.0 + 5.0 * np.sin(0.4)]
        p.slave.exitInitializationMode()
        p.set(x0=7.0)  # after initialisation a parameter no longer moves the state
        assert p.get("x") == [-1.0]
    finally:
        p.close()


def test_disturbance_and_saturation_are_tunable_during_the_run(plant_fmu, unzipped):
    """A current that grows and a thruster that loses half its force, set mid-run (FMI tunable)."""
    md = {v.name: v for v in read_model_description(str(plant_fmu)).modelVariables}
    tunable = {n for n, v in md.items() if v.causality == "parameter" and v.variability == "tunable"}
    assert tunable == {f"dist_{a}_{k}" for a in "uvr" for k in ("bias", "amp", "omega")} | {"tau_u_max", "tau_r_max"}

    def run(change: dict):
        p = Instance(plant_fmu, "plant", unzipped)
        try:
            p.initialize()
            p.set(tau_u=40.0, tau_r=0.0)
            for k in range(10):
                p.step(k * 0.1, 0.1)
            p.set(**change)
            if "dist_v_bias" in change:
                assert p.get("tau_dv") == [change["dist_v_bias"]]  # the disturbance acting now follows at once
            for k in range(10, 60):
                p.step(k * 0.1, 0.1)
            return p.get("u", "v")
        finally:
            p.close()

    u0, v0 = run({})
    u1, v1 = run({"dist_v_bias": 3.0, "tau_u_max": 20.0})
    assert v0 == 0.0 and v1 > 0.05  # pushed sideways by the new current
    assert u1 < u0 - 0.5  # half the thrust from t = 1 s


def test_the_docs_table_of_the_plant_parameters_is_the_declarations():
    page = (Path(__file__).resolve().parents[1] / "docs" / "other_tools.md").read_text()
    assert parameter_tables.stale() == [], "run python -m fmus.build.parameter_tables"
    table = page.split("<!-- generated: usv_plant_parameters -->")[1].split("<!-- end: usv_plant_parameters -->")[0]
    rows = [line for line in table.splitlines() if line.startswith("| `")]  # the controller's table has m11 too
    declared = [v for v in usv_plant.VARIABLES if v.causality == "parameter"]
    for var in declared:  # one row a parameter, with its unit, default and range
        [row] = [r for r in rows if r.startswith(f"| `{var.name}` |")]
        assert f"| {var.unit} | {var.start:g} |" in row and all(f"{l.op} {l.bound:g}" in row for l in var.limits)
    with pytest.raises(ValueError, match="no <!-- generated: usv_plant_parameters -->"):
        parameter_tables.render("usv_plant_parameters", page.replace("<!-- end: usv_plant_parameters -->", ""))
