"""A small DCP 1.0 slave for the tests of the master: it hosts a co-simulation FMU and serves it
over UDP/IPv4 in soft real time (SRT), the counterpart the remote tests run where the C target
runner (usv-target) is not built, and in a network namespace of their own.

    python -m tests.dcp_slave FMU --host 127.0.0.1 --port 8151 --description slave.xml

writes the slave description (the FMU's inputs, outputs and parameters as Float64, Int32 and
String variables; resolution 1 ms, any number of ticks a step), prints its path, then one line
per state change, and serves one master: register, configuration, prepare, configure (the
FMU is initialised with the CFG_parameter values), run, stop, deregister, then it exits. In
RUNNING from STC_run's start time S it steps the FMU at S + n h: the newest inputs received,
doStep(n h, h), the outputs sent. Control PDUs out of sequence are NACKed with the expected
sequence id; datagrams it cannot use are counted and dropped.
"""
from __future__ import annotations

import argparse
import math
import socket
import struct
import sys
import time
import uuid as _uuid
from pathlib import Path
from xml.sax.saxutils import quoteattr

from orchestrator import fmi
from orchestrator.dcp import pdu

RESOLUTION = (1, 1000)  # s: the tick of the slave's clock
_TYPES = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int32", "String": "String"}
_CAUSALITY = {"input": "Input", "output": "Output", "parameter": "Parameter"}


def description_xml(md, host: str, port: int, slave_uuid: str) -> str:
    """The DCP slave description of the FMU's model description `md`."""
    rows = []
    for v in md.modelVariables:
        kind = _TYPES.get(fmi.value_kind(v))
        if v.causality not in _CAUSALITY or kind is None:
            continue
        start = f" start={quoteattr(str(v.start))}" if v.start is not None else ""
        steps = ' fixedSteps="false" minSteps="1" maxSteps="1000000"' if v.causality == "output" else ""
        variability = f' variability="{v.variability}"' if v.causality == "parameter" else ""
        rows.append(f'    <Variable name={quoteattr(v.name)} valueReference="{v.valueReference}"{variability}>'
                    f'<{_CAUSALITY[v.causality]}{steps}><{kind}{start}/></{_CAUSALITY[v.causality]}></Variable>')
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<dcpSlaveDescription dcpMajorVersion="1" dcpMinorVersion="0" dcpSlaveName={quoteattr(md.modelName)} uuid="{slave_uuid}">
  <OpMode><SoftRealTime/></OpMode>
  <TimeRes><Resolution numerator="{RESOLUTION[0]}" denominator="{RESOLUTION[1]}"/></TimeRes>
  <TransportProtocols><UDP_IPv4><Control host="{host}" port="{port}"/>
    <DAT_input_output host="{host}"><AvailablePort port="{port}"/></DAT_input_output></UDP_IPv4></TransportProtocols>
  <CapabilityFlags canAcceptConfigPdus="true"/>
  <Variables>
{chr(10).join(rows)}
  </Variables>
</dcpSlaveDescription>
"""


class Slave:
    """One DCP slave serving the FMU at `fmu_path` on (host, port)."""

    def __init__(self, fmu_path: Path, host: str, port: int):
        self.md = fmi.model_description(fmu_path)
        self.fmu_path = fmu_path
        self.by_vr = {v.valueReference: v for v in self.md.modelVariables}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.uuid = str(_uuid.uuid4())
        self.state = "ALIVE"
        self.master: tuple[str, int] | None = None
        self.expected_seq = 0
        self.id = 0
        self.inputs: dict[int, dict[int, tuple[int, int]]] = {}   # data id -> pos -> (vr, type id)
        self.outputs: dict[int, dict[int, int]] = {}              # data id -> pos -> vr
        self.targets: dict[int, tuple[str, int]] = {}
        self.steps: dict[int, int] = {}
        self.parameters: dict[str, object] = {}
        self.values: dict[int, object] = {}
        self.resolution = RESOLUTION
        self.dropped = 0
        self.start: float | None = None
        self.instance = None

    def notify(self, state: str) -> None:
        self.state = state
        print(state, flush=True)
        if self.master is not None:
            self.sock.sendto(bytes([pdu.NTF_STATE_CHANGED, self.id, pdu.STATE[state]]), self.master)

    def answer(self, data: bytes, sender) -> None:
        self.sock.sendto(data, sender)

    def serve(self) -> None:
        """Until deregistered."""
        n = 0
        while True:
            deadline = None
            if self.state == "RUNNING" and self.start is not None:
                deadline = self.start + n * self.period
            timeout = None if deadline is None else max(deadline - time.time(), 0.0)
            self.sock.settimeout(timeout)
            try:
                data, sender = self.sock.recvfrom(65507)
            except (TimeoutError, BlockingIOError):
                if self.instance is not None:
                    self.tick(n)
                n += 1
                continue
            if self.handle(data, sender) == "deregistered":
                return
            if self.state != "RUNNING":
                n = 0

    def tick(self, n: int) -> None:
        """Step n of RUNNING: the inputs received, doStep(n h, h), the outputs sent."""
        inst, h = self.instance, self.period
        values = {self.by_vr[vr].name: self.values[vr] for vr in self.values}
        if values:
            inst.set(**values)
        inst.do_step(n * h, h)
        for data_id, positions in self.outputs.items():
            variables = [self.by_vr[positions[p]] for p in sorted(positions)]
            payload = b"".join(pdu.pack_value(_TYPES[fmi.value_kind(v)], value)
                               for v, value in zip(variables, inst.get(*[v.name for v in variables])))
            self.sock.sendto(pdu.dat(self.out_seq.get(data_id, 0), data_id, payload), self.targets[data_id])
            self.out_seq[data_id] = self.out_seq.get(data_id, 0) + 1

    def handle(self, data: bytes, sender) -> str | None:
        if len(data) < 4:
            self.dropped += 1
            return None
        kind = data[0]
        if kind == pdu.DAT_INPUT_OUTPUT:
            data_id = struct.unpack_from("<H", data, 3)[0]
            offset = 5
            for pos in sorted(self.inputs.get(data_id, {})):
                vr, type_id = self.inputs[data_id][pos]
                fmt = next(f for t, f in pdu.DATA_TYPES.values() if t == type_id)
                self.values[vr] = struct.unpack_from("<" + fmt, data, offset)[0]
                offset += struct.calcsize(fmt)
            return None
        seq, receiver = struct.unpack_from("<HB", data, 1)
        if kind == pdu.STC_REGISTER:
            self.master, self.id, self.expected_seq = sender, receiver, (seq + 1) & 0xFFFF
            self.answer(struct.pack("<BHB", pdu.RSP_ACK, seq, self.id), sender)
            self.notify("CONFIGURATION")
            return None
        if sender != self.master:
            self.dropped += 1
            return None
        if seq != self.expected_seq:
            self.answer(struct.pack("<BHBHH", pdu.RSP_NACK, seq, self.id, self.expected_seq, pdu.INVALID_SEQUENCE_ID),
                        sender)
            return None
        self.expected_seq = (seq + 1) & 0xFFFF
        if kind == pdu.INF_STATE:
            self.answer(struct.pack("<BHBB", pdu.RSP_STATE_ACK, seq, self.id, pdu.STATE[self.state]), sender)
            return None
        self.answer(struct.pack("<BHB", pdu.RSP_ACK, seq, self.id), sender)
        return self.control(kind, data)

    def control(self, kind: int, data: bytes) -> str | None:
        if kind == pdu.CFG_TIME_RES:
            self.resolution = struct.unpack_from("<II", data, 4)
        elif kind == pdu.CFG_STEPS:
            steps, data_id = struct.unpack_from("<IH", data, 4)
            self.steps[data_id] = steps
        elif kind == pdu.CFG_INPUT:
            data_id, pos, vr, type_id = struct.unpack_from("<HHQB", data, 4)
            self.inputs.setdefault(data_id, {})[pos] = (vr, type_id)
        elif kind == pdu.CFG_OUTPUT:
            data_id, pos, vr = struct.unpack_from("<HHQ", data, 4)
            self.outputs.setdefault(data_id, {})[pos] = vr
        elif kind == pdu.CFG_TARGET_NETWORK_INFORMATION:
            data_id, _, port, address = struct.unpack_from("<HBHI", data, 4)
            self.targets[data_id] = (socket.inet_ntoa(address.to_bytes(4, "big")), port)
        elif kind == pdu.CFG_PARAMETER:
            vr, type_id = struct.unpack_from("<QB", data, 4)
            if type_id == pdu.DATA_TYPES["String"][0]:
                length = struct.unpack_from("<I", data, 13)[0]
                value = data[17:17 + length].decode()
            else:
                fmt = next(f for t, f in pdu.DATA_TYPES.values() if t == type_id)
                value = struct.unpack_from("<" + fmt, data, 13)[0]
            self.parameters[self.by_vr[vr].name] = value
        elif kind == pdu.STC_PREPARE:
            self.notify("PREPARING")
            self.notify("PREPARED")
        elif kind == pdu.STC_CONFIGURE:
            self.notify("CONFIGURING")
            self.period = max(self.steps.values(), default=1) * self.resolution[0] / self.resolution[1]
            self.out_seq: dict[int, int] = {}
            self.instance = fmi.Instance(self.fmu_path, "slave")
            self.instance.initialize(0.0, **self.parameters)
            self.notify("CONFIGURED")
        elif kind == pdu.STC_RUN:
            start = struct.unpack_from("<q", data, 5)[0]
            if self.state == "CONFIGURED":
                self.notify("SYNCHRONIZING")
                self.notify("SYNCHRONIZED")
            else:
                self.start = float(start) if start else math.floor(time.time())
                self.notify("RUNNING")
        elif kind == pdu.STC_STOP:
            self.notify("STOPPING")
            if self.instance is not None:
                self.instance.close()
                self.instance = None
            self.notify("STOPPED")
        elif kind == pdu.STC_DEREGISTER:
            self.notify("ALIVE")
            return "deregistered"
        return None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("fmu", type=Path)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--description", type=Path, required=True)
    args = parser.parse_args(argv)
    slave = Slave(args.fmu, args.host, args.port)
    args.description.write_text(description_xml(slave.md, args.host, args.port, slave.uuid))
    print(args.description, flush=True)
    slave.serve()
    sys.exit(0)


if __name__ == "__main__":
    main()
