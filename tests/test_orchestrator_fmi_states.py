"""orchestrator.fmi.Instance tracks the FMI state machine (FMI 2.0 sec. 4.2.4, FMI 3.0 sec. 4.2):
`close` terminates only where FMI allows it and always frees; a call in a state where FMI
forbids it is an FMIStateError naming the call and the state, and never reaches the FMU.
Checked on the native USVPlant (FMI 2.0 and 3.0, co-simulation and model exchange) by
fmpy's FMI call logger, which sees every call that reaches the FMU."""
from __future__ import annotations

import pytest
from fmpy.fmi1 import FMICallException

from fmu_support import BUILD, errors, native_fmus
from fmus.build.native import ensure_built
from orchestrator.errors import FMUError
from orchestrator.fmi import (CO_SIMULATION, CONTINUOUS, ERROR, FREED, INSTANTIATED, MODEL_EXCHANGE, STEP,
                              STEP_FAILED, TERMINATED, FMIStateError, Instance)

VERSIONS = (2, 3)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1)
INTERFACES = (CO_SIMULATION, MODEL_EXCHANGE)


@pytest.fixture(scope="module")
def fmus():
    return native_fmus()


@pytest.fixture(scope="module")
def controller_fmu():
    return ensure_built(BUILD / "native", ["USVController"])["USVController", 2]


def traced(fmus, version, interface=CO_SIMULATION) -> tuple[Instance, list[str]]:
    """An instance and the names of the FMI calls that reach its FMU from now on."""
    p = Instance(fmus[version], "plant", interface=interface)
    calls: list[str] = []
    p.slave.fmiCallLogger = lambda line: calls.append(line.split("(")[0])
    return p, calls


def prefixed(version: int, *names: str) -> list[str]:
    return [f"fmi{version}{name}" for name in names]


@pytest.mark.parametrize("interface", INTERFACES)
@pytest.mark.parametrize("version", VERSIONS)
def test_close_of_an_instance_never_initialised_frees_it_without_terminate(fmus, version, interface):
    p, calls = traced(fmus, version, interface)
    assert p.state == INSTANTIATED
    p.close()
    assert calls == prefixed(version, "FreeInstance") and p.state == FREED


@pytest.mark.parametrize("version", VERSIONS)
def test_close_after_an_error_frees_without_terminate(fmus, version):
    p, calls = traced(fmus, version)
    p.enter_initialization(0.0)
    p.set(m11=0.0)
    with pytest.raises(FMICallException):
        p.exit_initialization()
    assert p.state == ERROR and any("m11 = 0 must be > 0" in m for m in errors(p))
    del calls[:]
    p.close()
    assert calls == prefixed(version, "FreeInstance")


@pytest.mark.parametrize("interface", INTERFACES)
@pytest.mark.parametrize("version", VERSIONS)
def test_close_of_a_running_instance_terminates_then_frees(fmus, version, interface):
    p, calls = traced(fmus, version, interface)
    p.initialize(x0=-1.0)
    p.step(0.0, 0.1)
    assert p.state == (CONTINUOUS if interface == MODEL_EXCHANGE else STEP)
    del calls[:]
    p.close()
    assert calls == prefixed(version, "Terminate", "FreeInstance")


@pytest.mark.parametrize("version", VERSIONS)
def test_close_after_terminate_does_not_terminate_again(fmus, version):
    p, calls = traced(fmus, version)
    p.initialize()
    p.slave.terminate()
    assert p.state == TERMINATED
    del calls[:]
    p.close()
    assert calls == prefixed(version, "FreeInstance")


@pytest.mark.parametrize("version", VERSIONS)
def test_a_call_in_a_wrong_state_is_refused_naming_it_before_the_fmu_sees_it(fmus, version):
    p, calls = traced(fmus, version)
    try:
        with pytest.raises(FMIStateError, match=rf"'plant': fmi{version}DoStep called in state Instantiated; "
                                                rf"FMI {version}.0 allows it only in: StepMode"):
            p.step(0.0, 0.1)
        with pytest.raises(FMUError, match=rf"fmi{version}DoStep called in state Instantiated.* at t = 0 s"):
            with p.calls(0.0):
                p.step(0.0, 0.1)
        p.initialize()
        with pytest.raises(FMIStateError, match=f"fmi{version}EnterInitializationMode called in state StepMode"):
            p.slave.enterInitializationMode()
        p.slave.terminate()
        with pytest.raises(FMIStateError, match=f"fmi{version}DoStep called in state Terminated"):
            p.step(0.0, 0.1)
        assert calls == prefixed(version, *(["SetupExperiment"] if version == 2 else []),
                                 "EnterInitializationMode", "ExitInitializationMode", "Terminate")
        assert p.messages == type(p.messages)(), "a refused call reached the FMU"
    finally:
        p.close()


def test_fmi2_a_discarded_step_allows_terminate_and_a_restored_state_steps_on(controller_fmu):
    c = Instance(controller_fmu, "controller")
    calls: list[str] = []
    c.slave.fmiCallLogger = lambda line: calls.append(line.split("(")[0])
    c.initialize(**SINE)
    saved = c.get_state()
    with pytest.raises(FMICallException, match="discard"):
        c.step(0.0, 0.5)  # longer than sample_time
    assert c.state == STEP_FAILED
    c.set_state(saved)
    c.free_state(saved)
    assert c.state == STEP
    c.step(0.0, 0.1)
    del calls[:]
    c.close()
    assert calls == ["fmi2Terminate", "fmi2FreeInstance"]
