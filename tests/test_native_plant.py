"""The native USVPlant (C; FMI 2.0 and 3.0, CS and ME) under fmpy: the Python plant's
interface and numbers, a binary that needs nothing but libc and libm, the FMI state machine,
rejected values, FMU states and logging."""
from __future__ import annotations

import ctypes
import struct
import subprocess
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

from controller.vessel import VesselParams, dynamics
from fmpy.fmi1 import FMICallException
from fmu_support import BUILD, CASE1_DISTURBANCE, STATE, errors, isolated, native_fmus, python_plant_run, run_plant
from fmus.build.python import ensure_built as ensure_python_built
from fmus.build.native import CFLAGS, platform_directory
from orchestrator.fmi import CO_SIMULATION, MODEL_EXCHANGE, Instance

CASE1 = dict(x0=-1.0, **CASE1_DISTURBANCE)
VERSIONS = (2, 3)


@pytest.fixture(scope="module")
def fmus():
    return native_fmus()


@pytest.fixture(scope="module")
def python_md():
    return read_model_description(str(ensure_python_built(BUILD, ["USVPlant"])["USVPlant"]))


def start(fmus, version, interface=CO_SIMULATION, name="plant", **params) -> Instance:
    p = Instance(fmus[version], name, interface=interface)
    p.initialize(**params)
    return p


# -- what the FMUs are ---------------------------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_validate_reports_no_problem(fmus, version):
    assert validate_fmu(str(fmus[version])) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_every_variable_is_the_python_plants(fmus, python_md, version):
    md = read_model_description(str(fmus[version]))
    native = {v.name: v for v in md.modelVariables}
    types = {"Real": "Float64" if version == 3 else "Real"}
    for pv in python_md.modelVariables:
        nv = native.pop(pv.name)
        for field in ("causality", "variability", "unit", "description", "valueReference", "initial"):
            assert getattr(nv, field) == getattr(pv, field), (pv.name, field)
        assert nv.type == types[pv.type], pv.name
        assert (nv.start is None) == (pv.start is None) and (pv.start is None or float(nv.start) == float(pv.start))
    # beyond the Python plant: the derivatives of the states (and FMI 3.0's independent time)
    extra = {f"der({s})" for s in STATE} | ({"time"} if version == 3 else set())
    assert set(native) == extra
    for s in STATE:
        der = native[f"der({s})"]
        assert der.causality == "local" and der.derivative.name == s
    assert md.coSimulation is not None and md.modelExchange is not None
    assert [u.variable.name for u in md.derivatives] == [f"der({s})" for s in STATE]
    assert md.numberOfEventIndicators == 0


@pytest.mark.needs("binutils")
@pytest.mark.parametrize("version", VERSIONS)
def test_binary_needs_only_libc_and_libm(fmus, version):
    unzipped = Path(extract(str(fmus[version])))
    [binary] = (unzipped / "binaries").glob(f"{platform_directory(version)}/USVPlant.so")
    dynamic = subprocess.run(["readelf", "-d", str(binary)], capture_output=True, text=True, check=True).stdout
    needed = {line.split("[")[1].split("]")[0] for line in dynamic.splitlines() if "(NEEDED)" in line}
    assert needed <= {"libc.so.6", "libm.so.6"} and "libc.so.6" in needed
    undefined = subprocess.run(["nm", "-D", "--undefined-only", str(binary)], capture_output=True, text=True,
                               check=True).stdout.splitlines()
    names = [line.split()[-1] for line in undefined if line.split()[-2] == "U"]  # not the weak "w" of crt
    assert names and not any(n.lstrip("_").startswith("Py") for n in names)
    assert all("@GLIBC" in n for n in names), names
    exported = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True,
                              check=True).stdout.split()[2::3]
    assert exported and all(name.startswith(f"fmi{version}") for name in exported), exported


@pytest.mark.needs("binutils")
@pytest.mark.parametrize("version", VERSIONS)
def test_binary_has_no_global_mutable_state(fmus, version):
    # writable data (.data, .bss) holds only the C runtime's own objects; our tables are const
    [binary] = Path(extract(str(fmus[version]))).glob(f"binaries/{platform_directory(version)}/USVPlant.so")
    sections = subprocess.run(["readelf", "-SW", str(binary)], capture_output=True, text=True, check=True).stdout
    names = {line.split("]")[0].split("[")[1].strip(): line.split("]")[1].split()[0]
             for line in sections.splitlines() if line.strip().startswith("[") and "]" in line and line.split("]")[1].split()}
    writable = {index for index, name in names.items()
                if name == ".bss" or (name.startswith(".data") and not name.startswith(".data.rel.ro"))}
    symbols = subprocess.run(["readelf", "-sW", str(binary)], capture_output=True, text=True, check=True).stdout
    objects = {f[7] for f in (line.split() for line in symbols.splitlines()) if len(f) >= 8 and f[6] in writable}
    assert writable and objects <= {"completed.0", "__dso_handle", "__TMC_END__"}, objects


def test_sources_and_build_description_compile_into_a_working_fmu(fmus, tmp_path):
    unzipped = Path(extract(str(fmus[3]), unzipdir=str(tmp_path / "fmu")))
    sources = unzipped / "sources"
    config = ET.parse(sources / "buildDescription.xml").getroot().find("BuildConfiguration")
    files = [sources / f.get("name") for f in config.iter("SourceFile")]
    [binary] = (unzipped / "binaries").glob(f"{platform_directory(3)}/USVPlant.so")
    shipped = simulate_fmu(str(unzipped), stop_time=2.0, output_interval=0.5, start_values=dict(tau_u=10.0, **CASE1))
    binary.unlink()
    subprocess.run(["cc", *CFLAGS, "-I", str(sources), "-o", str(binary), *map(str, files), "-lm"],
                   check=True)
    rebuilt = simulate_fmu(str(unzipped), stop_time=2.0, output_interval=0.5, start_values=dict(tau_u=10.0, **CASE1))
    assert np.array_equal(np.array(rebuilt.tolist()), np.array(shipped.tolist()))
    assert rebuilt["x"][-1] > -1.0  # it moved


# -- the numbers -------------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.01, 0.1, 0.25, 0.5, 1.0])
@pytest.mark.parametrize("version", VERSIONS)
def test_co_simulation_state_after_10s_is_the_python_plants(fmus, version, h):
    native = run_plant(fmus[version], h, 10.0, **CASE1)
    python = python_plant_run(h, 10.0, params=tuple(CASE1.items()))
    assert np.max(np.abs(native - python)) < 1e-9


@pytest.mark.parametrize("interface", ["CoSimulation", "ModelExchange"])
@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_simulate_fmu_agrees_with_the_python_plant(fmus, version, interface):
    result = simulate_fmu(str(fmus[version]), fmi_type=interface, stop_time=10.0, output_interval=0.1,
                          relative_tolerance=1e-10, start_values=dict(tau_u=10.0, tau_r=1.0, **CASE1))
    got = np.array([result[s][-1] for s in STATE])
    python = python_plant_run(0.1, 10.0, params=tuple(CASE1.items()))
    # CS: the same integrator; ME: fmpy's CVode at rtol 1e-10
    assert np.max(np.abs(got - python)) < (1e-9 if interface == "CoSimulation" else 1e-6)


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_derivatives_are_eq_1_of_the_controller_library(fmus, version):
    p = start(fmus, version, MODEL_EXCHANGE, **CASE1)
    try:
        chi = [1.0, -2.0, 0.7, 1.3, -0.4, 0.25]
        p.slave.setTime(3.0)
        p.slave.setContinuousStates((ctypes.c_double * 6)(*chi), 6)
        p.set(tau_u=60.0, tau_r=-3.0)  # tau_u saturates at 48 N
        dx = (ctypes.c_double * 6)()
        (p.slave.getDerivatives if version == 2 else p.slave.getContinuousStateDerivatives)(dx, 6)
        tau_d = [CASE1[f"dist_{a}_bias"] + CASE1[f"dist_{a}_amp"] * np.sin(CASE1[f"dist_{a}_omega"] * 3.0)
                 for a in "uvr"]
        expected = dynamics(chi, (48.0, -3.0), VesselParams(), tau_d)
        np.testing.assert_allclose(list(dx), expected, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(p.get("tau_du", "tau_dv", "tau_dr"), tau_d, rtol=1e-15)
    finally:
        p.close()


# -- the state machine and rejected values ---------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_a_call_in_the_wrong_state_is_an_error_naming_the_call_and_the_state(fmus, version):
    p = Instance(fmus[version], "plant")
    p.slave.check_calls = False  # the FMU's own checks, not the host's
    try:
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        assert any(f"fmi{version}DoStep is not allowed in state Instantiated" in m for m in errors(p)), p.messages
        p.initialize()
        with pytest.raises(FMICallException):
            p.slave.exitInitializationMode()
        assert any(f"fmi{version}ExitInitializationMode is not allowed in state StepMode" in m for m in errors(p))
        p.step(0.0, 0.1)  # nothing was broken by the rejected calls
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_fixed_parameter_set_after_initialisation_is_rejected_and_unchanged(fmus, version):
    p = start(fmus, version)
    try:
        with pytest.raises(FMICallException):
            p.set(m11=30.0)
        assert any("m11 is a fixed parameter" in m for m in errors(p)), p.messages
        assert p.get("m11") == [25.8]
        p.set(dist_u_bias=3.0)  # tunable: accepted, and it acts now
        assert p.get("tau_du") == [3.0]
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_nan_or_inf_input_is_rejected_naming_the_variable_and_the_time(fmus, version):
    p = start(fmus, version)
    try:
        p.set(tau_u=5.0)
        p.step(0.0, 0.5)
        for bad in (float("nan"), float("inf")):
            with pytest.raises(FMICallException):
                p.set(tau_u=bad)
        assert any("input tau_u = nan at t = 0.5 s is not finite" in m for m in errors(p)), p.messages
        assert any("input tau_u = inf at t = 0.5 s" in m for m in errors(p))
        assert p.get("tau_u") == [5.0]
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_unusable_values_are_rejected_with_the_reason(fmus, version):
    p = Instance(fmus[version], "plant")
    try:
        p.slave.enterInitializationMode() if version == 3 else (p.slave.setupExperiment(), p.slave.enterInitializationMode())
        p.set(m11=0.0)
        with pytest.raises(FMICallException):
            p.slave.exitInitializationMode()
        assert any("parameter m11 = 0 must be > 0 (an inertia)" in m for m in errors(p)), p.messages
        p.set(m11=25.8)  # still in initialisation mode: fix it and go on
        p.slave.exitInitializationMode()
        with pytest.raises(FMICallException):
            p.set(tau_u_max=-1.0)
        assert any("parameter tau_u_max = -1 must be >= 0 (an actuator limit; 0 = actuator lost) at t = 0 s" in m
                   for m in errors(p)), p.messages
        assert p.get("tau_u_max") == [48.0]
        p.set(tau_u_max=0.0)  # actuator lost: allowed while running
        with pytest.raises(FMICallException):
            p.set(x=1.0)
        assert any("x is an output computed by the FMU" in m for m in errors(p))
        with pytest.raises(FMICallException):
            p.step(1.0, 0.1)
        assert any("currentCommunicationPoint = 1 s, but the instance is at t = 0 s" in m for m in errors(p))
    finally:
        p.close()


def test_a_guid_of_another_fmu_is_refused_at_instantiation(fmus):
    md = read_model_description(str(fmus[2]))
    md.guid = "{00000000-0000-0000-0000-000000000000}"
    messages = []
    from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: messages.append(msg.decode()))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmus[2])), modelIdentifier="USVPlant",
                    instanceName="stranger")
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=callbacks)
    assert any("is not the one of this USVPlant" in m for m in messages), messages


@pytest.mark.parametrize("version", VERSIONS)
def test_stiff_parameters_fail_the_step_with_the_python_plants_reason(fmus, version):
    p = start(fmus, version, m33=1e-6)
    try:
        p.set(tau_u=10.0, tau_r=1.0)
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        assert any("did not converge" in m and "t = 0 s" in m and "m11..m33" in m for m in errors(p)), p.messages
        assert p.get("x", "u") == [0.0, 0.0]  # the variables of the last good time
    finally:
        p.close()


def _null_nominals(fmu: Path, version: int) -> tuple[bool, list[str]]:
    """GetNominalsOfContinuousStates(instance, NULL, 6) on a model-exchange plant: (refused, errors)."""
    p = Instance(fmu, "plant", interface=MODEL_EXCHANGE)
    try:
        p.initialize()
        get = p.slave.fmi2GetNominalsOfContinuousStates if version == 2 else p.slave.fmi3GetNominalsOfContinuousStates
        try:
            get(p.slave.component, None, 6)
            return False, errors(p)
        except FMICallException:
            return True, errors(p)
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_null_nominals_array_is_an_error_like_the_other_getters(fmus, version):
    refused, messages = isolated(_null_nominals, fmus[version], version)
    assert refused and any("GetNominalsOfContinuousStates: not supported: NULL array" in m for m in messages), messages


@pytest.mark.parametrize("version", VERSIONS)
def test_a_step_needing_more_substeps_than_the_integrator_takes_is_a_discard_and_time_stays(fmus, version):
    p = start(fmus, version, u0=1.0)
    try:
        with pytest.raises(FMICallException) as refused:
            p.step(0.0, 3e8)
        assert "status 2" in str(refused.value)  # Discard: the instance steps on with a shorter step
        assert any("a communication step of 3e+08 s at t = 0 s needs 3e+09 substeps of at most 0.1 s, more than the "
                   "1000000 one doStep takes; use communication steps <= 100000 s" in m for _, m in p.messages), p.messages
        assert p.get("u") == [1.0]
        p.step(0.0, 0.1)  # from where it was: the refused step did not move the time on
        assert p.get("u")[0] != 1.0
    finally:
        p.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_derivatives_that_overflow_are_an_error_as_in_co_simulation(fmus, version):
    me = start(fmus, version, MODEL_EXCHANGE, name="me")
    cs = start(fmus, version, name="cs", u0=1e200, v0=1e200, r0=1e200)
    try:
        me.slave.setContinuousStates((ctypes.c_double * 6)(0.0, 0.0, 0.0, 1e200, 1e200, 1e200), 6)
        dx = (ctypes.c_double * 6)()
        with pytest.raises(FMICallException):
            (me.slave.getDerivatives if version == 2 else me.slave.getContinuousStateDerivatives)(dx, 6)
        assert any("der(u) = inf at t = 0 s is not finite: the states (x = 0, y = 0, psi = 0, u = 1e+200, v = 1e+200, "
                   "r = 1e+200) or the inputs are beyond what the model can integrate" in m for m in errors(me)), me.messages
        with pytest.raises(FMICallException):
            cs.step(0.0, 0.1)
        assert any("did not converge" in m for m in errors(cs))
    finally:
        me.close()
        cs.close()


# -- FMU states -------------------------------------------------------------------------------
def envelope(data: bytes) -> dict:
    """The fields of a serialized FMU state (the layout of fmus/c/fmu/fmu_core.c)."""
    assert data[:8] == b"USVCOSIM"
    pos, fields = 8, {}
    fields["version"], = struct.unpack_from("<I", data, pos)
    pos += 4
    for key in ("guid", "model", "payload"):
        n, = struct.unpack_from("<I", data, pos)
        fields[key] = data[pos + 4:pos + 4 + n]
        pos += 4 + n
    fields["crc"], = struct.unpack_from("<I", data, pos)
    assert pos + 4 == len(data)
    return fields


def pack(version: int, guid: bytes, model: bytes, payload: bytes) -> bytes:
    body = b"USVCOSIM" + struct.pack("<I", version)
    for part in (guid, model, payload):
        body += struct.pack("<I", len(part)) + part
    return body + struct.pack("<I", zlib.crc32(body))


@pytest.mark.parametrize("version", VERSIONS)
def test_serialized_state_is_the_usvcosim_envelope_with_zlib_crc32(fmus, version):
    p = start(fmus, version, **CASE1)
    try:
        p.set(tau_u=10.0, tau_r=1.0)
        p.step(0.0, 0.5)
        data = p.slave.serializeFMUstate(p.slave.getFMUstate()) if version == 2 else \
            p.slave.serializeFMUState(p.slave.getFMUState())
        fields = envelope(data)
        md = read_model_description(str(fmus[version]))
        assert fields["version"] == 1 and fields["guid"].decode() == md.guid and fields["model"] == b"USVPlant"
        assert fields["crc"] == zlib.crc32(data[:-4])
        interface, state, t, n = struct.unpack_from("<IIdI", fields["payload"])
        assert (interface, t, n) == (1, 0.5, len(read_model_description(str(fmus[2])).modelVariables))
    finally:
        p.close()


@pytest.mark.parametrize("interface", [CO_SIMULATION, MODEL_EXCHANGE])
@pytest.mark.parametrize("version", VERSIONS)
def test_a_restored_state_continues_exactly(fmus, version, interface):
    def advance(p, t0, t1):
        if interface == CO_SIMULATION:
            p.step(t0, t1 - t0)
        else:
            p.slave.setTime(t1)  # a state change the restore must undo
            p.slave.setContinuousStates((ctypes.c_double * 6)(*[7.0] * 6), 6)

    p = start(fmus, version, interface, **CASE1)
    q = start(fmus, version, interface, name="other")
    try:
        p.set(tau_u=10.0, tau_r=1.0)
        advance(p, 0.0, 1.0)
        data = p.slave.serializeFMUState(p.slave.getFMUState())
        advance(p, 1.0, 2.0)
        first = p.get(*STATE, "tau_du")
        p.slave.setFMUState(p.slave.deserializeFMUState(data) if version == 3 else p.slave.deSerializeFMUstate(data))
        advance(p, 1.0, 2.0)
        assert p.get(*STATE, "tau_du") == first
        # into another instance of the same FMU: its parameters and time come with it
        q.slave.setFMUState(q.slave.deserializeFMUState(data) if version == 3 else q.slave.deSerializeFMUstate(data))
        advance(q, 1.0, 2.0)
        assert q.get(*STATE, "tau_du") == first
    finally:
        p.close()
        q.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_garbage_and_foreign_states_are_errors_and_change_nothing(fmus, version):
    p = start(fmus, version, **CASE1)
    me = start(fmus, version, MODEL_EXCHANGE, name="me")
    other = start(fmus, 5 - version, name="other_version")
    python = ensure_python_built(BUILD, ["USVPlant"])["USVPlant"]
    py = Instance(python, "python")
    try:
        p.set(tau_u=10.0, tau_r=1.0)
        p.step(0.0, 0.5)
        good = p.slave.serializeFMUState(p.slave.getFMUState())
        fields = envelope(good)
        nan_payload = bytearray(fields["payload"])
        nan_payload[20:28] = struct.pack("<d", float("nan"))  # the first variable, tau_u
        bad = {
            "garbage": bytes(range(256)) * 3,
            "empty": b"",
            "truncated": good[:-9],
            "crc": good[:-1] + bytes([good[-1] ^ 1]),
            "flipped": good[:40] + bytes([good[40] ^ 0x10]) + good[41:],
            "version": pack(2, fields["guid"], fields["model"], fields["payload"]),
            "model": pack(1, fields["guid"], b"USVPlantHiFi", fields["payload"]),
            "guid": pack(1, b"{11111111-2222-3333-4444-555555555555}", fields["model"], fields["payload"]),
            "trailing": pack(1, fields["guid"], fields["model"], fields["payload"] + b"\0"),
            "nan": pack(1, fields["guid"], fields["model"], bytes(nan_payload)),
            "model exchange": me.slave.serializeFMUState(me.slave.getFMUState()),
            "other FMI version": other.slave.serializeFMUState(other.slave.getFMUState()),
            "python plant": py.slave.serializeFMUstate(py.slave.getFMUstate()),
        }
        before = p.get(*STATE, "tau_du", "m11")
        for what, data in bad.items():
            n_errors = len(errors(p))
            deserialize = p.slave.deserializeFMUState if version == 3 else p.slave.deSerializeFMUstate
            try:
                p.slave.setFMUState(deserialize(data))
                raise AssertionError(f"a {what} state was accepted")
            except FMICallException:
                pass
            assert len(errors(p)) > n_errors, what
        assert p.get(*STATE, "tau_du", "m11") == before
        p.step(0.5, 0.5)  # and the instance still works
        messages = " ".join(errors(p))
        for phrase in ("not a serialized FMU state of usv-cosim", "truncated", "CRC-32", "format version 2",
                       'of model "USVPlantHiFi"', "another build of USVPlant", "after its end",
                       "tau_u = nan (not finite)", "model-exchange instance"):
            assert phrase in messages, phrase
    finally:
        for q in (p, me, other):
            q.close()
        py.close()


# -- several instances, logging ---------------------------------------------------------------
@pytest.mark.parametrize("version", VERSIONS)
def test_two_instances_in_one_process_give_their_solo_results(fmus, version):
    solo_a = run_plant(fmus[version], 0.1, 3.0, (10.0, 1.0), **CASE1)
    solo_b = run_plant(fmus[version], 0.1, 3.0, (-20.0, 4.0), m11=40.0)
    a = start(fmus, version, name="a", **CASE1)
    b = start(fmus, version, name="b", m11=40.0)
    try:
        a.set(tau_u=10.0, tau_r=1.0)
        b.set(tau_u=-20.0, tau_r=4.0)
        for k in range(30):
            a.step(k * 0.1, 0.1)
            b.step(k * 0.1, 0.1)
        assert np.array_equal(a.get(*STATE), solo_a) and np.array_equal(b.get(*STATE), solo_b)
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_errors_are_logged_with_logging_off_unless_the_host_switches_their_category_off(fmus, version):
    p = Instance(fmus[version], "plant", logging_on=False)
    p.slave.check_calls = False  # steps in Instantiated reach the FMU, which logs them
    try:
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        assert len(errors(p)) == 1
        p.slave.setDebugLogging(False, ["logStatusError"])
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        assert len(errors(p)) == 1
        p.slave.setDebugLogging(True, [])
        with pytest.raises(FMICallException):
            p.slave.setDebugLogging(True, ["logNoSuchCategory"])
        with pytest.raises(FMICallException):
            p.step(0.0, 0.1)
        assert len(errors(p)) == 3 and 'unknown log category "logNoSuchCategory"' in errors(p)[1]
    finally:
        p.close()


def test_fmi3_time_is_a_float64_and_other_types_are_refused(fmus):
    p = start(fmus, 3)
    try:
        p.step(0.0, 0.25)
        time_vr = p.vr("time")
        assert list(p.slave.getFloat64([time_vr])) == [0.25]
        with pytest.raises(FMICallException):
            p.slave.setFloat64([time_vr], [1.0])
        with pytest.raises(FMICallException):
            p.slave.getFloat32([p.vr("x")])
        assert any("value reference 2 is x, not a Float32" in m for m in errors(p)), p.messages
    finally:
        p.close()
