"""usv-target (target/), the DCP 1.0 slave serving a controller FMU over UDP: its slave
description, lock-step (NRT) and paced (SRT) sessions giving the commands of the same FMU stepped
in-process by fmpy, parameters from the command line and from CFG_parameter, the master's errors
answered with RSP_nack, a second session after STC_reset, and no heap allocation while running."""
from __future__ import annotations

import os
import struct
import subprocess
import sys
import sysconfig
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from target_master import (CFG_INPUT, CFG_STEPS, CONTROLLER_FMU, FLOAT64, IN_ID, INF_STATE, INPUTS, NRT, OUT_ID,
                           OUTPUTS, RSP_NACK, RSP_STATE_ACK, S, SRT, STC_PREPARE, STC_REGISTER, STC_RESET, STC_RUN, STC_STOP,
                           STATES, TARGET,
                           MACHINE, ROOT, Master, Target, case1_inputs, paced_period, reference)

# the same binary, inputs and communication points in both: equal to the last bit on one machine
TOLERANCE = 1e-12


@pytest.fixture(scope="module", autouse=True)
def built():
    missing = [str(p) for p in (TARGET[MACHINE], *CONTROLLER_FMU.values(), ROOT / "build" / "fmus" / "USVController.fmu")
               if not p.exists()]
    assert not missing, f"{missing} not built: run `make target fmus`"


@pytest.mark.parametrize("version", [2, 3])
def test_lock_step_session_gives_the_commands_of_the_fmu_in_process(version):
    inputs = case1_inputs(40)
    with Target(CONTROLLER_FMU[version]) as target:
        master = Master(target)
        master.register(NRT)
        master.configure()
        got = master.run_nrt(inputs)
        master.stop_and_deregister()
    want = reference(CONTROLLER_FMU[version], inputs)
    assert got.shape == want.shape == (40, len(OUTPUTS))
    assert np.max(np.abs(got - want)) <= TOLERANCE
    assert np.max(np.abs(got[:, 0])) > 1.0  # the commands are not idle
    changes = [line.split()[1] for line in target.stdout if line.startswith("state ")]
    assert changes[:12] == ["ALIVE", "CONFIGURATION", "PREPARING", "PREPARED", "CONFIGURING", "CONFIGURED",
                            "SYNCHRONIZING", "SYNCHRONIZED", "RUNNING", "COMPUTING", "COMPUTED", "SENDING_D"]
    assert changes[-3:] == ["STOPPING", "STOPPED", "ALIVE"]
    assert changes.count("COMPUTING") == 40


def test_it_hosts_the_python_controller_fmu_too():
    """pythonfmu's FMU (FMI 2.0) in the C target: its Python preloaded, as the load error says."""
    fmu = ROOT / "build" / "fmus" / "USVController.fmu"
    inputs = case1_inputs(10)
    plain = subprocess.run([str(TARGET[MACHINE]), str(fmu), "--port", "4711"], capture_output=True, text=True,
                           timeout=60, env={k: v for k, v in os.environ.items() if k != "LD_PRELOAD"})
    assert plain.returncode == 1 and "a Python FMU: preload its Python, LD_PRELOAD=" in plain.stderr
    library = os.path.join(sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY"))
    env = {**os.environ, "LD_PRELOAD": library, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    with Target(fmu, env=env) as target:
        master = Master(target)
        master.register(NRT)
        master.configure()
        got = master.run_nrt(inputs)
        master.stop_and_deregister()
    assert np.max(np.abs(got - reference(fmu, inputs))) <= TOLERANCE


def test_slave_description_has_the_fmu_variables_with_types_and_units():
    with Target(CONTROLLER_FMU[2]) as target:
        path = target.description_path
        root = ET.parse(path).getroot()
        variables = target.description.variables
    assert root.tag == "dcpSlaveDescription" and root.get("dcpMajorVersion") == "1" and root.get("dcpMinorVersion") == "0"
    from fmpy import read_model_description
    md = read_model_description(str(CONTROLLER_FMU[2]))
    assert root.get("uuid") == md.guid.strip("{}")
    roles = {"input": "Input", "output": "Output", "parameter": "Parameter"}
    types = {"Real": "Float64", "Integer": "Int32", "Boolean": "Uint8", "String": "String"}
    # DCP has no Enumeration: a choice is served by its String companion (docs/interface.md)
    served = [v for v in md.modelVariables if v.causality in roles and v.type != "Enumeration"]
    assert len(variables) == len(served)
    for v in served:
        d = variables[v.name]
        assert (d.role, d.dcp_type, d.vr) == (roles[v.causality], types[v.type], v.valueReference), v.name
        assert d.unit == (v.unit if v.type == "Real" else None), v.name
    assert variables["x"].unit == "m" and variables["tau_r"].unit == "N.m"
    assert "method" not in variables and variables["method_name"].start == "" and variables["Np"].start == "10"
    assert {u.get("name") for u in root.iter("Unit")} >= {"m", "N", "N.m", "rad/s"}
    assert root.find("OpMode/SoftRealTime") is not None and root.find("OpMode/NonRealTime") is not None


def test_parameters_from_the_command_line_and_from_cfg_parameter():
    inputs = case1_inputs(25)
    params = {"method_name": "method_I", "trajectory_speed": 0.5, "Np": 12}
    with Target(CONTROLLER_FMU[3], sets={"method_name": "method_I"}) as target:
        master = Master(target)
        master.register(NRT)
        master.configure(params={"trajectory_speed": 0.5, "Np": 12})
        got = master.run_nrt(inputs)
        master.stop_and_deregister()
    want = reference(CONTROLLER_FMU[3], inputs, params=params)
    default = reference(CONTROLLER_FMU[3], inputs)
    assert np.max(np.abs(got - want)) <= TOLERANCE
    assert np.max(np.abs(got - default)) > 1e-3  # the parameters took effect


def run_answering(master: Master, state, n: int) -> Master:
    """From SYNCHRONIZED, RUNNING at once, each output answered with the next inputs (`state`)
    until n outputs came (30 s at most); then stopped and deregistered."""
    master.stc(STC_RUN, "SYNCHRONIZED", struct.pack("<q", 0), until="RUNNING")
    seq, start = 2, time.monotonic()
    while len(master.data) < n and time.monotonic() - start < 30:
        before = len(master.data)
        master.receive(0.05)
        for _ in range(len(master.data) - before):
            master.send_inputs(state, seq)
            seq += 1
    master.stop_and_deregister()
    return master


def synchronized(target, state) -> Master:
    """A master that has taken `target` to SYNCHRONIZED in soft real time, steps of 20 ticks,
    with `state` sent as the first inputs."""
    master = Master(target)
    master.register(SRT)
    master.configure(steps=20)
    master.send_inputs(state, 1)
    master.stc(STC_RUN, "CONFIGURED", struct.pack("<q", 0), until="SYNCHRONIZED")
    return master


def test_paced_session_steps_in_real_time_with_the_fmu_commands():
    """SRT at 20 ms: the target steps on its own clock; constant inputs make the commands known."""
    n, period = 40, 0.02
    state = case1_inputs(1)[0]
    with Target(CONTROLLER_FMU[2]) as target:
        master = run_answering(synchronized(target, state), state, n)
    assert len(master.data) >= n
    seqs = [s for s, _, _ in master.data]
    assert seqs == list(range(1, len(seqs) + 1))  # in order, none lost on the loopback
    got = np.array([master.decode(p) for _, p, _ in master.data[:n]])
    want = reference(CONTROLLER_FMU[2], np.tile(state, (n, 1)), steps=20)
    assert np.max(np.abs(got - want)) <= TOLERANCE
    # never faster than real time: the outputs arrive a period apart (the slope: robust to a late reception)
    arrivals = [t for _, _, t in master.data[:n]]
    assert paced_period(arrivals) >= 0.99 * period


def test_the_first_real_time_step_waits_for_the_start_time():
    """STC_run's start_time (seconds since the epoch): no output before it."""
    state = case1_inputs(1)[0]
    with Target(CONTROLLER_FMU[2]) as target:
        master = synchronized(target, state)
        start = int(time.time()) + 2
        master.stc(STC_RUN, "SYNCHRONIZED", struct.pack("<q", start), until="RUNNING")
        while not master.data and time.time() < start + 10:
            master.receive(0.05, until=lambda d: d[0] == 0xF0)
        first = time.time()
        assert master.data, "no output in 10 s after the start time"
        master.stop_and_deregister()
    assert first >= start - 0.005  # (the clocks: CLOCK_REALTIME in both)


def test_master_errors_are_answered_with_rsp_nack():
    with Target(CONTROLLER_FMU[2]) as target:
        master = Master(target)
        # a wrong UUID: refused, the target stays ALIVE
        nack = master.request(struct.pack("<BB16sBBB", 1, S["ALIVE"], bytes(16), NRT, 1, 0), STC_REGISTER, expect_ack=False)
        assert nack[0] == RSP_NACK and struct.unpack_from("<H", nack, 6)[0] == 0x2011
        # hard real time: refused (nothing here guarantees it)
        uuid = target.description.uuid
        nack = master.request(struct.pack("<BB16sBBB", 1, S["ALIVE"], uuid, 0, 1, 0), STC_REGISTER, expect_ack=False)
        assert nack[0] == RSP_NACK and struct.unpack_from("<H", nack, 6)[0] == 0x2008
        master.register(NRT)
        # the wrong state id
        nack = master.request(struct.pack("<BB", 1, S["PREPARED"]), STC_PREPARE, expect_ack=False)
        assert nack[0] == RSP_NACK and struct.unpack_from("<H", nack, 6)[0] == 0x200D
        # a value reference that is no input
        vr_tau_u = target.description.variables["tau_u"].vr
        nack = master.request(struct.pack("<BHHQB", 1, IN_ID, 0, vr_tau_u, FLOAT64), CFG_INPUT, expect_ack=False)
        assert struct.unpack_from("<H", nack, 6)[0] == 0x2012
        # a skipped sequence id: refused with the id expected
        expected = master.seq + 1
        master.seq += 5  # the next PDU skips five ids
        nack = master.request(struct.pack("<BIH", 1, 100, OUT_ID), CFG_STEPS, expect_ack=False)
        assert nack[0] == RSP_NACK and struct.unpack_from("<HH", nack, 4) == (expected, 0x2013)
        master.seq = expected - 1  # a refused id is not taken: go on from the one expected
        # a gap in the input positions: STC_prepare refused
        vr_y = target.description.variables["y"].vr
        master.request(struct.pack("<BHHQB", 1, IN_ID, 1, vr_y, FLOAT64), CFG_INPUT)
        nack = master.request(struct.pack("<BB", 1, S["CONFIGURATION"]), STC_PREPARE, expect_ack=False)
        assert struct.unpack_from("<H", nack, 6)[0] == 0x3001
        state = master.request(struct.pack("<B", 1), INF_STATE)
        assert state[0] == RSP_STATE_ACK and STATES[state[4]] == "CONFIGURATION"


def test_a_second_session_after_reset_gives_the_same_commands():
    inputs = case1_inputs(15)
    with Target(CONTROLLER_FMU[2]) as target:
        master = Master(target)
        master.register(NRT)
        runs = []
        for _ in range(2):
            master.configure()
            runs.append(master.run_nrt(inputs))
            master.stc(STC_STOP, "RUNNING", until="STOPPED")
            master.stc(STC_RESET, "STOPPED", until="CONFIGURATION")
            master.seq = 1  # after STC_reset the sequence restarts after STC_register's
    assert np.array_equal(runs[0], runs[1])


def test_no_heap_allocation_while_running(tmp_path):
    """A preloaded counter of malloc/calloc/realloc: none between RUNNING and STOPPED."""
    shim = tmp_path / "count.c"
    shim.write_text(
        "#define _GNU_SOURCE\n#include <dlfcn.h>\n#include <stddef.h>\n"
        "static long n;\nlong usv_target_allocations(void) { return n; }\n"
        "extern void *__libc_malloc(size_t); extern void *__libc_calloc(size_t, size_t);\n"
        "extern void *__libc_realloc(void *, size_t);\n"
        "void *malloc(size_t s) { n++; return __libc_malloc(s); }\n"
        "void *calloc(size_t a, size_t b) { n++; return __libc_calloc(a, b); }\n"
        "void *realloc(void *p, size_t s) { n++; return __libc_realloc(p, s); }\n")
    library = tmp_path / "libcount.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-O2", "-o", str(library), str(shim)], check=True)
    env = {**os.environ, "LD_PRELOAD": str(library)}
    state = case1_inputs(1)[0]
    with Target(CONTROLLER_FMU[2], env=env) as target:
        master = Master(target)
        master.register(SRT)
        master.configure(steps=10)
        master.send_inputs(state, 1)
        master.stc(STC_RUN, "CONFIGURED", struct.pack("<q", 0), until="SYNCHRONIZED")
        master.stc(STC_RUN, "SYNCHRONIZED", struct.pack("<q", 0), until="RUNNING")
        seq = 2
        while len(master.data) < 30:
            before = len(master.data)
            master.receive(0.05)
            for _ in range(len(master.data) - before):
                master.send_inputs(state, seq)
                seq += 1
        master.stc(STC_STOP, "RUNNING", until="STOPPED")
        line = target.expect("heap allocations while running: ")
    assert len(master.data) >= 30
    assert line == "heap allocations while running: 0"


def test_real_time_scheduling_where_permitted_and_a_line_saying_what_it_got():
    """--rt 1 --cpu 0: SCHED_FIFO, memory locked and pinned where permitted (root here), each
    said in a line, else a line naming what was refused; a paced session runs either way."""
    n, state = 10, case1_inputs(1)[0]
    with Target(CONTROLLER_FMU[2], options=["--rt", "1", "--cpu", "0"]) as target:
        said = [line for line in target.stdout if line.startswith("real time: ")]
        fifo = "real time: SCHED_FIFO priority 1" in said
        assert fifo or any(line.startswith("real time: SCHED_FIFO not permitted (") for line in said), said
        assert ("real time: pinned to CPU 0" in said) == (os.sched_getaffinity(target.process.pid) == {0}), said
        assert (os.sched_getscheduler(target.process.pid) == os.SCHED_FIFO) == fifo
        if fifo:
            assert os.sched_getparam(target.process.pid).sched_priority == 1
        master = run_answering(synchronized(target, state), state, n)
    got = np.array([master.decode(p) for _, p, _ in master.data[:n]])
    assert np.max(np.abs(got - reference(CONTROLLER_FMU[2], np.tile(state, (n, 1)), steps=20))) <= TOLERANCE


@pytest.mark.parametrize("args, message", [
    ([], "no FMU given"),
    (["{fmu}"], "--port is required"),
    (["{fmu}", "--port", "0"], "--port takes a UDP port"),
    (["{fmu}", "--port", "4711", "--host", "localhost"], "--host takes an IPv4 address"),
    (["{fmu}", "--port", "4711", "--set", "nope=1"], "the FMU has no parameter nope"),
    (["{fmu}", "--port", "4711", "--set", "Np=ten"], "--set Np=ten: not a valid Integer value"),
    (["/no/such.fmu", "--port", "4711"], "cannot read the FMU /no/such.fmu"),
    (["{fmu}", "--port", "4711", "--rt", "0"], "--rt takes a SCHED_FIFO priority, 1 to 99"),
    (["{fmu}", "--port", "4711", "--cpu", "-1"], "--cpu takes a CPU number"),
])
def test_bad_arguments_are_named_with_the_fix(args, message):
    args = [a.format(fmu=CONTROLLER_FMU[2]) for a in args]
    result = subprocess.run([str(TARGET[MACHINE]), *args], capture_output=True, text=True, timeout=30)
    assert result.returncode != 0
    assert message in result.stderr
