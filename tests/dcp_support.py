"""What the remote tests share: a DCP slave process started and always stopped (`slave`),
a free UDP port, and DCPLib's example slave built once into build/dcplib (`dcplib_slave`)."""
from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DCPLIB_SRC_ENV = "DCPLIB_SRC"
DCPLIB_BUILD = REPO / "build" / "dcplib"


def dcplib_source() -> Path:
    """DCPLib's sources: $DCPLIB_SRC, else ../shared/vendor/DCPLib next to the repository."""
    return Path(os.environ.get(DCPLIB_SRC_ENV) or REPO.parent / "shared" / "vendor" / "DCPLib")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def slave(fmu: Path, port: int, description: Path, host: str = "127.0.0.1",
          prefix: tuple[str, ...] = ()) -> Iterator[subprocess.Popen]:
    """tests/dcp_slave.py serving `fmu` on (host, port) (under `prefix`, e.g. `ip netns exec NS`),
    its slave description written to `description`; killed at the end, also on failure."""
    proc = subprocess.Popen([*prefix, sys.executable, "-m", "tests.dcp_slave", str(fmu), "--host", host,
                             "--port", str(port), "--description", str(description)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        first = proc.stdout.readline().strip()  # the description's path, once it is written
        assert first == str(description), f"the slave did not start: {first}{proc.stdout.read() if proc.poll() else ''}"
        yield proc
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()


def remote_table(path: Path, address: str, description: Path, strip_delays: bool = False, **entry) -> dict:
    """The TOML table of the scenario at `path` with its controller a remote unit at `address`
    (host:port) described by `description` (entry: more keys of the remote entry); with
    strip_delays, its [[links]] without delay and jitter (the network's take their place)."""
    import tomllib
    table = tomllib.loads(path.read_text())
    table["fmus"] = [{k: v for k, v in f.items() if k != "fmu"} | {"remote": f"dcp://{address}",
                                                                    "slave_description": str(description), **entry}
                     if f["name"] == "controller" else f for f in table["fmus"]]
    if strip_delays:
        table["links"] = [{k: v for k, v in link.items() if k not in ("delay", "jitter")}
                          for link in table.get("links", [])]
    return table


def dcplib_slave() -> Path:
    """DCPLib's example slave `dcpslave` (UDP 127.0.0.1:8080), built once into build/dcplib
    (cmake; a lock keeps two test processes from building it at once)."""
    exe = DCPLIB_BUILD / "slave" / "dcpslave"
    DCPLIB_BUILD.mkdir(parents=True, exist_ok=True)
    with open(DCPLIB_BUILD / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not exe.exists():
            src, prefix = dcplib_source(), DCPLIB_BUILD / "prefix"
            steps = [["cmake", "-S", str(src), "-B", str(DCPLIB_BUILD / "lib"), "-DCMAKE_BUILD_TYPE=Release",
                      f"-DCMAKE_INSTALL_PREFIX={prefix}"],
                     ["make", "-C", str(DCPLIB_BUILD / "lib"), "-j2", "install"],
                     ["cmake", "-S", str(src / "example" / "slave"), "-B", str(DCPLIB_BUILD / "slave"),
                      f"-DCMAKE_PREFIX_PATH={prefix}", "-DCMAKE_BUILD_TYPE=Release"],
                     ["make", "-C", str(DCPLIB_BUILD / "slave")]]
            for step in steps:
                subprocess.run(["nice", *step], check=True, capture_output=True)
    return exe
