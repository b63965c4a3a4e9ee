"""What FMI 2.0 forbids, both FMUs refuse (fmus/runtime/guard.py): an Error log naming the call, the
variable and the rule, nothing changed, and the refusal reported by the next doStep as
fmi2Discard (pythonfmu 0.7 answers every other call without an exception with fmi2OK)."""
from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException

from fmus.runtime import fmu_state
from fmus.build.python import ensure_built
from orchestrator.fmi import Instance

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
NAN, INF = float("nan"), float("inf")


@pytest.fixture(scope="module")
def fmus():
    built = ensure_built(BUILD)
    return {name: (path, extract(str(path))) for name, path in built.items()}


def make(fmus, kind, name="fmu"):
    return Instance(fmus[kind][0], name, fmus[kind][1])


def last_error(inst) -> str:
    errors = [m for s, m in inst.messages if s == "ERROR"]
    assert errors, inst.messages
    return errors[-1]


def refused_step(inst, t, h, *words):
    """doStep(t, h) answers Discard and logs an error holding every word."""
    with pytest.raises(FMICallException, match="discard"):
        inst.step(t, h)
    message = last_error(inst)
    assert "fmi2DoStep" in message and all(w in message for w in words), message
    return message


def run_plant(fmus, steps, change=None, **parameters):
    p = make(fmus, "USVPlant")
    try:
        p.initialize(x0=-1.0, **parameters)
        p.set(tau_u=20.0, tau_r=1.0)
        for k in range(steps):
            if k == 2 and change:
                change(p)
            try:
                p.step(k * 0.1, 0.1)
            except FMICallException:
                p.step(k * 0.1, 0.1)  # the refusal is reported once; the step then runs
        return p.get(*STATE), p.messages
    finally:
        p.close()


@pytest.mark.parametrize("name, value", [("m11", 50.0), ("x0", 7.0), ("d33", 0.0)])
def test_plant_fixed_parameter_set_during_the_run_is_refused_and_changes_nothing(fmus, name, value):
    clean, _ = run_plant(fmus, 6)
    changed, messages = run_plant(fmus, 6, lambda p: p.set(**{name: value}))
    assert changed == clean
    errors = [m for s, m in messages if s == "ERROR"]
    assert any(f"fmi2SetReal of {name}" in m and "fixed parameter" in m and "fmi2ExitInitializationMode" in m
               and "the value stays" in m for m in errors), messages
    assert any("fmi2DoStep at t = 0.2 s refused once" in m for m in errors), messages


@pytest.mark.parametrize("name, value, kind", [("Np", 20, "Integer"), ("method", "method_I", "Integer"),
                                               ("use_observer", False, "Boolean"), ("m11", 40.0, "Real"),
                                               ("trajectory_speed", 2.0, "Real")])
def test_controller_parameters_are_fixed_after_initialisation(fmus, name, value, kind):
    c = make(fmus, "USVController")
    try:
        c.initialize()
        before = c.get(name)
        c.step(0.0, 0.1)
        c.set(**{name: value})
        message = last_error(c)
        assert f"fmi2Set{kind} of {name}" in message and "fixed parameter" in message, message
        assert c.get(name) == before
        refused_step(c, 0.1, 0.1, "refused once", name)
        c.step(0.1, 0.1)
    finally:
        c.close()


def test_a_tunable_parameter_changes_during_the_run_but_only_to_a_usable_value(fmus):
    p = make(fmus, "USVPlant")
    try:
        p.initialize()
        p.step(0.0, 0.1)
        p.set(dist_v_bias=2.0, tau_u_max=0.0)  # tunable: accepted (0 = actuator lost)
        assert p.get("tau_dv", "tau_u_max") == [2.0, 0.0]
        for name, value, words in (("dist_v_amp", NAN, "is not finite"), ("tau_r_max", -1.0, "must be >= 0")):
            p.set(**{name: value})
            assert f"fmi2SetReal of {name}" in last_error(p) and words in last_error(p)
            refused_step(p, 0.1, 0.1, "refused once")
        assert p.get("dist_v_amp", "tau_r_max") == [0.0, 48.0]
        p.step(0.1, 0.1)
    finally:
        p.close()


@pytest.mark.parametrize("kind, output", [("USVPlant", "x"), ("USVController", "tau_u")])
def test_an_output_is_never_set(fmus, kind, output):
    inst = make(fmus, kind)
    try:
        inst.initialize()
        inst.set(**{output: 5.0})
        assert f"fmi2SetReal of {output}" in last_error(inst) and "an output is set by the FMU only" in last_error(inst)
        assert inst.get(output) == [0.0]
    finally:
        inst.close()


@pytest.mark.parametrize("kind", ["USVPlant", "USVController"])
def test_calls_out_of_the_fmi_order_are_refused(fmus, kind):
    inst = make(fmus, kind)
    inst.slave.check_calls = False  # the FMU's own checks, not the host's
    try:
        refused_step(inst, 0.0, 0.1, "follows fmi2ExitInitializationMode", "instantiated")
        inst.slave.enterInitializationMode()
        assert "call fmi2SetupExperiment first" in last_error(inst)
        inst.slave.exitInitializationMode()
        assert "fmi2ExitInitializationMode refused" in last_error(inst)
        inst.slave.setupExperiment(startTime=0.0)
        inst.slave.enterInitializationMode()
        refused_step(inst, 0.0, 0.1, "in initialisation mode")
        inst.slave.setupExperiment(startTime=1.0)
        assert "fmi2SetupExperiment refused" in last_error(inst)
        inst.slave.exitInitializationMode()
        refused_step(inst, 0.0, 0.1, "refused once for 3 earlier refused call(s)", "fmi2EnterInitializationMode")
        inst.step(0.0, 0.1)  # the start time stayed 0
        inst.slave.terminate()
        refused_step(inst, 0.1, 0.1, "terminated")
    finally:
        inst.slave.freeInstance()
    assert not inst.slave.fatal


@pytest.mark.parametrize("kind", ["USVPlant", "USVController"])
@pytest.mark.parametrize("t, h, words", [
    (0.1, NAN, ["communicationStepSize = nan", "finite"]),
    (0.1, 0.0, ["communicationStepSize = 0.0", "> 0"]),
    (0.1, -0.1, ["communicationStepSize = -0.1", "> 0"]),
    (NAN, 0.1, ["currentCommunicationPoint = nan", "finite"]),
    (0.0, 0.1, ["currentCommunicationPoint = 0 s", "last step ended at 0.1 s", "t = t_prev + h_prev"]),
    (0.3, 0.1, ["currentCommunicationPoint = 0.3 s", "last step ended at 0.1 s"]),
])
def test_a_step_that_does_not_continue_time_is_refused_and_changes_nothing(fmus, kind, t, h, words):
    inst = make(fmus, kind)
    names = STATE if kind == "USVPlant" else ["tau_u", "tau_r", "x_ref", "tau_du_hat"]
    try:
        inst.initialize(**({"x0": -1.0} if kind == "USVPlant" else {}))
        inst.set(**({"tau_u": 10.0} if kind == "USVPlant" else {"x": -1.0}))
        inst.step(0.0, 0.1)
        before = inst.get(*names)
        refused_step(inst, t, h, *words)
        assert inst.get(*names) == before
        inst.step(0.1, 0.1)  # the next step from where time stands runs (nothing was left to report)
        assert all(math.isfinite(v) for v in inst.get(*names))
    finally:
        inst.close()


@pytest.mark.parametrize("value", [1e308, -1e10, INF, NAN])
def test_controller_input_no_vessel_can_have_is_refused_and_the_command_stays(fmus, value):
    c = make(fmus, "USVController")
    try:
        c.initialize()
        c.set(x=-1.0)
        c.step(0.0, 0.1)
        command = c.get("tau_u", "tau_r")
        c.set(u=value)
        message = refused_step(c, 0.1, 0.1, "input u", "t = 0.1")
        assert ("<= 1e+09" in message) if math.isfinite(value) else ("not finite" in message)
        assert c.get("tau_u", "tau_r") == command and np.all(np.isfinite(command))
        c.set(u=0.0)
        c.step(0.1, 0.1)
        assert np.all(np.isfinite(c.get("tau_u", "tau_r")))
    finally:
        c.close()


def test_a_controller_state_that_makes_the_command_nan_never_reaches_the_output(fmus):
    """A state with a NaN observer state (valid in form, so restored) makes the next sample
    non-finite: the step is refused, tau_u keeps its value, and the instance stays failed."""
    c = make(fmus, "USVController")
    try:
        c.initialize()
        c.set(x=-1.0)
        c.step(0.0, 0.1)
        command = c.get("tau_u", "tau_r")
        state = c.slave.getFMUstate()
        blob = c.slave.serializeFMUstate(state)
        c.slave.freeFMUstate(state)
        guid = read_model_description(str(fmus["USVController"][0])).guid
        tree = json.loads(fmu_state.unpack(blob, guid, "USVController"))
        nan_bytes = base64.b64encode(np.full(3, np.nan).tobytes()).decode()
        tree["controller"]["observer"]["z"]["$ndarray"]["data"] = nan_bytes
        poisoned = c.slave.deSerializeFMUstate(fmu_state.pack(guid, "USVController", json.dumps(tree).encode()))
        c.slave.setFMUstate(poisoned)
        c.slave.freeFMUstate(poisoned)
        refused_step(c, 0.1, 0.1, "non-finite outputs", "restore an earlier FMU state")
        assert c.get("tau_u", "tau_r") == command
        refused_step(c, 0.1, 0.1, "non-finite outputs")
    finally:
        c.close()


def test_no_exception_leaves_any_callback():
    """In-process, every callback pythonfmu calls, given nonsense or raising inside, returns
    (pythonfmu 0.7 answers an escaping exception with fmi2Fatal and releases the instance twice)."""
    from fmus.runtime.plant_fmu import USVPlant

    def raising(exc):
        def hook(*args):
            raise exc
        return hook

    plant = USVPlant(instance_name="p")
    calls = [("setup_experiment", (float("nan"),)), ("setup_experiment", (0.0,)), ("enter_initialization_mode", ()),
             ("set_real", ([10 ** 6, -1], [1.0, 2.0])), ("set_string", ([0], ["x"])), ("set_integer", ([0], [1])),
             ("set_boolean", ([0], [True])), ("get_real", ([10 ** 6],)), ("get_string", ([0],)),
             ("get_integer", ([0, 1],)), ("get_boolean", ([0],)), ("_set_fmu_state", ("not a state",)),
             ("_set_fmu_state", (None,)), ("exit_initialization_mode", ()), ("do_step", (float("inf"), -1.0)),
             ("_get_fmu_state", ()), ("terminate", ())]
    for name, args in calls:
        getattr(plant, name)(*args)
    assert plant.get_integer([0, 1]) == [0, 0] and len(plant.get_real([10 ** 6, 0, 10 ** 7])) == 3
    assert type(plant)._fmu_state_to_bytes(object()) == b""
    assert "not one of this FMU" in type(plant)._fmu_state_from_bytes(b"\x00" * 40).problem

    plant = USVPlant(instance_name="q")
    plant.setup_experiment(0.0)
    plant.enter_initialization_mode()
    plant.exit_initialization_mode()
    for exc in (KeyboardInterrupt(), MemoryError(), RuntimeError("boom"), SystemExit(3)):
        plant._on_step = raising(exc)
        assert plant.do_step(0.0, 0.1) is False
        assert type(exc).__name__ in plant.log_queue[-1].msg
    plant._snapshot = raising(KeyboardInterrupt())
    assert plant._get_fmu_state() is None
    plant._on_set = raising(ValueError("no"))
    plant.set_real([next(vr for vr, v in plant.vars.items() if v.name == "dist_v_bias")], [2.0])
    assert "ValueError('no')" in plant.log_queue[-1].msg
