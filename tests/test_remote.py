"""A remote unit: the DCP codec, the slave description, the scenario's checks, and Case II with
the controller behind DCP (tests/dcp_slave.py hosting the native controller; DCPLib's example
slave) matching the local run, with a slave that falls silent held, never waited for."""
from __future__ import annotations

import contextlib
import math
import os
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dcp_support import REPO, dcplib_slave, remote_table, slave, target
from target_master import free_port
from orchestrator.bind import check_scenario
from orchestrator.dcp import pdu
from orchestrator.dcp.description import read_slave_description
from orchestrator.dcp.remote import RemoteInstance
from orchestrator.errors import FMUError, ScenarioError
from orchestrator.report.timing import format_report
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario, parse_scenario

NATIVE_CONTROLLER = REPO / "build" / "fmus" / "native" / "fmi2" / "USVController.fmu"
REMOTE = REPO / "scenarios" / "case2_remote.toml"
EXAMPLE = """<?xml version="1.0" encoding="UTF-8"?>
<dcpSlaveDescription dcpMajorVersion="1" dcpMinorVersion="0" dcpSlaveName="dcpslave"
    uuid="b5279485-720d-4542-9f29-bee4d9a75ef9">
  <OpMode><SoftRealTime/></OpMode>
  <TimeRes><Resolution numerator="1" denominator="100"/></TimeRes>
  <TransportProtocols><UDP_IPv4><Control host="127.0.0.1" port="8080"/></UDP_IPv4></TransportProtocols>
  <Variables>
    <Variable name="y" valueReference="1"><Output><Float64/></Output></Variable>
    <Variable name="a" valueReference="2"><Input><Float64 start="0"/></Input></Variable>
  </Variables>
</dcpSlaveDescription>
"""


# ---- the codec and the description -----------------------------------------------------

def test_pdus_have_the_layout_of_dcp_1_0():
    assert pdu.cfg_input(7, 1, 1, 2, 5, "Float64") == struct.pack("<BHBHHQB", 0x22, 7, 1, 1, 2, 5, 9)
    assert pdu.cfg_network(pdu.CFG_TARGET_NETWORK_INFORMATION, 3, 1, 2, "127.0.0.1", 8080) == \
        bytes([0x25, 3, 0, 1, 2, 0, 0]) + struct.pack("<H", 8080) + bytes([1, 0, 0, 127])
    register = pdu.stc_register(0, 1, "b5279485-720d-4542-9f29-bee4d9a75ef9", "SRT")
    assert len(register) == 24 and register[5:7] == bytes([0xB5, 0x27]) and register[21] == 1
    assert pdu.stc_run(9, 1, "SYNCHRONIZED", 1_800_000_000) == struct.pack("<BHBBq", 0x06, 9, 1, 10, 1_800_000_000)
    assert pdu.decode(bytes([0xB1, 4, 0, 1, 5, 0, 0x13, 0x20])) == pdu.Pdu(pdu.RSP_NACK, seq=4, sender=1, exp_seq=5,
                                                                           error=pdu.INVALID_SEQUENCE_ID)
    assert pdu.decode(bytes([0xE0, 1, 11])).state == pdu.STATE["RUNNING"]
    out = pdu.decode(pdu.dat(65535, 2, struct.pack("<d", 1.5)))
    assert (out.seq, out.data_id, struct.unpack("<d", out.payload)[0]) == (65535, 2, 1.5)
    assert pdu.pack_value("String", "sine") == struct.pack("<I", 4) + b"sine"


@pytest.mark.parametrize("data, problem", [(b"", "empty"), (bytes([0xB0, 1, 0]), r"3 bytes \(4 expected\)"),
                                           (bytes([0x01, 0, 0, 1]), "not a PDU a master receives"),
                                           (bytes([0xF0, 1, 0]), "at least 5")])
def test_a_bad_datagram_is_a_pdu_error(data, problem):
    with pytest.raises(pdu.PduError, match=problem):
        pdu.decode(data)


def test_slave_description_gives_variables_and_the_step_in_ticks(tmp_path):
    path = tmp_path / "slave.xml"
    path.write_text(EXAMPLE)
    d = read_slave_description(path)
    assert (d.modelName, d.op_modes, d.control) == ("dcpslave", ("SRT",), ("127.0.0.1", 8080))
    assert [(v.name, v.causality, v.type, v.valueReference) for v in d.modelVariables] == \
        [("y", "output", "Float64", 1), ("a", "input", "Float64", 2)]
    assert d.time_resolution(0.01) == (1, 100, 1)
    with pytest.raises(ScenarioError, match=r"0.1 s is not 1 tick\(s\) of a time resolution it offers \(1/100 s\)"):
        d.time_resolution(0.1)  # its output takes the default fixedSteps: one tick a step
    path.write_text(EXAMPLE.replace("<Output>", '<Output fixedSteps="false" minSteps="1" maxSteps="100">'))
    assert read_slave_description(path).time_resolution(0.1) == (1, 100, 10)
    path.write_text(EXAMPLE.replace("<Float64/>", "<Binary/>"))
    with pytest.raises(ScenarioError, match="variable 'y' is of type Binary"):
        read_slave_description(path)
    path.write_text("<dcpSlaveDescription")
    with pytest.raises(ScenarioError, match="not well-formed XML"):
        read_slave_description(path)
    with pytest.raises(ScenarioError, match="usv-target prints its path"):
        read_slave_description(tmp_path / "missing.xml")


# ---- the scenario's checks ---------------------------------------------------------------

def _table(controller: dict) -> dict:
    return {"name": "r", "experiment": {"stop_time": 1.0, "step_size": 0.1},
            "fmus": [{"name": "controller", **controller}, {"name": "plant", "fmu": "USVPlant"}]}


@pytest.mark.parametrize("entry, problem", [
    ({"remote": "udp://127.0.0.1:8151", "slave_description": "s.xml"}, "not a DCP address"),
    ({"remote": "dcp://127.0.0.300:8151", "slave_description": "s.xml"}, "not a DCP address"),
    ({"remote": "dcp://127.0.0.1:8151"}, "needs `slave_description`"),
    ({"remote": "dcp://127.0.0.1:8151", "slave_description": "s.xml", "fmu": "USVController"}, "`fmu` is for an FMU"),
    ({"remote": "dcp://127.0.0.1:8151", "slave_description": "s.xml", "send_lead": -0.1}, "must not be negative"),
    ({"remote": "dcp://127.0.0.1:8151", "slave_description": "s.xml", "probe_interval": 0.5}, "whole number"),
    ({}, r"`fmu` \(a string\) is required \(or `remote`"),
])
def test_a_bad_remote_entry_fails_at_load(entry, problem):
    with pytest.raises(ScenarioError, match=problem):
        parse_scenario(_table(entry))


def test_a_remote_address_is_overridden_like_an_fmu_and_checked_the_same():
    """`--set controller.remote=dcp://...` points the scenario at another target; a bad address,
    or a remote address for an FMU instance, is an error naming it."""
    sc = load_scenario(REMOTE)
    assert sc.with_overrides({"controller.remote": "dcp://10.0.0.2:9000"}).instance("controller").remote == \
        ("10.0.0.2", 9000)
    with pytest.raises(ScenarioError, match="not a DCP address"):
        sc.with_overrides({"controller.remote": "dcp://10.0.0.2"})
    with pytest.raises(ScenarioError, match="plant is an FMU, not a remote unit"):
        sc.with_overrides({"plant.remote": "dcp://10.0.0.2:9000"})


def test_remote_entry_is_checked_against_its_slave_description(tmp_path):
    description = tmp_path / "s.xml"
    description.write_text(EXAMPLE.replace('name="a"', 'name="x"'))
    sc = load_scenario(REMOTE).with_overrides({"controller.slave_description": str(description)})
    with pytest.raises(ScenarioError, match="the step size 0.1 s is not 1 tick"):
        check_scenario(sc)
    with pytest.raises(ScenarioError, match="has no parameter/input 'method_name'"):
        check_scenario(sc.with_overrides({"step_size": 0.01}))
    description.write_text(EXAMPLE.replace("<SoftRealTime/>", "<NonRealTime/>"))
    with pytest.raises(ScenarioError, match="offers no soft real-time mode"):
        check_scenario(sc)


def _native_description(tmp_path: Path) -> Path:
    """The description tests/dcp_slave.py writes for the native controller (no slave started)."""
    from dcp_slave import description_xml
    from orchestrator import fmi
    path = tmp_path / "controller.xml"
    path.write_text(description_xml(fmi.model_description(NATIVE_CONTROLLER), "127.0.0.1", 8151,
                                    "00000000-0000-0000-0000-000000000001"))
    return path


def test_an_event_on_a_remote_unit_is_refused_when_the_scenario_is_checked(tmp_path):
    """Not at the event's time in a paced run: a DCP slave's parameters are sent once, in
    CONFIGURATION, and its inputs come over the link."""
    table = remote_table(REMOTE, "127.0.0.1:8151", _native_description(tmp_path))
    table["events"] = [{"time": 5.0, "set": "controller.kappa", "value": 1.005}]
    with pytest.raises(ScenarioError, match="controller is a remote unit \\(the DCP slave at 127.0.0.1:8151\\): it "
                                            "takes no events"):
        check_scenario(parse_scenario(table, REMOTE))


def test_exchange_that_leaves_no_time_and_pacing_off_real_time_are_refused(tmp_path):
    description = _native_description(tmp_path)
    sc = parse_scenario(remote_table(REMOTE, "127.0.0.1:8151", description), REMOTE)
    check_scenario(sc)
    slow = parse_scenario(remote_table(REMOTE, "127.0.0.1:8151", description, send_lead=0.06, answer_timeout=0.05),
                          REMOTE)
    with pytest.raises(ScenarioError, match="send_lead \\+ answer_timeout = 0.11 s leaves no time in a step of 0.1 s"):
        check_scenario(slow)
    with pytest.raises(ScenarioError, match="remote unit, which runs on its own clock: run in real time"):
        run_scenario(sc, realtime=10.0)


def test_no_slave_at_the_address_is_an_error_in_bounded_time(tmp_path):
    description = tmp_path / "slave.xml"
    description.write_text(EXAMPLE)
    start = time.perf_counter()
    with pytest.raises(FMUError, match=r"no answer to STC_register from the DCP slave at 127.0.0.1:\d+ after 5 "
                                       r"attempts 0.5 s apart: start the target first"):
        RemoteInstance("nobody", ("127.0.0.1", free_port()), read_slave_description(description), 0.01)
    assert time.perf_counter() - start < 5.0


def test_a_remote_unit_is_not_exported_to_ssp(tmp_path):
    from orchestrator.ssp.writer import export_ssp
    sc = parse_scenario(remote_table(REMOTE, "127.0.0.1:8151", _native_description(tmp_path)), REMOTE)
    with pytest.raises(ScenarioError, match="controller is a remote unit .* which an SSP archive cannot hold"):
        export_ssp(sc, tmp_path / "out.ssp")
    assert not (tmp_path / "out.ssp").exists()


# ---- Case II through DCP -------------------------------------------------------------------

def _columns(result) -> dict[str, np.ndarray]:
    return {k: v for k, v in result.outputs.items() if k != "controller.solve_time"}


@contextlib.contextmanager
def _slave(kind: str, tmp_path: Path):
    """(address, slave description) of the native controller served by tests/dcp_slave.py or by
    usv-target (whose description declares that its outputs take any number of steps)."""
    if kind == "dcp_slave":
        port, description = free_port(), tmp_path / "slave.xml"
        with slave(NATIVE_CONTROLLER, port, description):
            yield f"127.0.0.1:{port}", description
        return
    port, description = free_port(), tmp_path / "slave.xml"
    with target(NATIVE_CONTROLLER, port, description) as described:
        yield f"127.0.0.1:{port}", described


@pytest.mark.parametrize("kind", ["dcp_slave", "usv-target"])
def test_case2_with_the_controller_behind_dcp_is_the_local_run(tmp_path, kind):
    """3 s of Case II, the native controller in a DCP slave over the loopback, against the same
    controller as a local FMU: every recorded value equal (its solve time aside; usv-target's to
    1e-9: it computes t_k from whole ticks, 1.6e-13 apart at most, measured)."""
    overrides = {"stop_time": 3.0, "t_settle": 0.0}
    with _slave(kind, tmp_path) as (address, description):
        sc = parse_scenario(remote_table(REMOTE, address, description, send_lead=0.04, answer_timeout=0.04), REMOTE)
        remote = run_scenario(sc, overrides=overrides, out_dir=tmp_path / "remote")
    local = run_scenario(load_scenario(REPO / "scenarios" / "case2_sine.toml"),
                         overrides={**overrides, "controller.fmu": "native/fmi2/USVController"})
    link = remote.timing["remote"]["controller"]
    assert remote.status == "ok" and link["steps"] == 30
    assert link["steps_held"] == 0 and link["outputs_lost"] == 0 and link["datagrams_malformed"] == 0, link
    assert set(_columns(remote)) == set(_columns(local))
    tolerance = 0.0 if kind == "dcp_slave" else 1e-9  # usv-target's t_k from whole ticks: its last bits differ
    for name, values in _columns(local).items():
        np.testing.assert_allclose(_columns(remote)[name], values, rtol=tolerance, atol=tolerance, err_msg=name)
    assert 0 < link["rtt"]["p50"] < 0.04 and link["answer"]["max"] < 0.08
    assert remote.timing["paced"] and remote.timing["factor"] == 1.0
    summary = format_report(remote.timing)  # a remote doStep's time is the master's wait, not a compute
    assert "controller doStep at the master (DCP step sent, outputs awaited: link + slave compute)" in summary
    assert "controller compute / sample period" in format_report(local.timing)
    csv_header = (tmp_path / "remote" / "timing.csv").read_text().splitlines()[0]
    assert "controller.rtt,controller.jitter,controller.answer,controller.held,controller.late,controller.lost" \
        in csv_header


def test_a_slave_that_falls_silent_is_held_not_waited_for(tmp_path):
    """The slave stopped (SIGSTOP) after 1 s of a 3 s run: the run ends on time, each step
    after holds the last command, and the plant receives that one command."""
    port = free_port()
    description = tmp_path / "slave.xml"
    with slave(NATIVE_CONTROLLER, port, description) as proc:
        sc = parse_scenario(remote_table(REMOTE, f"127.0.0.1:{port}", description), REMOTE)

        def stop_when_running():
            while proc.stdout.readline().strip() != "RUNNING":
                pass
            start = math.ceil(time.time()) + 1  # as the master asked it to: RUNNING from the next second but one
            time.sleep(start + 1.0 - time.time())
            os.kill(proc.pid, signal.SIGSTOP)
        threading.Thread(target=stop_when_running, daemon=True).start()
        wall = time.perf_counter()
        result = run_scenario(sc, overrides={"stop_time": 3.0, "t_settle": 0.0})
        wall = time.perf_counter() - wall
        os.kill(proc.pid, signal.SIGCONT)
    link = result.timing["remote"]["controller"]
    held = result.timing_points["controller.held"].astype(bool)
    assert result.status == "ok" and 15 <= link["steps_held"] <= 25 and held[-10:].all()
    tau = result.outputs["controller.tau_u"]
    first = len(held) - int(np.argmin(held[::-1]))  # the first step of the last run of held steps
    assert np.all(tau[first:] == tau[first])  # row k + 1: the command used in step k, the last one received
    assert wall < 3.0 + 6.0 + 5 * 0.5 + 2.0  # startup (<= 2 s to the start second) + run + stop's retries


# ---- DCPLib on the other side --------------------------------------------------------------

@pytest.mark.needs("dcplib")
def test_our_master_runs_the_dcplib_example_slave(tmp_path):
    """DCPLib's dcpslave (y = sin(n + a) at its n-th tick, 1/100 s) driven by our master through
    register, configuration, SYNCHRONIZING, RUNNING, stop and deregister: each output it sends
    is sin(n + a) of the input a we sent and consecutive ticks n. (No INF_state probes: with
    them in RUNNING this example slave stops answering after a hundred or so, here.)"""
    exe = dcplib_slave()
    description = tmp_path / "slave.xml"
    description.write_text(EXAMPLE)
    proc = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        while "socket opened" not in (line := proc.stdout.readline()):
            assert line, "dcpslave did not start"
        unit = RemoteInstance("dcpslave", ("127.0.0.1", 8080), read_slave_description(description), 0.01,
                              lead=0.002, timeout=0.007, probe_interval=0)
        inputs = unit.batch(["a"])
        unit.exit_initialization()
        unit.wait_for_start()
        sent, used = [], []
        for k in range(100):
            while time.perf_counter() < unit.anchor - unit.lead + k * 0.01:
                time.sleep(0.0005)
            a = 0.37 * k
            inputs.set([a])
            sent.append(a)
            unit.do_step(k * 0.01, 0.01)
            if not unit.held[-1]:
                used.append((k, unit.outputs[0]))
        state = unit.state
        unit.free()
        final = unit.state
    finally:
        proc.terminate()
        log = proc.communicate(timeout=10)[0]
    assert (state, final) == ("RUNNING", "ALIVE"), unit.link.log_text() + log[-1000:]
    assert len(used) >= 80 and unit.counts()["outputs_lost"] <= 5
    ticks = []
    for k, y in used:  # the tick n and the input of step j <= k it used
        matches = [(n, j) for j in range(max(0, k - 3), k + 1) for n in range(0, 2000)
                   if abs(math.sin(n + sent[j]) - y) < 1e-12]
        assert len(matches) == 1, (k, y, matches)
        ticks.append(matches[0][0])
    assert np.all(np.diff(ticks) >= 1) and np.median(np.diff(ticks)) == 1
