"""What the remote tests share: a DCP slave process started and always stopped (`slave`),
a scenario table with its controller remote (`remote_table`), and DCPLib's
example slave built once into build/dcplib (`dcplib_slave`)."""
from __future__ import annotations

import contextlib
import fcntl
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from optional_tools import dcplib_source

REPO = Path(__file__).resolve().parents[1]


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


@contextlib.contextmanager
def target(fmu: Path, port: int, description: Path, host: str = "127.0.0.1",
           prefix: tuple[str, ...] = ()) -> Iterator[Path]:
    """usv-target (build/target/<machine>/usv-target) serving `fmu` on (host, port) under
    `prefix`; yields its slave description, written to `description`. Killed at the end, also on
    failure."""
    from target_master import MACHINE, TARGET  # noqa: PLC0415
    proc = subprocess.Popen([*prefix, str(TARGET[MACHINE]), str(fmu), "--port", str(port), "--host", host,
                             "--description", str(description), "--once"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        while "state ALIVE" not in (line := proc.stdout.readline()):
            lines.append(line)
            assert line, f"usv-target did not start: {''.join(lines)}"
        yield description
    finally:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()


def remote_table(path: Path, address: str, description: Path, strip_delays: bool = False, **entry) -> dict:
    """The TOML table of the scenario at `path` with its controller a remote unit at `address`
    (host:port) described by `description` (entry: more keys of the remote entry), a choice
    given by name set by its String companion (`method` = "best": `method_name`; DCP has no
    Enumeration); with strip_delays, its [[links]] without delay and jitter (the network's take
    their place)."""
    import tomllib

    from orchestrator.dcp.description import read_slave_description
    table = tomllib.loads(path.read_text())
    types = {v.name: v.type for v in read_slave_description(description).modelVariables}

    def named(name: str, value) -> str:
        return f"{name}_name" if isinstance(value, str) and types.get(name) != "String" and \
            types.get(f"{name}_name") == "String" else name

    table["fmus"] = [{k: v for k, v in f.items() if k not in ("fmu", "parameters")}
                     | {"remote": f"dcp://{address}", "slave_description": str(description), **entry,
                        "parameters": {named(k, v): v for k, v in f.get("parameters", {}).items()}}
                     if f["name"] == "controller" else f for f in table["fmus"]]
    for variant in table.get("variants", {}).values():
        if isinstance(variant.get("controller"), dict):
            variant["controller"] = {named(k, v): v for k, v in variant["controller"].items()}
    if strip_delays:
        table["links"] = [{k: v for k, v in link.items() if k not in ("delay", "jitter")}
                          for link in table.get("links", [])]
    return table


def dcplib_slave() -> Path:
    """DCPLib's example slave `dcpslave` (UDP 127.0.0.1:8080), built once into
    build/dcplib/slave against the DCPLib install of tests/test_target_dcplib.py."""
    from test_target_dcplib import CACHE, _run, build_dcplib  # noqa: PLC0415
    install = build_dcplib()
    folder = CACHE / "slave"
    with open(CACHE / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (folder / "dcpslave").exists():
            _run(["cmake", "-S", str(Path(dcplib_source()) / "example" / "slave"), "-B", str(folder),
                  f"-DCMAKE_PREFIX_PATH={install}"], CACHE / "slave_configure.log")
            _run(["nice", "make", "-C", str(folder)], CACHE / "slave_build.log")
    return folder / "dcpslave"
