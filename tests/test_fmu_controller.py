"""USVController.fmu under fmpy, alone and with USVPlant.fmu: parameters, equivalence with
the library, sampling, FMU state, bad input, QP failure, running without the source tree."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from controller import trajectory
from controller.tracking import ControllerConfig, TrackingController, preset
from fmus.build.python import ensure_built
from orchestrator.fmi import Instance

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
OUTPUTS = ["tau_u", "tau_r", *(f"{s}_ref" for s in STATE), "tau_du_hat", "tau_dv_hat", "tau_dr_hat"]
CASE1_DISTURBANCE = dict(dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
                         dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)


@pytest.fixture(scope="module")
def fmus():
    built = ensure_built(BUILD)
    return {name: (path, extract(str(path))) for name, path in built.items()}


def controller(fmus, name="controller"):
    path, unzipped = fmus["USVController"]
    return Instance(path, name, unzipped)


def plant(fmus, name="plant"):
    path, unzipped = fmus["USVPlant"]
    return Instance(path, name, unzipped)


def closed_loop(p, c, t0, steps, h, record=None):
    """Gauss-Seidel (controller, then plant) from t0; rows of controller outputs + plant state."""
    rows = []
    for k in range(steps):
        t = t0 + k * h
        c.set(**dict(zip(STATE, p.get(*STATE))))
        c.step(t, h)
        tau_u, tau_r = c.get("tau_u", "tau_r")
        p.set(tau_u=tau_u, tau_r=tau_r)
        p.step(t, h)
        rows.append(c.get(*OUTPUTS, "solver_status") + p.get(*STATE))
    return np.array(rows)


def test_best_method_runs_the_wave_model_and_reports_its_frequency(fmus):
    """method = best with a wrong frequency guess: the FMU = the library, wave_frequency_hat = its omega."""
    p, c = plant(fmus), controller(fmus)
    try:
        p.initialize(x0=-1.0, **CASE1_DISTURBANCE)
        c.initialize(method="best", wave_frequency=0.1)
        x0 = np.array(p.get(*STATE))
        rows, omegas = [], []
        for k in range(300):  # 30 s: the frequency lock runs from 27 s on (the transition hands over at 4.5 s)
            rows.append(closed_loop(p, c, k * 0.1, 1, 0.1)[0])
            omegas.append(c.get("wave_frequency_hat")[0])
    finally:
        p.close()
        c.close()
    rows = np.array(rows)
    direct = TrackingController(trajectory.line(0.6, 0.3, 4.0), preset("best", wave_frequency=0.1), x0, 0.0)
    states = np.vstack([x0, rows[:-1, -6:]])
    for k, measured in enumerate(states):
        out = direct.step(k * 0.1, measured)
        np.testing.assert_array_equal(rows[k, :2], out.tau)
        assert omegas[k] == out.wave_frequency
    assert omegas[0] == 0.1 and omegas[-1] != 0.1  # the lock has moved the guess


def test_fmpy_validate_reports_no_problem(fmus):
    assert validate_fmu(str(fmus["USVController"][0])) == []


def test_contract_and_every_tuning_value_are_parameters_with_library_defaults(fmus):
    c = controller(fmus)
    try:
        v = c.variables
        for name in STATE:
            assert v[name].causality == "input" and v[name].unit == {"psi": "rad", "r": "rad/s"}.get(
                name, "m" if name in "xy" else "m/s")
        for name in OUTPUTS + ["solver_status", "solve_time", "wave_frequency_hat"]:
            assert v[name].causality == "output" and v[name].description
        assert v["solver_status"].type == "Integer" and v["tau_r"].unit == "N.m"
        for name, items in (("method", ["proposed", "method_I", "method_II", "method_III", "best"]),
                            ("trajectory_kind", ["line", "sine", "waypoints"]),
                            ("reference_model", ["paper", "sway_consistent"]), ("disturbance_model", ["constant", "wave"])):
            assert v[name].type == "Enumeration" and v[name].start == "1"  # the first item
            assert [(i.name, int(i.value)) for i in v[name].declaredType.items] == [(n, k + 1) for k, n in enumerate(items)]
            assert v[f"{name}_name"].type == "String" and v[f"{name}_name"].start == ""
        for name in ["trajectory_speed", "trajectory_slope", "trajectory_offset", "trajectory_amplitude",
                     "trajectory_wavenumber", "trajectory_file", "sample_time"]:
            assert v[name].causality == "parameter", name
        defaults = ControllerConfig()
        for f in dataclasses.fields(ControllerConfig):
            value = getattr(defaults, f.name)
            unit = f.metadata["unit"]
            if f.name == "params":
                expected = {n.name: (getattr(value, n.name), n.metadata["unit"]) for n in dataclasses.fields(value)}
            elif isinstance(value, tuple):
                axes = {6: STATE, 3: ["u", "v", "r"], 2: ["u", "r"]}[len(value)]
                units = unit if isinstance(unit, tuple) else (unit,) * len(value)
                expected = {f"{f.name}_{a}": (x, u) for a, x, u in zip(axes, value, units)}
            else:
                expected = {f.name: (value, unit)}
            for name, (x, unit) in expected.items():
                var = v[name]
                assert var.causality == "parameter" and var.description, name
                start = var.start == "true" if var.type == "Boolean" else type(x)(var.start) \
                    if var.type != "Enumeration" else next(i.name for i in var.declaredType.items if i.value == var.start)
                assert start == x, (name, var.start, x)
                assert var.type != "Real" or var.unit == unit, (name, var.unit, unit)  # from the field's metadata
    finally:
        c.close()


def test_fmu_commands_equal_the_library_called_directly(fmus):
    """The controller FMU in closed loop with the plant FMU = TrackingController fed the same states."""
    p, c = plant(fmus), controller(fmus)
    try:
        p.initialize(x0=-1.0, **CASE1_DISTURBANCE)
        c.initialize()
        x0 = np.array(p.get(*STATE))
        rows = closed_loop(p, c, 0.0, 60, 0.1)
    finally:
        p.close()
        c.close()
    direct = TrackingController(trajectory.line(0.6, 0.3, 4.0), preset("proposed"), x0, 0.0)
    states = np.vstack([x0, rows[:-1, -6:]])
    for k, measured in enumerate(states):
        out = direct.step(k * 0.1, measured)
        np.testing.assert_array_equal(rows[k, :2], out.tau)
        np.testing.assert_array_equal(rows[k, 2:8], out.reference)
    assert np.hypot(rows[-1, -6] - rows[-1, 2], rows[-1, -5] - rows[-1, 3]) < np.hypot(-1.0, 4.0)


def test_command_is_held_between_samples_when_the_step_is_shorter(fmus):
    c = controller(fmus)
    try:
        c.initialize(sample_time=0.2, kappa=1.005)
        taus = []
        for k in range(8):
            c.set(x=-1.0 + 0.01 * k, u=0.05 * k)
            c.step(k * 0.05, 0.05)
            taus.append(c.get("tau_u", "tau_r"))
        taus = np.array(taus)
        for k in range(8):  # samples at 0, 0.2, 0.4 s = steps 0, 4
            np.testing.assert_array_equal(taus[k], taus[4 * (k // 4)])
        assert not np.array_equal(taus[0], taus[4])
    finally:
        c.close()


def test_step_longer_than_sample_time_is_an_error(fmus):
    c = controller(fmus)
    try:
        c.initialize()
        with pytest.raises(FMICallException):
            c.step(0.0, 0.5)
        assert any(s == "ERROR" and "sample_time" in m for s, m in c.messages)
    finally:
        c.close()


@pytest.mark.parametrize("serialize", [False, True])
def test_state_saved_at_20s_restores_identically(fmus, serialize):
    p, c = plant(fmus), controller(fmus)
    try:
        p.initialize(x0=-1.0, **CASE1_DISTURBANCE)
        c.initialize()
        h = 0.1
        closed_loop(p, c, 0.0, 200, h)
        states = [p.slave.getFMUstate(), c.slave.getFMUstate()]
        if serialize:
            blobs = [s.slave.serializeFMUstate(x) for s, x in zip((p, c), states)]
            for s, x in zip((p, c), states):
                s.slave.freeFMUstate(x)
            states = [s.slave.deSerializeFMUstate(b) for s, b in zip((p, c), blobs)]
        first = closed_loop(p, c, 20.0, 50, h)
        for s, x in zip((p, c), states):
            s.slave.setFMUstate(x)
        second = closed_loop(p, c, 20.0, 50, h)
        for s, x in zip((p, c), states):
            s.slave.freeFMUstate(x)
        np.testing.assert_array_equal(first, second)
        assert not np.allclose(first[0], first[-1])
    finally:
        p.close()
        c.close()


def test_two_vessels_in_one_process_run_independently(fmus):
    def solo(kind_params, name):
        p, c = plant(fmus, f"p_{name}"), controller(fmus, f"c_{name}")
        try:
            p.initialize(x0=-1.0)
            c.initialize(**kind_params)
            return closed_loop(p, c, 0.0, 30, 0.1)
        finally:
            p.close()
            c.close()

    line, sine = {}, {"trajectory_kind": "sine", "trajectory_speed": 0.5, "trajectory_offset": 2.0}
    solo_line, solo_sine = solo(line, "a"), solo(sine, "b")
    pa, ca, pb, cb = plant(fmus, "pa"), controller(fmus, "ca"), plant(fmus, "pb"), controller(fmus, "cb")
    try:
        for p, c, params in ((pa, ca, line), (pb, cb, sine)):
            p.initialize(x0=-1.0)
            c.initialize(**params)
        rows_a, rows_b = [], []
        for k in range(30):  # interleaved: one step of vessel a, one of vessel b
            rows_a.append(closed_loop(pa, ca, k * 0.1, 1, 0.1)[0])
            rows_b.append(closed_loop(pb, cb, k * 0.1, 1, 0.1)[0])
        np.testing.assert_array_equal(np.array(rows_a), solo_line)
        np.testing.assert_array_equal(np.array(rows_b), solo_sine)
        assert not np.allclose(solo_line[-1], solo_sine[-1])
    finally:
        for s in (pa, ca, pb, cb):
            s.close()


@pytest.mark.parametrize("value", [float("nan"), float("-inf")])
def test_nonfinite_input_fails_the_step_naming_variable_and_time(fmus, value):
    c = controller(fmus)
    try:
        c.initialize()
        c.step(0.0, 0.1)
        c.set(v=value)
        with pytest.raises(FMICallException):
            c.step(0.1, 0.1)
        assert any(s == "ERROR" and "input v" in m and "t = 0.1" in m for s, m in c.messages), c.messages
    finally:
        c.close()


@pytest.mark.parametrize("params, words", [
    ({"m11": -1.0}, ["m11", "> 0"]),
    ({"Nc": 12}, ["Nc = 12 > Np = 10"]),
    ({"k_r": -0.5}, ["k_r", "> 0"]),
    ({"trajectory_kind_name": "spiral"}, ["trajectory_kind_name = 'spiral'", "not an item", "line"]),
    ({"trajectory_kind": "waypoints", "trajectory_file": ""}, ["needs trajectory_file"]),
    ({"trajectory_kind": "waypoints", "trajectory_file": "no/such/file.csv"}, ["no/such/file.csv", "does not exist"]),
    ({"trajectory_kind": "waypoints", "trajectory_file": "."}, ["trajectory_file = '.'", "not a file"]),
    ({"method_name": "method_IV"}, ["method_IV", "proposed"]),
    ({"method": "best", "method_name": "method_I"}, ["method = 5 (best) and method_name = 'method_I' disagree"]),
    ({"kappa": 1.5}, ["kappa = 1.5", "smaller kappa"]),
    ({"Np": 10000, "Nc": 10}, ["Np = 10000", "an integer in [1, 200]"]),
    ({"measurement_delay": 1e9}, ["measurement_delay = 1e+09 s", "limit of 100 samples"]),
    ({"trajectory_speed": 1e6}, ["reference speed 1.04403e+06 m/s", "limit of 100 m/s"]),
    ({"R_u": 1e-300}, ["R = (1e-300, 1.0)", "limit of 1e+12"]),
])
def test_invalid_parameter_fails_initialisation_saying_which_and_why(fmus, params, words):
    c = controller(fmus, "bad")
    c.slave.setupExperiment(startTime=0.0)
    c.slave.enterInitializationMode()
    c.set(**params)
    c.slave.exitInitializationMode()  # pythonfmu 0.7 can answer only OK here without raising (fmus/runtime/guard.py)
    with pytest.raises(FMICallException, match="discard"):  # every doStep is refused, naming the reason
        c.step(0.0, 0.1)
    c.close()
    assert not c.slave.fatal
    errors = [m for s, m in c.messages if s == "ERROR"]
    assert any("fmi2ExitInitializationMode" in m and all(w in m for w in words) for m in errors), c.messages
    assert "fmi2DoStep" in errors[-1] and all(w in errors[-1] for w in words), c.messages
    ok = controller(fmus, "good")  # the host carries on
    try:
        ok.initialize()
        ok.step(0.0, 0.1)
        assert np.all(np.isfinite(ok.get("tau_u", "tau_r")))
    finally:
        ok.close()


def test_waypoint_file_drives_the_reference(fmus, tmp_path):
    csv = tmp_path / "wp.csv"
    t = np.arange(8) * 5.0
    csv.write_text("t,x,y\n" + "".join(f"{a},{0.5 * a},{0.1 * a}\n" for a in t))
    c = controller(fmus)
    try:
        c.initialize(trajectory_kind="waypoints", trajectory_file=str(csv), use_transition=False)
        c.step(0.0, 0.1)
        for k in range(1, 11):
            c.step(k * 0.1, 0.1)
        x_ref, y_ref = c.get("x_ref", "y_ref")
        np.testing.assert_allclose([x_ref, y_ref], [0.5, 0.1], atol=1e-6)
    finally:
        c.close()


def test_qp_failure_reports_status_logs_and_keeps_running(fmus):
    p, c = plant(fmus), controller(fmus)
    try:
        p.initialize(x0=-1.0)
        c.initialize(osqp_max_iter=1)
        rows = closed_loop(p, c, 0.0, 10, 0.1)
        status = rows[:, len(OUTPUTS)]
        assert np.any(status != 0) and np.all(np.isfinite(rows))
        assert any(s == "WARNING" and "QP at t = " in m and "fallback" in m for s, m in c.messages)
    finally:
        p.close()
        c.close()


def test_fmus_run_without_the_source_tree(fmus, tmp_path):
    """In another working directory, with the repository and its editable install off the
    import path, both FMUs run and load no module from the repository."""
    script = textwrap.dedent(f"""
        import importlib.util, sys
        repo = {str(REPO)!r}

        def in_source_tree(path):  # the virtual environment may live inside the repository
            return path.startswith(repo) and not path.startswith(sys.prefix)

        sys.path[:] = [p for p in sys.path if p and not in_source_tree(p)]
        sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
        sys.path_hooks[:] = [h for h in sys.path_hooks if "editable" not in getattr(h, "__module__", "")]
        sys.path_importer_cache.clear()
        assert importlib.util.find_spec("controller") is None and importlib.util.find_spec("fmus") is None
        from fmpy.fmi2 import FMU2Slave
        from fmpy import read_model_description, extract
        paths = {{"plant": {str(fmus["USVPlant"][0])!r}, "controller": {str(fmus["USVController"][0])!r}}}
        s = {{}}
        vr = {{}}
        for name, path in paths.items():
            md = read_model_description(path)
            vr[name] = {{v.name: v.valueReference for v in md.modelVariables}}
            s[name] = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                                modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
            s[name].instantiate()
            s[name].setupExperiment(startTime=0.0)
            s[name].enterInitializationMode()
            if name == "plant":
                s[name].setReal([vr[name]["x0"]], [-1.0])
            s[name].exitInitializationMode()
        state = ["x", "y", "psi", "u", "v", "r"]
        for k in range(20):
            y = s["plant"].getReal([vr["plant"][n] for n in state])
            s["controller"].setReal([vr["controller"][n] for n in state], y)
            s["controller"].doStep(k * 0.1, 0.1)
            tau = s["controller"].getReal([vr["controller"]["tau_u"], vr["controller"]["tau_r"]])
            s["plant"].setReal([vr["plant"]["tau_u"], vr["plant"]["tau_r"]], tau)
            s["plant"].doStep(k * 0.1, 0.1)
        leaked = [m for m, mod in list(sys.modules.items())
                  if in_source_tree(getattr(mod, "__file__", None) or "")]
        assert not leaked, leaked
        print("x", s["plant"].getReal([vr["plant"]["x"]])[0], "tau", tau[0])
        for x in s.values():
            x.terminate()
            x.freeInstance()
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    result = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.startswith("x ")
    x = float(result.stdout.split()[1])
    assert -1.0 < x < 2.0


def test_mistyped_access_is_refused_and_reported_by_the_next_step(fmus):
    c = controller(fmus, "mistyped")
    c.initialize()
    c.slave.setReal([c.vr("method_name")], [1.0])  # a String: refused, nothing changes
    assert c.get("method_name") == [""]
    assert c.slave.getReal([c.vr("method_name"), c.vr("tau_u")])[1] == 0.0  # the Real is answered
    errors = [m for s, m in c.messages if s == "ERROR"]
    assert any("fmi2SetReal of method_name" in m and "not a Real variable" in m for m in errors), c.messages
    assert any("fmi2GetReal of method_name" in m for m in errors), c.messages
    with pytest.raises(FMICallException, match="discard"):  # the first refusal, reported once
        c.step(0.0, 0.1)
    assert "refused once for 2 earlier refused call(s)" in c.messages[-1][1] and "fmi2SetReal" in c.messages[-1][1]
    c.step(0.0, 0.1)
    c.close()
    assert not c.slave.fatal
    ok = controller(fmus, "after")
    try:
        ok.initialize()
        ok.step(0.0, 0.1)
        assert ok.get("solver_status") == [0]
    finally:
        ok.close()


def test_an_enumeration_value_that_is_no_item_is_refused_when_set_naming_the_items(fmus):
    c = controller(fmus, "items")
    try:
        c.slave.setupExperiment(startTime=0.0)
        c.slave.enterInitializationMode()
        c.slave.setInteger([c.vr("method")], [6])
        assert c.get("method") == [1]  # refused: unchanged
        assert any("method = 6 refused: 6 is not an item of Method; use one of 1 (proposed), 2 (method_I), "
                   "3 (method_II), 4 (method_III), 5 (best)" in m for s, m in c.messages if s == "ERROR"), c.messages
        c.slave.setInteger([c.vr("method")], [5])
        assert c.get("method") == [5]
    finally:
        c.close()


def test_repeated_instantiation_in_one_process(fmus):
    """pythonfmu 0.7 releases a reference to the entry module's namespace per instantiation
    (fmus/build/python.py balances it); without the fix the second instantiation fails."""
    outputs = []
    for i in range(6):
        c = controller(fmus, f"again_{i}")
        try:
            c.initialize()
            c.set(x=-1.0)
            c.step(0.0, 0.1)
            outputs.append(c.get("tau_u", "tau_r"))
        finally:
            c.close()
    assert all(o == outputs[0] for o in outputs) and np.all(np.isfinite(outputs))
