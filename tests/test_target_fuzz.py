"""usv-target under bad datagrams: a few thousand random and mutated PDUs, from the master's own
socket and from a foreign one, while configured and while running; each is counted and dropped
(or, for a control PDU of the master with a wrong sequence id, refused with RSP_nack), the
target stays up, and then still runs a correct lock-step exchange with the FMU's commands; the
same with the target built with AddressSanitizer and UBSan, which must find nothing."""
from __future__ import annotations

import random
import re
import socket
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from optional_tools import require
from target_master import (CONTROLLER_FMU, DAT_INPUT_OUTPUT, IN_ID, INF_STATE, MACHINE, NRT, ROOT, RSP_STATE_ACK,
                           STATES, STC_STOP, TARGET, Master, Target, case1_inputs, reference)

VALID_TYPES = (*range(0x01, 0x0B), *range(0x20, 0x2C), 0x80, 0x81, 0x82, 0xF0, 0xF1)


def valid_pdus(master: Master) -> list[bytes]:
    """Well-formed PDUs of every kind a master sends, with the master's next sequence id."""
    seq, uuid = master.seq + 1, master.target.description.uuid
    return [
        struct.pack("<BHBB16sBBB", 0x01, seq, 1, 0, uuid, NRT, 1, 0),
        *(struct.pack("<BHBB", kind, seq, 1, state) for kind in (2, 3, 4, 5, 8, 9, 10) for state in (1, 5, 11)),
        struct.pack("<BHBBq", 0x06, seq, 1, 5, 0), struct.pack("<BHBBI", 0x07, seq, 1, 11, 100),
        struct.pack("<BHBII", 0x20, seq, 1, 1, 1000), struct.pack("<BHBIH", 0x21, seq, 1, 100, 2),
        struct.pack("<BHBHHQB", 0x22, seq, 1, 1, 0, 0, 9), struct.pack("<BHBHHQ", 0x23, seq, 1, 2, 0, 6),
        struct.pack("<BHB", 0x24, seq, 1), struct.pack("<BHBHBHI", 0x25, seq, 1, 2, 0, 5000, 0x7F000001),
        struct.pack("<BHBHBH", 0x26, seq, 1, 1, 0, master.target.port),
        struct.pack("<BHBQB", 0x27, seq, 1, 22, 9) + struct.pack("<d", 0.5),
        struct.pack("<BHBHB", 0x2B, seq, 1, 2, 0), struct.pack("<BHB", 0x80, seq, 1),
        struct.pack("<BHH", DAT_INPUT_OUTPUT, 7, IN_ID) + struct.pack("<6d", *range(6)),
    ]


def mutate(rng: random.Random, pdu: bytes, master_seq: int) -> bytes:
    """A damaged copy of pdu, its sequence id moved off the master's next: truncated, extended,
    bytes flipped, or only that."""
    data = bytearray(pdu)
    struct.pack_into("<H", data, 1, (master_seq + rng.randrange(2, 30000)) % 65536)
    kind = rng.randrange(4)
    if kind == 0:
        return bytes(data[:rng.randrange(len(data))])
    if kind == 1:
        return bytes(data + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 9))))
    if kind == 2:
        for _ in range(rng.randrange(1, 4)):
            data[rng.randrange(3, len(data))] ^= 1 << rng.randrange(8)  # not the type or the sequence id
    return bytes(data)


def obeyable(datagram: bytes, master: Master, alive: bool) -> bool:
    """Whether the target could obey (or answer) this datagram: a control PDU with the master's next
    sequence id, a well-formed input PDU, or, while ALIVE (no sequence ids yet), a well-formed
    STC_register, INF_state or INF_error."""
    if len(datagram) < 3:
        return False
    if datagram[0] == DAT_INPUT_OUTPUT:
        return len(datagram) == 53 and datagram[3:5] == struct.pack("<H", IN_ID)
    if alive and datagram[0] in (0x01, INF_STATE, INF_STATE + 1):
        return len(datagram) == (24 if datagram[0] == 0x01 else 4)
    return struct.unpack_from("<H", datagram, 1)[0] == (master.seq + 1) % 65536


def barrage(rng: random.Random, master: Master, foreign: socket.socket, n: int, alive: bool = False) -> int:
    """Up to n bad datagrams, random bytes and mutated valid PDUs, half from each socket; the number sent."""
    pdus, sent = valid_pdus(master), 0
    for i in range(n):
        if rng.random() < 0.4:
            datagram = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 40)))
        else:
            datagram = mutate(rng, rng.choice(pdus), master.seq)
        if obeyable(datagram, master, alive):
            continue
        (foreign.sendto(datagram, master.address) if i % 2 else master.send_raw(datagram))
        sent += 1
        if i % 100 == 99:
            # a barrier: the target answers INF_state after every datagram before it, so no socket
            # buffer overflows (a datagram lost there would be neither dropped nor counted)
            master.request(struct.pack("<B", 1), INF_STATE)
    return sent


@pytest.fixture(params=["plain", "sanitized"])
def binary(request, tmp_path_factory):
    """The target as `make` builds it, and built with AddressSanitizer and UBSan (errors fatal)."""
    if request.param == "plain":
        return TARGET[MACHINE]
    require("sanitizers", module_level=False)
    import fmpy
    out = tmp_path_factory.mktemp("asan") / "usv-target"
    sources = sorted(str(p) for p in (ROOT / "target").glob("*.c"))
    subprocess.run(["cc", "-std=c11", "-O1", "-g", "-fno-omit-frame-pointer", "-fsanitize=address,undefined",
                    "-fno-sanitize-recover=undefined", "-Wall", "-Wextra", "-Werror",
                    "-I", str(Path(fmpy.__file__).parent / "c-code"), "-o", str(out), *sources, "-ldl"], check=True)
    return out


def test_thousands_of_bad_datagrams_are_dropped_and_the_target_still_works(binary):
    rng = random.Random(20221)
    inputs = case1_inputs(20)
    with Target(CONTROLLER_FMU[2], binary=binary) as target:
        master = Master(target)
        foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        foreign.bind(("127.0.0.1", 0))
        try:
            sent = barrage(rng, master, foreign, 1000, alive=True)  # ALIVE: nothing registered yet
            master.receive(0.3)
            master.register(NRT)
            sent += barrage(rng, master, foreign, 2000)  # CONFIGURATION
            master.receive(0.3)
            master.configure()
            sent += barrage(rng, master, foreign, 1500)  # CONFIGURED
            master.receive(0.3)
            master.nacks.clear()
            state = master.request(struct.pack("<B", 1), INF_STATE)
            assert state[0] == RSP_STATE_ACK and STATES[state[4]] == "CONFIGURED"
            got = master.run_nrt(inputs)
            sent += barrage(rng, master, foreign, 500)   # RUNNING
            master.receive(0.3)
            master.stc(STC_STOP, "RUNNING", until="STOPPED")
        finally:
            foreign.close()
        assert target.process.poll() is None, f"the target died: {target.stderr[-20:]}"
        code = target.stop()
        report = next(line for line in reversed(target.stderr) if "dropped: " in line)
    assert code == 0, target.stderr[-30:]  # (sanitized: no error, no leak)
    assert np.max(np.abs(got - reference(CONTROLLER_FMU[2], inputs))) <= 1e-12
    dropped = report.split("dropped: ")[1].split(";")[0]   # "short 3, unknown type 5, ..."
    counts = {m.group(1).strip(): int(m.group(2)) for m in re.finditer(r"([a-z ]+) (\d+)", dropped)}
    for kind in ("short", "unknown type", "bad length", "foreign sender", "wrong sequence"):
        assert counts[kind] > 0, (kind, report)
    assert sent > 4500
    # every bad datagram is counted once: dropped, or (the master's, with a wrong sequence id) refused
    assert sum(counts.values()) == sent, report
