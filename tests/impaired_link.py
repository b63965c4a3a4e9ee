"""A real impaired link for the remote tests: a network namespace of the test's own, joined to
this one by a veth pair (10.213.N.1/30 here, 10.213.N.2/30 there, N from the process id), its
datagrams delayed, jittered or lost in the kernel's path on either end.

The impairment is `tc qdisc ... netem` where the kernel has it (sch_netem). Where it has not
(CONFIG_NET_SCH_NETEM unset, as in some container kernels) the same is done in netfilter: an
iptables NFQUEUE rule hands the link's UDP datagrams to a queue, and a process of this module
(`python -m tests.impaired_link QUEUE DELAY JITTER LOSS SEED`) gives each its verdict after the
delay drawn for it (uniform in DELAY +- JITTER, s), or drops it (probability LOSS), over
NETLINK_NETFILTER by hand (nfnetlink_queue: the kernel's own protocol). `Namespace` removes
everything it made, also when the test fails.
"""
from __future__ import annotations

import heapq
import os
import random
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator

NFNL_SUBSYS_QUEUE, NFQNL_MSG_PACKET, NFQNL_MSG_VERDICT, NFQNL_MSG_CONFIG = 3, 0, 1, 2
NFQA_CFG_CMD, NFQA_CFG_PARAMS, NFQA_PACKET_HDR, NFQA_VERDICT_HDR = 1, 2, 1, 2
NFQNL_CFG_CMD_BIND, NFQNL_COPY_META = 1, 1
NF_DROP, NF_ACCEPT = 0, 1
NLM_F_REQUEST = 1
NETLINK_NETFILTER = 12


def _run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def netem_available() -> bool:
    """Whether the kernel takes a netem qdisc (tried on a dummy device of a namespace of its own)."""
    name = f"usvnetem{os.getpid()}"
    try:
        _run("ip", "netns", "add", name)
        _run("ip", "-n", name, "link", "set", "lo", "up")
        return subprocess.run(["ip", "netns", "exec", name, "tc", "qdisc", "add", "dev", "lo", "root", "netem",
                               "delay", "1ms"], capture_output=True).returncode == 0
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


class Namespace:
    """The namespace and the veth pair; `host`/`target` are the addresses on either end."""

    def __init__(self):
        n = os.getpid() % 250 + 1
        self.name = f"usvt{os.getpid()}"
        self.here, self.there = f"usvh{os.getpid()}"[:15], f"usvp{os.getpid()}"[:15]
        self.host, self.target = f"10.213.{n}.1", f"10.213.{n}.2"
        self.netem = netem_available()
        self.queues: list[subprocess.Popen] = []
        self.rules: list[tuple[str | None, list[str]]] = []

    def __enter__(self) -> Namespace:
        try:
            _run("ip", "netns", "add", self.name)
            _run("ip", "link", "add", self.here, "type", "veth", "peer", "name", self.there)
            _run("ip", "link", "set", self.there, "netns", self.name)
            _run("ip", "addr", "add", f"{self.host}/30", "dev", self.here)
            _run("ip", "link", "set", self.here, "up")
            _run("ip", "-n", self.name, "addr", "add", f"{self.target}/30", "dev", self.there)
            _run("ip", "-n", self.name, "link", "set", self.there, "up")
            _run("ip", "-n", self.name, "link", "set", "lo", "up")
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        for proc in self.queues:
            proc.kill()
            proc.wait(timeout=10)
        for netns, rule in self.rules:
            subprocess.run([*self.prefix(netns), "iptables", "-D", *rule], capture_output=True)
        subprocess.run(["ip", "link", "delete", self.here], capture_output=True)
        subprocess.run(["ip", "netns", "delete", self.name], capture_output=True)

    def prefix(self, netns: str | None) -> list[str]:
        """The command prefix that runs a command in `netns` (None: here)."""
        return ["ip", "netns", "exec", netns] if netns else []

    @property
    def inside(self) -> tuple[str, ...]:
        """The prefix of a command to run in the namespace (the target's side)."""
        return tuple(self.prefix(self.name))

    def impair(self, towards_target: bool, delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0,
               seed: int = 2022) -> str:
        """Impair the datagrams leaving towards the target (True) or towards here (False): delay
        and jitter in s, loss a probability. Returns what does it ("netem" or "nfqueue")."""
        netns, device = (None, self.here) if towards_target else (self.name, self.there)
        if self.netem:
            args = ["delay", f"{delay * 1e3:g}ms"] + ([f"{jitter * 1e3:g}ms"] if jitter else [])
            args += ["loss", f"{loss * 100:g}%"] if loss else []
            _run(*self.prefix(netns), "tc", "qdisc", "add", "dev", device, "root", "netem", *args)
            return "netem"
        queue = 10_000 + (os.getpid() % 10_000) * 4 + len(self.queues)  # per process: queues of the root namespace
        proc = subprocess.Popen([*self.prefix(netns), sys.executable, "-m", "tests.impaired_link", str(queue),
                                 repr(delay), repr(jitter), repr(loss), str(seed)],
                                cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                stdout=subprocess.PIPE, text=True)
        self.queues.append(proc)
        assert proc.stdout.readline().strip() == "bound", "the NFQUEUE emulator did not start"
        rule = ["OUTPUT", "-o", device, "-p", "udp", "-j", "NFQUEUE", "--queue-num", str(queue)]
        _run(*self.prefix(netns), "iptables", "-A", *rule)
        self.rules.append((netns, rule))
        return "nfqueue"


# ---- the NFQUEUE emulator ------------------------------------------------------------------

def _attr(kind: int, payload: bytes) -> bytes:
    data = struct.pack("=HH", 4 + len(payload), kind) + payload
    return data + b"\0" * (-len(data) % 4)


def _message(kind: int, queue: int, attrs: bytes, seq: int = 0) -> bytes:
    body = struct.pack("=BBH", socket.AF_UNSPEC, 0, socket.htons(queue)) + attrs
    return struct.pack("=IHHII", 16 + len(body), (NFNL_SUBSYS_QUEUE << 8) | kind, NLM_F_REQUEST, seq, 0) + body


def _packet_ids(data: bytes) -> Iterator[int]:
    """The packet ids of the NFQNL_MSG_PACKET messages in one netlink read."""
    offset = 0
    while offset + 16 <= len(data):
        length, kind = struct.unpack_from("=IH", data, offset)
        if length < 16:
            return
        if kind == (NFNL_SUBSYS_QUEUE << 8) | NFQNL_MSG_PACKET:
            at = offset + 20
            while at + 4 <= offset + length:
                alen, atype = struct.unpack_from("=HH", data, at)
                if atype & 0x7FFF == NFQA_PACKET_HDR:
                    yield struct.unpack_from("!I", data, at + 4)[0]
                at += (alen + 3) & ~3
                if alen < 4:
                    break
        offset += (length + 3) & ~3


def serve(queue: int, delay: float, jitter: float, loss: float, seed: int) -> None:
    """Bind NFQUEUE `queue` and give each packet its verdict `delay +- jitter` s after it came
    (in the order of those times), or drop it with probability `loss`; until killed."""
    rng = random.Random(seed)
    sock = socket.socket(socket.AF_NETLINK, socket.SOCK_RAW, NETLINK_NETFILTER)
    sock.bind((0, 0))
    sock.send(_message(NFQNL_MSG_CONFIG, queue, _attr(NFQA_CFG_CMD, struct.pack("!BBH", NFQNL_CFG_CMD_BIND, 0, 0))))
    sock.send(_message(NFQNL_MSG_CONFIG, queue, _attr(NFQA_CFG_PARAMS, struct.pack("!IB", 0, NFQNL_COPY_META))))
    print("bound", flush=True)
    pending: list[tuple[float, int]] = []
    while True:
        timeout = max(pending[0][0] - time.monotonic(), 0.0) if pending else None
        sock.settimeout(timeout)
        try:
            data = sock.recv(65536)
        except (TimeoutError, BlockingIOError):
            data = b""
        now = time.monotonic()
        for packet in _packet_ids(data):
            if rng.random() < loss:
                sock.send(_message(NFQNL_MSG_VERDICT, queue, _attr(NFQA_VERDICT_HDR, struct.pack("!II", NF_DROP, packet))))
            else:
                heapq.heappush(pending, (now + max(delay + rng.uniform(-jitter, jitter), 0.0), packet))
        while pending and pending[0][0] <= time.monotonic():
            packet = heapq.heappop(pending)[1]
            sock.send(_message(NFQNL_MSG_VERDICT, queue, _attr(NFQA_VERDICT_HDR, struct.pack("!II", NF_ACCEPT, packet))))


if __name__ == "__main__":
    queue, delay, jitter, loss, seed = sys.argv[1:6]
    serve(int(queue), float(delay), float(jitter), float(loss), int(seed))
