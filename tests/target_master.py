"""A minimal DCP 1.0 master over UDP for the tests of usv-target (target/): it starts the target
(natively, under qemu-aarch64 or under valgrind), registers, configures inputs and outputs from
the slave description, and runs non-real-time (lock-step) or soft real-time sessions; and the
reference: the same FMU stepped in-process by fmpy with the same inputs.
"""
from __future__ import annotations

import platform
import queue
import re
import socket
import struct
import subprocess
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MACHINE = platform.machine()
TARGET = {arch: ROOT / "build" / "target" / arch / "usv-target" for arch in {MACHINE, "aarch64"}}
CONTROLLER_FMU = {v: ROOT / "build" / "fmus" / "native" / f"fmi{v}" / "USVController.fmu" for v in (2, 3)}

# PDU type ids and states of DCP 1.0 (the ones the tests use)
STC_REGISTER, STC_DEREGISTER, STC_PREPARE, STC_CONFIGURE, STC_INITIALIZE, STC_RUN, STC_DO_STEP, \
    STC_SEND_OUTPUTS, STC_STOP, STC_RESET = range(1, 11)
CFG_TIME_RES, CFG_STEPS, CFG_INPUT, CFG_OUTPUT, CFG_CLEAR, CFG_TARGET_NETWORK_INFORMATION, \
    CFG_SOURCE_NETWORK_INFORMATION, CFG_PARAMETER = range(0x20, 0x28)
CFG_SCOPE, INF_STATE = 0x2B, 0x80
RSP_ACK, RSP_NACK, RSP_STATE_ACK, NTF_STATE_CHANGED, DAT_INPUT_OUTPUT = 0xB0, 0xB1, 0xB2, 0xE0, 0xF0
STATES = ("ALIVE", "CONFIGURATION", "PREPARING", "PREPARED", "CONFIGURING", "CONFIGURED", "INITIALIZING",
          "INITIALIZED", "SENDING_I", "SYNCHRONIZING", "SYNCHRONIZED", "RUNNING", "COMPUTING", "COMPUTED",
          "SENDING_D", "STOPPING", "STOPPED", "ERROR_HANDLING", "ERROR_RESOLVED")
S = {name: i for i, name in enumerate(STATES)}
SRT, NRT = 1, 2
FLOAT64, INT32, UINT8, STRING = 9, 6, 0, 10
CODES = {"Float64": (FLOAT64, "<d"), "Int32": (INT32, "<i"), "Uint8": (UINT8, "<B"), "String": (STRING, None)}

INPUTS = ("x", "y", "psi", "u", "v", "r")
OUTPUTS = ("tau_u", "tau_r", "x_ref", "y_ref", "tau_du_hat", "solver_status")
IN_ID, OUT_ID = 1, 2


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Variable:
    name: str
    vr: int
    role: str       # Input, Output, Parameter
    dcp_type: str   # Float64, Int32, Uint8, String
    unit: str | None
    start: str | None


@dataclass
class SlaveDescription:
    uuid: bytes
    host: str
    port: int
    variables: dict[str, Variable]

    @classmethod
    def read(cls, path: Path) -> "SlaveDescription":
        root = ET.parse(path).getroot()
        control = root.find("TransportProtocols/UDP_IPv4/Control")
        variables = {}
        for v in root.iter("Variable"):
            role = v[0]
            typ = role[0]
            variables[v.get("name")] = Variable(v.get("name"), int(v.get("valueReference")), role.tag, typ.tag,
                                                typ.get("unit"), typ.get("start"))
        return cls(bytes.fromhex(root.get("uuid").replace("-", "")), control.get("host"), int(control.get("port")),
                   variables)


class Target:
    """usv-target running on a free port; `lines` collects its stdout, `description` its slave description."""

    def __init__(self, fmu: Path, *, arch: str = MACHINE, sets: dict[str, str] | None = None,
                 wrapper: list[str] | None = None, once: bool = False, env: dict | None = None,
                 binary: Path | None = None, options: list[str] | None = None):
        for attempt in range(3):  # a free port can be taken before the target binds it: another one
            self.port = free_port()
            command = [*(wrapper or []), str(binary or TARGET[arch]), str(fmu), "--port", str(self.port)]
            for name, value in (sets or {}).items():
                command += ["--set", f"{name}={value}"]
            if once:
                command.append("--once")
            command += options or []
            self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
            self.lines: queue.Queue[str] = queue.Queue()
            self.stdout: list[str] = []
            self.stderr: list[str] = []
            self.readers = [threading.Thread(target=self._read, args=(stream, into, stream is self.process.stdout),
                                             daemon=True)
                            for stream, into in ((self.process.stdout, self.stdout), (self.process.stderr, self.stderr))]
            for reader in self.readers:
                reader.start()
            try:
                line = self.expect("slave description: ", timeout=60)
                break
            except AssertionError:
                if attempt == 2 or not any("cannot bind" in e for e in self.stderr):
                    raise
        self.description_path = Path(line.split(": ", 1)[1])
        self.expect("state ALIVE", timeout=30)
        self.description = SlaveDescription.read(self.description_path)

    def _read(self, stream, into, queue_it):
        for line in stream:
            into.append(line.rstrip("\n"))
            if queue_it:
                self.lines.put(line.rstrip("\n"))

    def expect(self, prefix: str, timeout: float = 10) -> str:
        """The next stdout line starting with prefix; AssertionError after timeout or once the target has ended."""
        end = time.monotonic() + timeout
        while True:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                ended = self.process.poll() is not None and not any(r.is_alive() for r in self.readers)
                if ended or time.monotonic() > end:
                    raise AssertionError(f"usv-target printed no {prefix!r} in {timeout} s; stdout {self.stdout}, "
                                         f"stderr {self.stderr[-20:]}, exit {self.process.poll()}") from None
                continue
            if line.startswith(prefix):
                return line

    def wait(self, timeout: float = 60) -> int:
        """The exit code once the target has ended and its output is all read."""
        try:
            code = self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"usv-target still running after {timeout} s; stdout {self.stdout[-10:]}, "
                                 f"stderr {self.stderr[-10:]}") from None
        for reader in self.readers:
            reader.join(timeout=10)
        return code

    def stop(self, timeout: float = 60) -> int:
        if self.process.poll() is None:
            self.process.terminate()
        try:
            return self.wait(timeout)
        except AssertionError:
            self.process.kill()
            return self.wait(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


@dataclass
class Master:
    """The master's side of one session with a target: a UDP socket, the sequence ids, what came back."""

    target: Target
    dcp_id: int = 1
    seq: int = 0
    sock: socket.socket = field(default_factory=lambda: socket.socket(socket.AF_INET, socket.SOCK_DGRAM))
    states: list[str] = field(default_factory=list)
    data: list[tuple[int, bytes, float]] = field(default_factory=list)   # (seq, payload, arrival)
    nacks: list[tuple[int, int]] = field(default_factory=list)          # (seq, error code)

    def __post_init__(self):
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.address = ("127.0.0.1", self.target.port)

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def close(self):
        self.sock.close()

    def _next(self) -> int:
        self.seq = (self.seq + 1) % 65536
        return self.seq

    def send_raw(self, datagram: bytes):
        self.sock.sendto(datagram, self.address)

    def receive(self, timeout: float, until=None):
        """Read datagrams for up to `timeout` s, or until a pause after some arrived, or until one for
        which until(datagram) holds; sort them into the lists and return them."""
        end = time.monotonic() + timeout
        got = []
        while time.monotonic() < end:
            try:
                datagram, _ = self.sock.recvfrom(70000)
            except socket.timeout:
                if got:
                    return got
                continue
            got.append(datagram)
            kind = datagram[0]
            if until is not None and until(datagram):
                end = 0  # sorted below, then returned
            if kind == NTF_STATE_CHANGED:
                self.states.append(STATES[datagram[2]])
            elif kind == DAT_INPUT_OUTPUT:
                self.data.append((struct.unpack_from("<H", datagram, 1)[0], datagram[5:], time.monotonic()))
            elif kind == RSP_NACK:
                seq, _, _, error = struct.unpack_from("<HBHH", datagram, 1)
                self.nacks.append((seq, error))
        return got

    def request(self, body: bytes, kind: int, *, expect_ack: bool = True, timeout: float = 20) -> bytes:
        """Send control PDU `kind` (its fields after type, seq) and return the response to it."""
        seq = self._next()
        self.send_raw(struct.pack("<BH", kind, seq) + body)
        end = time.monotonic() + timeout
        is_response = lambda d: d[0] in (RSP_ACK, RSP_NACK, RSP_STATE_ACK) and struct.unpack_from("<H", d, 1)[0] == seq
        while time.monotonic() < end:
            for datagram in self.receive(0.2, until=is_response):
                if datagram[0] in (RSP_ACK, RSP_NACK, RSP_STATE_ACK) and struct.unpack_from("<H", datagram, 1)[0] == seq:
                    if expect_ack:
                        assert datagram[0] != RSP_NACK, f"PDU {kind:#x} refused: error {struct.unpack_from('<H', datagram, 6)[0]:#x}"
                    return datagram
        raise AssertionError(f"no response to PDU {kind:#x} (seq {seq}) in {timeout} s; stderr {self.target.stderr[-10:]}")

    def stc(self, kind: int, state: str, extra: bytes = b"", until: str | None = None, timeout: float = 20):
        self.request(struct.pack("<BB", self.dcp_id, S[state]) + extra, kind)
        if until:
            self.wait_state(until, timeout)

    def wait_state(self, state: str, timeout: float = 20):
        end = time.monotonic() + timeout
        while state not in self.states:
            if time.monotonic() > end:
                raise AssertionError(f"no NTF_state_changed to {state} in {timeout} s: {self.states}")
            self.receive(0.2, until=lambda d: d[0] == NTF_STATE_CHANGED)
        self.states.clear()

    def register(self, op_mode: int):
        d = self.target.description
        self.request(struct.pack("<BB16sBBB", self.dcp_id, S["ALIVE"], d.uuid, op_mode, 1, 0), STC_REGISTER)
        self.wait_state("CONFIGURATION")

    def configure(self, inputs=INPUTS, outputs=OUTPUTS, steps: int = 100, params: dict | None = None,
                  time_res=(1, 1000)):
        """Configure data id IN_ID (inputs, float64) and OUT_ID (outputs to this socket), prepare and configure."""
        v = self.target.description.variables
        cfg = lambda kind, fmt, *fields: self.request(struct.pack("<B" + fmt, self.dcp_id, *fields), kind)
        cfg(CFG_TIME_RES, "II", *time_res)
        for pos, name in enumerate(inputs):
            cfg(CFG_INPUT, "HHQB", IN_ID, pos, v[name].vr, FLOAT64)
        for pos, name in enumerate(outputs):
            cfg(CFG_OUTPUT, "HHQ", OUT_ID, pos, v[name].vr)
        cfg(CFG_STEPS, "IH", steps, OUT_ID)
        cfg(CFG_SOURCE_NETWORK_INFORMATION, "HBHI", IN_ID, 0, self.target.port, 0x7F000001)
        cfg(CFG_TARGET_NETWORK_INFORMATION, "HBHI", OUT_ID, 0, self.port, 0x7F000001)
        for name, value in (params or {}).items():
            var = v[name]
            code, fmt = CODES[var.dcp_type]
            raw = struct.pack("<I", len(value.encode())) + value.encode() if fmt is None else struct.pack(fmt, value)
            self.request(struct.pack("<BQB", self.dcp_id, var.vr, code) + raw, CFG_PARAMETER)
        self.stc(STC_PREPARE, "CONFIGURATION", until="PREPARED")
        self.stc(STC_CONFIGURE, "PREPARED", until="CONFIGURED")

    def send_inputs(self, values, seq: int):
        self.send_raw(struct.pack("<BHH", DAT_INPUT_OUTPUT, seq % 65536, IN_ID) + struct.pack(f"<{len(values)}d", *values))

    def decode(self, payload: bytes, outputs=OUTPUTS) -> list[float]:
        v = self.target.description.variables
        values, at = [], 0
        for name in outputs:
            fmt = CODES[v[name].dcp_type][1]
            values.append(struct.unpack_from(fmt, payload, at)[0])
            at += struct.calcsize(fmt)
        assert at == len(payload), "output payload longer than the configured outputs"
        return values

    def run_nrt(self, inputs: np.ndarray, steps: int = 100) -> np.ndarray:
        """Lock-step: inputs[k] before step k, then the outputs after it; one row per step."""
        self.stc(STC_RUN, "CONFIGURED", struct.pack("<q", 0), until="SYNCHRONIZED")
        self.stc(STC_RUN, "SYNCHRONIZED", struct.pack("<q", 0), until="RUNNING")
        rows = []
        for k, row in enumerate(inputs):
            self.send_inputs(row, k + 1)
            self.stc(STC_DO_STEP, "RUNNING", struct.pack("<I", steps), until="COMPUTED")
            self.data.clear()
            self.stc(STC_SEND_OUTPUTS, "COMPUTED", until="RUNNING")
            end = time.monotonic() + 10
            while not self.data and time.monotonic() < end:
                self.receive(0.1)
            assert len(self.data) == 1, f"step {k}: {len(self.data)} output PDUs"
            rows.append(self.decode(self.data[0][1]))
        return np.array(rows)

    def stop_and_deregister(self, state: str = "RUNNING"):
        self.stc(STC_STOP, state, until="STOPPED", timeout=60)
        self.stc(STC_DEREGISTER, "STOPPED", until="ALIVE")


def reference(fmu: Path, inputs: np.ndarray, steps: int = 100, resolution=(1, 1000), outputs=OUTPUTS,
              params: dict | None = None, initial: bool = False) -> np.ndarray:
    """The same FMU in-process (fmpy): inputs[k] set, doStep(t_k, h), the outputs; one row per step
    (after a first row of the outputs in initialisation mode if `initial`). h and t_k as DCP
    gives them: `steps` units of the time resolution, t_k = (k steps) numerator / denominator."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(fmu))
    unzipped = extract(str(fmu))
    by_name = {v.name: v for v in md.modelVariables}
    cls = FMU2Slave if md.fmiVersion.startswith("2") else FMU3Slave
    slave = cls(guid=md.guid if cls is FMU2Slave else md.instantiationToken, unzipDirectory=unzipped,
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="reference")
    slave.instantiate()
    try:
        if cls is FMU2Slave:
            slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        for name, value in (params or {}).items():
            var = by_name[name]
            if var.type == "String":
                slave.setString([var.valueReference], [value])
            elif var.type in ("Real", "Float64"):
                slave.setReal([var.valueReference], [value]) if cls is FMU2Slave else slave.setFloat64([var.valueReference], [value])
            else:
                slave.setInteger([var.valueReference], [value]) if cls is FMU2Slave else slave.setInt32([var.valueReference], [value])

        def read():
            out = []
            for name in outputs:
                var = by_name[name]
                if var.type in ("Real", "Float64"):
                    get = slave.getReal if cls is FMU2Slave else slave.getFloat64
                else:
                    get = slave.getInteger if cls is FMU2Slave else slave.getInt32
                out.append(get([var.valueReference])[0])
            return out

        rows = [read()] if initial else []
        slave.exitInitializationMode()
        in_vrs = [by_name[n].valueReference for n in INPUTS]
        set_real = slave.setReal if cls is FMU2Slave else slave.setFloat64
        for k, row in enumerate(inputs):
            set_real(in_vrs, list(map(float, row)))
            slave.doStep(currentCommunicationPoint=k * steps * resolution[0] / resolution[1],
                         communicationStepSize=steps * resolution[0] / resolution[1])
            rows.append(read())
        slave.terminate()
    finally:
        slave.freeInstance()
    return np.array(rows, dtype=float)


def case1_inputs(n: int, h: float = 0.1) -> np.ndarray:
    """Measurements that move: the vessel from (-1, 0) drifting along the Case I line, turning."""
    t = np.arange(n) * h
    return np.column_stack([-1 + 0.5 * t, 0.3 * t + 0.1 * np.sin(t), 0.2 * np.sin(0.5 * t),
                            0.5 * (1 - np.exp(-t)), 0.01 * np.cos(t), 0.05 * np.cos(0.5 * t)])


def is_close_rows(a: np.ndarray, b: np.ndarray) -> float:
    """The largest difference between two tables of the same shape."""
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.max(np.abs(a - b))) if a.size else 0.0



def paced_period(arrivals) -> float:
    """The period (s) a paced slave's outputs arrive at: the least-squares slope of their arrival
    times over the step. A reception the master's own scheduling delays (the first, on a loaded
    machine) moves it by about its delay / n^2, where it shortens the first-to-last span by all of it."""
    return float(np.polyfit(np.arange(len(arrivals)), np.asarray(arrivals, dtype=float), 1)[0])


def counters(target: Target) -> dict[str, float]:
    """The target's last report of its counters: {"steps": 300, "deadline misses": 0, "max lateness": 0.004 (s), ...}."""
    line = next(line for line in reversed(target.stderr) if "deadline misses" in line)
    found = {m.group(1).strip(): float(m.group(2)) for m in re.finditer(r"([a-z ]+) (\d+(?:\.\d+)?)", line.split(": ", 1)[1])}
    found["max lateness"] /= 1e3  # printed in ms
    return found


def paced_session(fmu: Path, steps: int, period_ms: int, arch: str = MACHINE, wrapper=None) -> dict:
    """An SRT session of `steps` steps of period_ms: constant inputs (sent again after each output);
    the target's counters, the intervals between the outputs' arrivals at the master, and 200
    INF_state round trips while it runs."""
    state = case1_inputs(1)[0]
    with Target(fmu, arch=arch, wrapper=wrapper) as target:
        master = Master(target)
        master.register(SRT)
        master.configure(steps=period_ms)
        master.send_inputs(state, 1)
        master.stc(STC_RUN, "CONFIGURED", struct.pack("<q", 0), until="SYNCHRONIZED")
        master.stc(STC_RUN, "SYNCHRONIZED", struct.pack("<q", 0), until="RUNNING")
        seq, end = 2, time.monotonic() + steps * period_ms / 1000 * 2 + 30
        while len(master.data) < steps and time.monotonic() < end:
            before = len(master.data)
            master.receive(0.05)
            for _ in range(len(master.data) - before):
                master.send_inputs(state, seq)
                seq += 1
        trips = []  # INF_state round trips while the target runs
        for _ in range(200):
            sent = time.monotonic()
            master.request(struct.pack("<B", master.dcp_id), INF_STATE)
            trips.append((time.monotonic() - sent) * 1e3)
        master.stc(STC_STOP, "RUNNING", until="STOPPED")
    report = next(line for line in reversed(target.stderr) if "deadline misses" in line)
    arrivals = np.array([t for _, _, t in master.data[:steps]])
    gaps = np.diff(arrivals) * 1e3
    seqs = [s for s, _, _ in master.data[:steps]]
    return {"steps": len(arrivals), "lost": int(seqs[-1] - seqs[0] + 1 - len(seqs)) if seqs else steps,
            "interval_ms": {"median": float(np.median(gaps)), "p99": float(np.percentile(gaps, 99)),
                            "min": float(gaps.min()), "max": float(gaps.max())},
            "inf_state_round_trip_ms": {"median": float(np.median(trips)), "p99": float(np.percentile(trips, 99)),
                                        "max": float(max(trips))},
            "target": report.split("usv-target: ")[1].split("; dropped")[0]}


if __name__ == "__main__":
    # python tests/target_master.py STEPS PERIOD_MS [FMI_VERSION]: a paced session's figures
    import json
    import sys

    args = sys.argv[1:]
    print(json.dumps(paced_session(CONTROLLER_FMU[int(args[2]) if len(args) > 2 else 2], int(args[0]), int(args[1])),
                     indent=1))
