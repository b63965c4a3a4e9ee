"""Both FMUs co-simulate Case I in DNV's libcosim (libcosimpy) and match an fmpy master
loop with libcosim's ordering (fixed-step Jacobi: every slave steps on the inputs of
the previous exchange, then all outputs are transferred). The native plant (C, FMI 2.0)
runs there too, next to the Python controller, and gives the Python plant's run."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fmpy import extract
from optional_tools import require

require("libcosim")  # before the imports of libcosimpy
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave

from fmus.build.python import ensure_built
from fmus.build.native import ensure_built as ensure_native_built
from orchestrator.fmi import Instance

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"
STATE = ["x", "y", "psi", "u", "v", "r"]
COMMAND = ["tau_u", "tau_r"]
STEP_NS = 100_000_000  # 0.1 s: libcosim counts time in integer nanoseconds
STEPS = 150
CASE1_PLANT = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
                   dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
# libcosim lists no Enumeration variables: a choice goes by its String companion (docs/interface.md)
CASE1_CONTROLLER = dict(trajectory_kind_name="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0)


@pytest.fixture(scope="module")
def fmus():
    return ensure_built(BUILD)


def run_libcosim(fmus, plant_fmu=None) -> np.ndarray:
    """Rows [plant state (6), controller command (2)] after each step (plant_fmu: instead of
    the Python plant)."""
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(STEP_NS)
    # the slave handles stay referenced until the execution is gone
    paths = {"USVPlant": plant_fmu or fmus["USVPlant"], "USVController": fmus["USVController"]}
    slaves = [CosimLocalSlave(fmu_path=str(paths[name]), instance_name=instance)
              for name, instance in (("USVPlant", "plant"), ("USVController", "controller"))]
    plant, ctrl = (execution.add_local_slave(s) for s in slaves)
    vr = {i: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for i in (plant, ctrl)}
    for name, value in CASE1_PLANT.items():
        assert execution.real_initial_value(plant, vr[plant][name], value)
    for name, value in CASE1_CONTROLLER.items():
        if isinstance(value, str):
            assert execution.string_initial_value(ctrl, vr[ctrl][name], value)
        else:
            assert execution.real_initial_value(ctrl, vr[ctrl][name], value)
    for name in STATE:  # connect_* return libcosimc's status code, 0 = success
        assert execution.connect_real_variables(plant, vr[plant][name], ctrl, vr[ctrl][name]) == 0
    for name in COMMAND:
        assert execution.connect_real_variables(ctrl, vr[ctrl][name], plant, vr[plant][name]) == 0
    observer = CosimObserver.create_last_value()
    assert execution.add_observer(observer)
    rows = []
    for _ in range(STEPS):
        assert execution.step(), "libcosim step failed"
        rows.append(observer.last_real_values(plant, [vr[plant][n] for n in STATE])
                    + observer.last_real_values(ctrl, [vr[ctrl][n] for n in COMMAND]))
    del execution, observer, slaves  # free the FMU instances now, in this order, not at interpreter exit
    return np.array(rows)


def run_fmpy_jacobi(fmus) -> np.ndarray:
    """The same rows from a plain fmpy master with libcosim's ordering."""
    plant = Instance(fmus["USVPlant"], "plant", extract(str(fmus["USVPlant"])))
    ctrl = Instance(fmus["USVController"], "controller", extract(str(fmus["USVController"])))
    try:
        for s, params in ((plant, CASE1_PLANT), (ctrl, CASE1_CONTROLLER)):
            s.slave.setupExperiment(startTime=0.0)
            s.slave.enterInitializationMode()
            s.set(**params)
        ctrl.set(**dict(zip(STATE, plant.get(*STATE))))  # initial exchange, in initialisation mode
        plant.set(**dict(zip(COMMAND, ctrl.get(*COMMAND))))
        plant.slave.exitInitializationMode()
        ctrl.slave.exitInitializationMode()
        rows = []
        h = STEP_NS * 1e-9
        for k in range(STEPS):
            t = k * STEP_NS * 1e-9
            plant.step(t, h)
            ctrl.step(t, h)
            y, u = plant.get(*STATE), ctrl.get(*COMMAND)  # exchange after all have stepped
            ctrl.set(**dict(zip(STATE, y)))
            plant.set(**dict(zip(COMMAND, u)))
            rows.append(y + u)
        return np.array(rows)
    finally:
        plant.close()
        ctrl.close()


def test_case1_in_libcosim_matches_fmpy_jacobi_master(fmus):
    cosim = run_libcosim(fmus)
    fmpy_rows = run_fmpy_jacobi(fmus)
    assert np.all(np.isfinite(cosim))
    assert np.max(np.abs(cosim - fmpy_rows)) < 1e-9
    # and it tracks: after 15 s the vessel is within 1 m of the line y = 0.3 x + 4
    x, y = cosim[-1, 0], cosim[-1, 1]
    assert abs(y - (0.3 * x + 4.0)) / np.hypot(1.0, 0.3) < 1.0


def test_case1_in_libcosim_with_the_native_plant_is_the_python_plants_run(fmus):
    native = ensure_native_built(BUILD / "native", ["USVPlant"], versions=(2,))["USVPlant", 2]
    with_native = run_libcosim(fmus, native)
    with_python = run_libcosim(fmus)
    assert np.all(np.isfinite(with_native))
    assert np.max(np.abs(with_native - with_python)) < 1e-8
