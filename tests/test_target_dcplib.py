"""Interoperability: a master built on DCPLib (the Modelica Association's DCP implementation,
C++; tests/dcplib/master.cpp) reads usv-target's slave description with DCPLib's validating
reader, runs the target through configuration, initialisation and 300 lock-step steps, and gets
the commands of the same FMU stepped in-process by fmpy; and a soft real-time session of 200
steps of 20 ms on the target's clock.

DCPLib is header-only: it is configured and installed once into build/dcplib/ and reused while
its source path stays the same; the master is rebuilt by cmake when tests/dcplib/ changes. Times on
the 2-core machine shared with other jobs (load 12): DCPLib's configure and install 1 s
(build/dcplib/build_seconds), building the master 32 s wall, 12 s CPU (`time make -C
build/dcplib/master` from clean); a full `make` of DCPLib, which compiles only its own test
program, took 198 s wall (29 s CPU) and is skipped."""
from __future__ import annotations

import fcntl
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from optional_tools import dcplib_source, require
from target_master import (CONTROLLER_FMU, MACHINE, OUTPUTS, ROOT, TARGET, Target, case1_inputs, counters,
                           paced_period, free_port, reference)

CACHE = ROOT / "build" / "dcplib"


def _run(command: list[str], log: Path) -> None:
    with open(log, "w") as out:
        if subprocess.run(command, stdout=out, stderr=subprocess.STDOUT).returncode != 0:
            raise AssertionError(f"{' '.join(command)} failed; see {log}")


def build_dcplib() -> Path:
    """DCPLib installed into build/dcplib/install (built there at most once per source path)."""
    source = dcplib_source()
    install, build, stamp = CACHE / "install", CACHE / "build", CACHE / "install" / ".source"
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if stamp.exists() and stamp.read_text() == source:
            return install
        start = time.monotonic()
        _run(["cmake", "-S", source, "-B", str(build), "-DCMAKE_BUILD_TYPE=Release",
              f"-DCMAKE_INSTALL_PREFIX={install}"], CACHE / "configure.log")
        # DCPLib is header-only: installing needs no compilation (`make` would build only its own test program)
        _run(["cmake", "--install", str(build)], CACHE / "install.log")
        stamp.write_text(source)
        (CACHE / "build_seconds").write_text(f"{time.monotonic() - start:.0f}\n")
    return install


def build_master(install: Path) -> Path:
    folder = CACHE / "master"
    with open(CACHE / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        # no optimisation: a test tool, and -O2 triples the compile time of asio's and Xerces' templates
        _run(["cmake", "-S", str(ROOT / "tests" / "dcplib"), "-B", str(folder), f"-DCMAKE_PREFIX_PATH={install}"],
             CACHE / "master_configure.log")
        _run(["make", "-C", str(folder)], CACHE / "master_build.log")
    return folder / "dcplib_master"


@pytest.fixture(scope="module")
def dcplib_master() -> Path:
    require("dcplib", module_level=False)
    assert TARGET[MACHINE].exists(), "usv-target not built: run `make target`"
    return build_master(build_dcplib())


@pytest.mark.parametrize("version", [2, 3])
def test_a_dcplib_master_runs_the_target_and_gets_the_fmu_commands(dcplib_master, tmp_path, version):
    n = 300
    inputs = case1_inputs(n)
    np.savetxt(tmp_path / "inputs.csv", inputs, delimiter=",", fmt="%.17g")
    with Target(CONTROLLER_FMU[version]) as target:
        result = subprocess.run([str(dcplib_master), "nrt", str(target.description_path), str(free_port()),
                                 str(tmp_path / "inputs.csv"), str(tmp_path / "outputs.csv"), "100", *OUTPUTS],
                                capture_output=True, text=True, timeout=240)
        target.expect("state ALIVE", timeout=30)  # deregistered
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert f"dcplib master: {n} steps" in result.stdout
    got = np.loadtxt(tmp_path / "outputs.csv", delimiter=",")
    want = reference(CONTROLLER_FMU[version], inputs, initial=True)
    assert got.shape == want.shape == (n + 1, len(OUTPUTS))
    # the same binary, inputs and communication points: equal to the last bit on one machine
    assert np.max(np.abs(got - want)) <= 1e-12
    assert np.max(np.abs(got[1:, 0])) > 1.0
    states = [line.split()[1] for line in target.stdout if line.startswith("state ")]
    assert ["CONFIGURED", "INITIALIZING", "INITIALIZED", "SENDING_I", "CONFIGURED"] == states[5:10]


def test_a_dcplib_master_runs_the_target_in_soft_real_time(dcplib_master, tmp_path):
    n, period = 200, 0.02
    state = case1_inputs(1)
    np.savetxt(tmp_path / "inputs.csv", np.repeat(state, n, axis=0), delimiter=",", fmt="%.17g")
    with Target(CONTROLLER_FMU[2]) as target:
        result = subprocess.run([str(dcplib_master), "srt", str(target.description_path), str(free_port()),
                                 str(tmp_path / "inputs.csv"), str(tmp_path / "outputs.csv"), "20", *OUTPUTS],
                                capture_output=True, text=True, timeout=120)
        target.expect("state ALIVE", timeout=30)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    rows = np.loadtxt(tmp_path / "outputs.csv", delimiter=",")
    got, arrivals = rows[:, :-1], rows[1:, -1]
    want = reference(CONTROLLER_FMU[2], np.repeat(state, n, axis=0), steps=20, initial=True)
    assert got.shape == want.shape == (n + 1, len(OUTPUTS))
    assert np.max(np.abs(got - want)) <= 1e-12
    # on the target's clock, never faster: the outputs arrive a period apart (the slope: robust to a late reception)
    assert paced_period(arrivals) >= 0.99 * period
    assert counters(target)["steps"] >= n
