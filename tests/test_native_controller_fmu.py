"""The native USVController FMU (FMI 2.0 and 3.0, build/fmus/native/fmi*/USVController.fmu) under fmpy:
its interface is the Python controller FMU's, its closed loop gives the Python controller's
metrics, instances are independent, FMU states restore exactly, bad input is an error."""
from __future__ import annotations

import struct
import subprocess
import xml.etree.ElementTree as ET
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.validation import validate_fmu
from fmu_support import errors, isolated
from fmpy.fmi1 import FMICallException

from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import ensure_built, platform_directory
from orchestrator.fmi import Instance
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
SCENARIOS = ROOT / "scenarios"
VERSIONS = (2, 3)
STATE = ("x", "y", "psi", "u", "v", "r")
LINE = dict(trajectory_kind="line", trajectory_speed=0.6, trajectory_slope=0.3, trajectory_offset=4.0)
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
DISTURBANCE = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
                   dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)


@pytest.fixture(scope="module")
def fmus() -> dict[tuple[str, int], Path]:
    return ensure_built(BUILD / "native", ["USVController", "USVPlant"])


def controller(fmus, version=2, name="controller", **parameters) -> Instance:
    c = Instance(fmus["USVController", version], name)
    c.initialize(**parameters)
    return c


def closed_loop(fmus, version, steps, parameters, h=0.1, name="c"):
    """The native controller with the native plant (Case I/II disturbance), Gauss-Seidel as the
    master (controller first): the commands of every step (steps, 2)."""
    c = controller(fmus, version, f"{name}_controller", **parameters)
    p = Instance(fmus["USVPlant", version], f"{name}_plant")
    p.initialize(**DISTURBANCE)
    try:
        commands = []
        for k in range(steps):
            c.set(**dict(zip(STATE, p.get(*STATE))))
            c.step(k * h, h)
            tau = c.get("tau_u", "tau_r")
            p.set(tau_u=tau[0], tau_r=tau[1])
            p.step(k * h, h)
            commands.append(tau)
        return np.array(commands)
    finally:
        c.close()
        p.close()


# -- interface -------------------------------------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_every_variable_is_the_python_controllers(fmus, version):
    python = read_model_description(str(ensure_python_built(BUILD, ["USVController"])["USVController"]))
    native = read_model_description(str(fmus["USVController", version]))
    types = {"Float64": "Real", "Int32": "Integer"}
    ours = [v for v in native.modelVariables if v.name != "time"]
    assert [v.name for v in ours] == [v.name for v in python.modelVariables]
    for n, p in zip(ours, python.modelVariables):
        assert (types.get(n.type, n.type), n.causality, n.variability, n.unit, n.description) == \
               (p.type, p.causality, p.variability, p.unit, p.description), p.name
        if p.causality == "parameter":
            assert n.start == p.start, p.name
    assert native.coSimulation is not None and native.modelExchange is None


@pytest.mark.needs("binutils")
@pytest.mark.parametrize("version", VERSIONS)
def test_binary_needs_only_libc_and_libm_and_holds_no_mutable_data_of_its_own(fmus, version):
    [binary] = Path(extract(str(fmus["USVController", version]))).glob(f"binaries/{platform_directory(version)}/USVController.so")
    dynamic = subprocess.run(["readelf", "-dW", str(binary)], capture_output=True, text=True, check=True).stdout
    needed = {line.split("[")[1].split("]")[0] for line in dynamic.splitlines() if "(NEEDED)" in line}
    assert needed <= {"libc.so.6", "libm.so.6"}, needed
    sections = subprocess.run(["readelf", "-SW", str(binary)], capture_output=True, text=True, check=True).stdout
    names = {line.split("]")[0].split("[")[1].strip(): line.split("]")[1].split()[0]
             for line in sections.splitlines() if line.strip().startswith("[") and "]" in line and line.split("]")[1].split()}
    writable = {index for index, name in names.items()
                if name == ".bss" or (name.startswith(".data") and not name.startswith(".data.rel.ro"))}
    symbols = subprocess.run(["readelf", "-sW", str(binary)], capture_output=True, text=True, check=True).stdout
    objects = {f[7] for f in (line.split() for line in symbols.splitlines()) if len(f) >= 8 and f[6] in writable}
    # OSQP's two message tables are arrays of pointers (`const char *[]`), which C places in
    # writable data; OSQP never writes them
    assert objects <= {"completed.0", "__dso_handle", "__TMC_END__", "OSQP_ERROR_MESSAGE", "OSQP_STATUS_MESSAGE"}, objects


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_validate_reports_no_problem(fmus, version):
    assert validate_fmu(str(fmus["USVController", version])) == []


def test_the_sources_it_carries_compile_into_the_same_fmu(fmus, tmp_path):
    """sources/ with the command of its buildDescription.xml (FMI 3.0), OSQP's files included."""
    unzipped = Path(extract(str(fmus["USVController", 3]), unzipdir=str(tmp_path / "fmu")))
    sources = unzipped / "sources"
    config = ET.parse(sources / "buildDescription.xml").getroot().find("BuildConfiguration")
    files = [str(sources / f.get("name")) for f in config.iter("SourceFile")]
    command = config.get("description").split()
    assert command[:1] == ["cc"] and command[-2:] == ["*.c", "-lm"], command
    binary = unzipped / "binaries" / platform_directory(3) / "USVController.so"
    binary.unlink()
    subprocess.run([*command[:-2], "-I", str(sources), "-o", str(binary), *files, "-lm"], check=True)
    rebuilt = tmp_path / "USVController.fmu"
    with zipfile.ZipFile(rebuilt, "w") as archive:
        for path in sorted(unzipped.rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(unzipped).as_posix())
    shipped = closed_loop(fmus, 3, 20, SINE)
    assert np.array_equal(closed_loop({**fmus, ("USVController", 3): rebuilt}, 3, 20, SINE), shipped)


# -- the closed loop -----------------------------------------------------------------------------
@pytest.mark.parametrize("case, variant, stop", [("case1_line", "proposed", 40.0), ("case2_sine", "method_I", 30.0),
                                                 ("case2_sine", "proposed_sway", 30.0),
                                                 ("case2_hil", "proposed_delay_compensated", 65.0),
                                                 ("case1_line", "best", 30.0), ("case2_sine", "best", 30.0)])
def test_closed_loop_through_fmpy_gives_the_python_controllers_metrics(fmus, case, variant, stop):
    """best: the scenario's variant native_best (both units native) against best, the wave model's
    frequency lock running from 12.5 s (wave_frequency_hat compared)."""
    scenario = load_scenario(SCENARIOS / f"{case}.toml")
    python = run_scenario(scenario, variant=variant, overrides={"stop_time": stop})
    if variant == "best":
        native = run_scenario(scenario, variant="native_best", overrides={"stop_time": stop})
    else:
        native = run_scenario(scenario.with_fmu("controller", str(fmus["USVController", 2])), variant=variant,
                              overrides={"stop_time": stop})
    assert python.status == native.status == "ok", native.error
    for name in ("rms_position_error", "max_position_error", "mean_cross_track_error", "peak_tau_u", "peak_tau_r",
                 "max_dtau_u", "max_dtau_r", "observer_rms_error_u", "observer_rms_error_r", "solver_failures"):
        assert native.metrics[name] == pytest.approx(python.metrics[name], rel=5e-4, abs=1e-12), name  # 3 figures
    for name in ("plant.x", "plant.y", "plant.psi", "controller.tau_u", "controller.tau_r", "controller.tau_du_hat",
                 "controller.tau_dv_hat", "controller.wave_frequency_hat"):
        assert np.max(np.abs(native.outputs[name] - python.outputs[name])) < 1e-6, name
    omega = native.outputs["controller.wave_frequency_hat"]
    if variant == "best":
        assert 0.2 in omega and abs(omega[-1] - 0.2) > 1e-3  # locked away from the first guess
    else:
        assert not omega.any()


@pytest.mark.parametrize("version", VERSIONS)
def test_two_instances_side_by_side_give_their_solo_results(fmus, version):
    solo = [closed_loop(fmus, version, 60, LINE, name="a"), closed_loop(fmus, version, 60, SINE, name="b")]
    a, b = controller(fmus, version, "a", **LINE), controller(fmus, version, "b", **SINE)
    plants = [Instance(fmus["USVPlant", version], n) for n in ("pa", "pb")]
    try:
        for p in plants:
            p.initialize(**DISTURBANCE)
        together = [[], []]
        for k in range(60):  # the two loops interleaved, step by step
            for c, p, out in zip((a, b), plants, together):
                c.set(**dict(zip(STATE, p.get(*STATE))))
                c.step(k * 0.1, 0.1)
                out.append(c.get("tau_u", "tau_r"))
                p.set(tau_u=out[-1][0], tau_r=out[-1][1])
                p.step(k * 0.1, 0.1)
        assert np.array_equal(np.array(together[0]), solo[0]) and np.array_equal(np.array(together[1]), solo[1])
        assert not np.array_equal(solo[0], solo[1])
    finally:
        for q in (a, b, *plants):
            q.close()


# -- sampling, errors ---------------------------------------------------------------------------
def test_command_is_held_between_samples_of_a_shorter_communication_step(fmus):
    c = controller(fmus, 2, **SINE, sample_time=0.2)
    try:
        c.set(x=-1.0)
        held = []
        for k in range(4):
            c.step(k * 0.1, 0.1)
            held.append(c.get("tau_u", "tau_r"))
        assert held[0] == held[1] and held[2] == held[3] and held[1] != held[2]
    finally:
        c.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_communication_step_longer_than_the_sample_time_is_a_discard_with_the_fix(fmus, version):
    c = controller(fmus, version, **SINE)
    try:
        with pytest.raises(FMICallException):
            c.step(0.0, 0.5)
        assert any("longer than sample_time = 0.1 s; set sample_time >= the communication step" in m
                   for _, m in c.messages)
        c.step(0.0, 0.1)  # the instance still steps
    finally:
        c.close()


@pytest.mark.parametrize("parameters, message", [
    ({"kappa": 1.05}, "invalid parameter: kappa = 1.05: eq. 21 has no positive-definite solution"),
    ({"method_name": "method_IV"}, "invalid parameter: method_name = 'method_IV' is not an item"),
    ({"method": "best", "wave_frequency": 2.0}, "invalid parameter: wave_frequency = 2.0: must lie in "
                                                "[wave_frequency_min, wave_frequency_max] = [0.02, 1.0] rad/s"),
    ({"disturbance_model": "wave", "wave_frequency_gain": -0.5}, "invalid parameter: wave_frequency_gain = -0.5"),
    ({"Np": 5, "Nc": 8}, "invalid parameter: Nc = 8 > Np = 5"),
    ({"trajectory_kind": "waypoints", "trajectory_file": "no/such.csv"}, "trajectory_file = 'no/such.csv' does not exist: looked for "),
])
def test_an_invalid_parameter_fails_initialisation_naming_it(fmus, parameters, message):
    c = Instance(fmus["USVController", 2], "controller")
    try:
        with pytest.raises(FMICallException):
            c.initialize(**{**SINE, **parameters})
        assert any(message in m for m in errors(c)), errors(c)
    finally:
        c.close()


def test_a_fixed_parameter_set_after_initialisation_is_rejected(fmus):
    c = controller(fmus, 2, **SINE)
    try:
        with pytest.raises(FMICallException):
            c.set(kappa=1.005)
        assert c.get("kappa") == [1.01]
    finally:
        c.close()


def test_an_unsolved_qp_is_a_warning_naming_its_status_and_the_fallback(fmus):
    c = controller(fmus, 2, **SINE, osqp_max_iter=10, osqp_eps=1e-12)
    try:
        c.set(x=-1.0)
        statuses = []
        for k in range(3):
            c.step(0.1 * k, 0.1)
            statuses += c.get("solver_status")
        assert 7 in statuses  # OSQP_MAX_ITER_REACHED
        assert any(s == "WARNING" and "maximum iterations reached (OSQP status 7); applied the fallback increment" in m
                   for s, m in c.messages), c.messages
    finally:
        c.close()


# -- FMU states ---------------------------------------------------------------------------------
@pytest.mark.parametrize("version, method, saved_at", [(2, "proposed", 20), (3, "proposed", 20), (2, "best", 140),
                                                       (3, "best", 140)])
def test_a_restored_state_continues_exactly_also_in_another_instance(fmus, version, method, saved_at):
    """best: saved at 14 s, the wave model's frequency lock running (from 12.5 s: the switch of
    eq. 9 latches at once at this switch_distance, so the wave model's start is not held)."""
    c = controller(fmus, version, **SINE, method=method, switch_distance=100.0)
    other = controller(fmus, version, "other", **SINE, method=method, switch_distance=100.0)
    fresh = Instance(fmus["USVController", version], "fresh")  # not initialised yet
    measured = [(-1.0 + 0.05 * k, 0.1 * k + 0.3 * np.sin(0.02 * k), 0.01 * k, 0.02 * k, 0.05 * np.sin(0.02 * k),
                 0.001 * k) for k in range(saved_at + 20)]
    try:
        def run(q, ks):
            out = []
            for k in ks:
                q.set(**dict(zip(STATE, measured[k])))
                q.step(k * 0.1, 0.1)
                out.append(q.get("tau_u", "tau_r", "tau_du_hat", "tau_dv_hat", "psi_ref", "wave_frequency_hat"))
            return out

        run(c, range(saved_at))
        data = c.slave.serializeFMUState(c.slave.getFMUState())
        first = run(c, range(saved_at, saved_at + 20))
        if method == "best":
            assert first[-1][-1] != first[0][-1] != 0.2  # omega moves
        deserialize = "deserializeFMUState" if version == 3 else "deSerializeFMUstate"
        for q in (c, other, fresh):
            q.slave.setFMUState(getattr(q.slave, deserialize)(data))
            assert run(q, range(saved_at, saved_at + 20)) == first
    finally:
        for q in (c, other, fresh):
            q.close()


def test_a_state_of_an_instance_with_other_parameters_or_damaged_is_refused(fmus):
    c = controller(fmus, 2, **SINE)
    other = controller(fmus, 2, "other", **SINE, kappa=1.005)
    try:
        c.set(x=-1.0)
        c.step(0.0, 0.1)
        good = c.slave.serializeFMUstate(c.slave.getFMUstate())
        with pytest.raises(FMICallException):
            other.slave.setFMUstate(other.slave.deSerializeFMUstate(good))
        assert any("restore a state saved by an instance with the same parameters" in m for m in errors(other))
        assert other.get("kappa") == [1.005]  # unchanged
        damaged = bytearray(good)
        damaged[-12:-4] = struct.pack("<d", float("inf"))  # the controller state's last value
        damaged[-4:] = struct.pack("<I", zlib.crc32(bytes(damaged[:-4])))
        with pytest.raises(FMICallException):
            c.slave.setFMUstate(c.slave.deSerializeFMUstate(bytes(damaged)))
        assert any("the controller state holds an invalid" in m for m in errors(c)), errors(c)
        c.step(0.1, 0.1)  # the instance still works
    finally:
        c.close()
        other.close()


def _payload_at(data: bytes) -> int:
    """Offset of the payload in a serialized FMU state (the USVCOSIM envelope of fmus/c/fmu/fmu_core.c:
    magic, version, then the token, the model name and the payload, each after its u32 length)."""
    at = 12
    for _ in range(2):
        at += 4 + struct.unpack_from("<I", data, at)[0]
    return at + 4


def _with_phase(data: bytes, phase: int) -> bytes:
    """`data` with the payload's state-machine field (after the interface) set to `phase`, CRC recomputed."""
    forged = bytearray(data)
    struct.pack_into("<I", forged, _payload_at(data) + 4, phase)
    forged[-4:] = struct.pack("<I", zlib.crc32(bytes(forged[:-4])))
    return bytes(forged)


INSTANTIATED, STEP_MODE = 1, 16  # fmus/c/fmu/fmu_core.h


def _restore_forged_phases(fmu: Path, version: int) -> list[tuple[bool, list[str]]]:
    """A state saved in Instantiated (no controller) claiming StepMode, and one saved in StepMode claiming
    Instantiated: for each, (restored, the errors logged); a restored one is stepped (it crashed once)."""
    fresh, stepped = Instance(fmu, "fresh"), controller({("USVController", version): fmu}, version, "stepped", **SINE)
    slave = fresh.slave
    get, serialize, deserialize = (("getFMUstate", "serializeFMUstate", "deSerializeFMUstate") if version == 2 else
                                   ("getFMUState", "serializeFMUState", "deserializeFMUState"))
    try:
        stepped.step(0.0, 0.1)
        forged = [_with_phase(getattr(fresh.slave, serialize)(getattr(fresh.slave, get)()), STEP_MODE),
                  _with_phase(getattr(stepped.slave, serialize)(getattr(stepped.slave, get)()), INSTANTIATED)]
        out = []
        for data in forged:
            try:
                slave.setFMUState(getattr(slave, deserialize)(data))
            except FMICallException:
                out.append((False, errors(fresh)))
                continue
            slave.doStep(0.1, 0.1)
            out.append((True, errors(fresh)))
        return out
    finally:
        fresh.close()
        stepped.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_state_whose_phase_does_not_match_its_controller_is_refused_though_its_crc_is_right(fmus, version):
    results = isolated(_restore_forged_phases, fmus["USVController", version], version)
    assert [restored for restored, _ in results] == [False, False]
    messages = results[-1][1]
    assert any("the FMU state is inconsistent: its phase is after initialisation, but its controller's part lacks a "
               "controller" in m for m in messages), messages
    assert any("its phase is before initialisation, but its controller's part holds a controller" in m
               for m in messages), messages


@pytest.fixture(scope="module")
def python_controller() -> Path:
    return ensure_python_built(BUILD, ["USVController"])["USVController"]


@pytest.mark.parametrize("name, value", [("x", 1e308), ("u", 1e308), ("r", -1e12), ("v", 1e300)])
def test_a_measured_value_beyond_the_limit_is_refused_with_the_python_controllers_message(fmus, python_controller,
                                                                                          name, value):
    refusals = []
    for fmu in (fmus["USVController", 2], python_controller):
        c = Instance(fmu, "c")
        try:
            c.initialize(**SINE)
            c.set(**{name: value})
            with pytest.raises(FMICallException):
                c.step(0.0, 0.1)
            [message] = [m for m in errors(c) if "beyond" in m]
            refusals.append(message.split(" refused: ", 1)[1])
        finally:
            c.close()
    assert refusals[0] == refusals[1]
    assert refusals[0].startswith(f"input {name} = {value:g} ") and f"is beyond |{name}| <= 1e+09" in refusals[0]


@pytest.mark.parametrize("version", VERSIONS)
def test_the_waypoint_file_is_found_in_the_resources_folder_of_an_fmu_extracted_under_a_path_to_escape(
        fmus, tmp_path, monkeypatch, version):
    """FMI 2.0 hands the resources folder as a file: URI (percent-encoded: a space, a '%'), FMI 3.0
    as a path; the default trajectory_file, waypoints.csv, is found there before the working
    directory, whose file of the same name would give another route."""
    unzipped = tmp_path / "an FMU 100% here"
    extract(str(fmus["USVController", version]), str(unzipped))
    route = "t,x,y\n" + "".join(f"{4.0 * i},{2.0 * i},3.0\n" for i in range(11))
    (unzipped / "resources").mkdir(exist_ok=True)
    (unzipped / "resources" / "waypoints.csv").write_text(route)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "waypoints.csv").write_text(route.replace(",3.0", ",-3.0"))
    c = Instance(fmus["USVController", version], "found", str(unzipped))
    try:
        c.initialize(trajectory_kind="waypoints", use_transition=False)
        c.step(0.0, 0.1)
        assert c.get("y_ref") == [pytest.approx(3.0, abs=1e-9)]  # the resources' route
    finally:
        c.close()
    (unzipped / "resources" / "waypoints.csv").unlink()
    c = Instance(fmus["USVController", version], "cwd", str(unzipped))
    try:
        c.initialize(trajectory_kind="waypoints", use_transition=False)
        c.step(0.0, 0.1)
        assert c.get("y_ref") == [pytest.approx(-3.0, abs=1e-9)]  # then the working directory's
    finally:
        c.close()
