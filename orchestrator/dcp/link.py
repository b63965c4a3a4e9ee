"""The master's end of a DCP link over UDP/IPv4: one socket for control and data (so the
slave answers where its data goes), control requests with bounded, retried waits, and the
counters of what arrived that the master could not use.

Every wait has a deadline: `Link.receive(deadline)` returns None when it passes. A datagram
from another address than the slave's, or one that is no PDU (pdu.PduError), is counted in
`foreign` or `malformed` and dropped.
"""
from __future__ import annotations

import socket
import struct
import time
from collections import deque
from collections.abc import Callable

from orchestrator.dcp import pdu
from orchestrator.errors import FMUError

MAX_DATAGRAM = 65507
MAX_WAIT = 0.05  # s, the longest single wait on the socket
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux's value where Python does not name it
_ANCILLARY = socket.CMSG_SPACE(16)


class Link:
    """A UDP socket talking to the DCP slave at (host, port) as master, with its own control
    sequence numbers (`next_seq`). `log` keeps the last lines of what happened."""

    def __init__(self, host: str, port: int, name: str, clock: Callable[[], float] = time.perf_counter):
        self.slave = (host, port)
        self.name = name
        self.clock = clock
        self.log: deque[str] = deque(maxlen=50)
        self.foreign = self.malformed = 0
        self.next_seq = 0
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.connect(self.slave)  # no datagram is sent: the kernel picks the route's local address
            local = probe.getsockname()[0]
        except OSError as exc:
            raise FMUError(f"remote unit {name!r}: no route to the DCP slave at {host}:{port} ({exc}): check the "
                           "address in `remote` and that the target's network is up") from None
        finally:
            probe.close()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind((local, 0))
        self.arrival = 0.0  # clock time the last PDU `receive` returned reached the socket
        self.address = self.sock.getsockname()  # (host, port) the slave sends to

    def close(self) -> None:
        self.sock.close()

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.slave)
        except OSError as exc:  # e.g. ICMP unreachable reported on a later send
            self.log.append(f"send failed: {exc}")

    def seq(self) -> int:
        """The sequence number of the next control PDU (DCP 1.0 sec. 5.2: consecutive per sender)."""
        seq = self.next_seq
        self.next_seq = (self.next_seq + 1) & 0xFFFF
        return seq

    def receive(self, deadline: float) -> pdu.Pdu | None:
        """The next PDU from the slave that arrives before `deadline` (clock time), else None."""
        while True:
            remaining = deadline - self.clock()
            if remaining <= 0:
                self.sock.setblocking(False)
            else:  # in slices: the kernel lets a long poll overshoot by 0.1 %, 0.5 % for a niced process
                self.sock.settimeout(min(remaining, MAX_WAIT))
            try:
                data, ancillary, _, sender = self.sock.recvmsg(MAX_DATAGRAM, _ANCILLARY)
            except (TimeoutError, BlockingIOError, InterruptedError):
                if remaining > MAX_WAIT:
                    continue
                return None
            except ConnectionRefusedError:  # ICMP port unreachable of an earlier send: nobody listens yet
                self.log.append(f"{self.slave[0]}:{self.slave[1]} refused a datagram (no slave listening)")
                if remaining <= 0:
                    return None
                continue
            if sender != self.slave:
                self.foreign += 1
                continue
            self.arrival = self._arrival(ancillary)
            try:
                return pdu.decode(data)
            except pdu.PduError as exc:
                self.malformed += 1
                self.log.append(f"dropped a datagram: {exc}")

    def _arrival(self, ancillary: list) -> float:
        """When the datagram reached the socket, on `clock`: the kernel's receive time stamp
        (SO_TIMESTAMPNS), so a datagram read late is timed when it came; now if there is none."""
        now = self.clock()
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                seconds, nanoseconds = struct.unpack_from("@qq", data)
                return now - max(time.time() - (seconds + nanoseconds * 1e-9), 0.0)
        return now

    def request(self, build: Callable[[int], bytes], what: str, timeout: float, attempts: int = 5,
                on_other: Callable[[pdu.Pdu], None] = lambda p: None) -> pdu.Pdu:
        """Send the control PDU `build(seq)` and wait for its RSP (ack, state ack, error ack),
        resending it up to `attempts` times, `timeout` s apart. A NACK for a lost ack (the slave
        already took this seq: INVALID_SEQUENCE_ID expecting the next one) counts as the ack;
        a NACK for a lost request resends with the sequence number the slave expects; any other
        NACK is an FMUError naming the PDU and the error. PDUs of other kinds go to `on_other`."""
        seq = self.seq()
        for _ in range(attempts):
            self.send(build(seq))
            deadline = self.clock() + timeout
            while (answer := self.receive(deadline)) is not None:
                if answer.type_id not in (pdu.RSP_ACK, pdu.RSP_NACK, pdu.RSP_STATE_ACK, pdu.RSP_ERROR_ACK):
                    on_other(answer)
                    continue
                if answer.seq != seq:
                    continue  # the answer to an earlier attempt or request
                if answer.type_id != pdu.RSP_NACK:
                    self.log.append(f"{what}: {pdu.describe(answer)}")
                    return answer
                if answer.error == pdu.INVALID_SEQUENCE_ID and answer.exp_seq == (seq + 1) & 0xFFFF:
                    self.log.append(f"{what}: already taken (its ack was lost)")
                    return answer
                if answer.error == pdu.INVALID_SEQUENCE_ID:
                    seq, self.next_seq = answer.exp_seq, (answer.exp_seq + 1) & 0xFFFF
                    break
                raise FMUError(f"remote unit {self.name!r}: the DCP slave at {self.slave[0]}:{self.slave[1]} refused "
                               f"{what} with {pdu.ERRORS.get(answer.error, hex(answer.error))}; link log:\n  "
                               + self.log_text())
        raise FMUError(f"remote unit {self.name!r}: no answer to {what} from the DCP slave at "
                       f"{self.slave[0]}:{self.slave[1]} after {attempts} attempts {timeout:g} s apart: start the "
                       f"target first (docs/hil.md) and check its address and port; link log:\n  " + self.log_text())

    def log_text(self) -> str:
        return "\n  ".join(self.log) or "(nothing logged)"
