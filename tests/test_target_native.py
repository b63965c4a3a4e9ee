"""usv-target as a native program: valgrind-clean over a short session with bad datagrams
(memcheck: no error, nothing definitely lost), and the aarch64 build under qemu-aarch64 hosting
the aarch64 binary of the native controller FMU, giving the x86-64 target's commands."""
from __future__ import annotations

import os
import re
import subprocess

import numpy as np
import pytest
from target_master import (CONTROLLER_FMU, MACHINE, NRT, TARGET, Master, Target, case1_inputs)

CROSS, QEMU = "aarch64-linux-gnu-gcc", "qemu-aarch64"


def session(target: Target, steps: int) -> np.ndarray:
    master = Master(target)
    master.send_raw(b"\x01\x00")                       # short
    master.send_raw(bytes([0x55]) + bytes(10))         # unknown type
    master.register(NRT)
    master.send_raw(bytes([0x03, 0x00, 0x00, 1, 1]))   # a wrong sequence id: RSP_nack
    master.configure()
    rows = master.run_nrt(case1_inputs(steps))
    master.stop_and_deregister()
    master.close()
    return rows


@pytest.mark.needs("valgrind")
@pytest.mark.parametrize("version", [2, 3])
def test_a_session_under_valgrind_is_clean(version):
    wrapper = ["valgrind", "--error-exitcode=99", "--leak-check=full", "--errors-for-leak-kinds=definite"]
    with Target(CONTROLLER_FMU[version], wrapper=wrapper, once=True) as target:
        rows = session(target, 5)
        code = target.wait(timeout=120)  # --once: exits after STC_deregister
    log = "\n".join(target.stderr)
    assert code == 0, log[-3000:]
    assert re.search(r"ERROR SUMMARY: 0 errors", log), log[-3000:]
    assert "definitely lost: 0 bytes" in log or "no leaks are possible" in log, log[-3000:]
    assert rows.shape == (5, 6) and np.all(np.isfinite(rows))


@pytest.fixture(scope="module")
def sysroot() -> str:
    """Where qemu finds the aarch64 libc (the cross compiler's sysroot)."""
    libc = subprocess.run([CROSS, "-print-file-name=libc.so.6"], capture_output=True, text=True, check=True).stdout
    return os.path.dirname(os.path.dirname(os.path.realpath(libc.strip())))


@pytest.mark.needs("aarch64")
@pytest.mark.parametrize("version", [2, 3])
def test_the_aarch64_target_under_qemu_gives_the_x86_64_commands(sysroot, version):
    assert TARGET["aarch64"].exists(), "the aarch64 usv-target is not built: run `make target` (with the cross compiler)"
    with Target(CONTROLLER_FMU[version], arch="aarch64", wrapper=[QEMU, "-L", sysroot]) as target:
        arm = session(target, 30)
    with Target(CONTROLLER_FMU[version], arch=MACHINE) as target:
        native = session(target, 30)
    assert arm.shape == native.shape == (30, 6)
    # the FMU's code is built with -ffp-contract=off: only libm's sin, cos, atan2 could differ
    assert np.max(np.abs(arm - native) / np.maximum(np.abs(native), 1.0)) <= 1e-9
    assert np.max(np.abs(arm[:, 0])) > 1.0
