"""Both native FMUs carry an aarch64-linux binary (cross-compiled by `make fmus` with Debian's
crossbuild-essential-arm64), and the native host built for aarch64 runs the closed loop of
Case II under qemu-aarch64 with the x86-64 run's numbers to 1e-9 relative. Our code is compiled
with -ffp-contract=off on both (GCC fuses multiply-adds on aarch64 by default), so only the C
libraries' sin, cos, exp, atan2 could differ; on the machine this was written on the two runs
were bit for bit equal."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from optional_tools import require
from test_native_closed_loop import compile_host, libraries, rows, run

CROSS, QEMU = "aarch64-linux-gnu-gcc", "qemu-aarch64"
PLATFORM = "aarch64-linux"


@pytest.fixture(scope="module")
def toolchain() -> tuple[str, Path]:
    """(cross compiler, its sysroot, where qemu finds the aarch64 libc)."""
    require("aarch64", module_level=False)
    libc = subprocess.run([CROSS, "-print-file-name=libc.so.6"], capture_output=True, text=True, check=True).stdout
    return CROSS, Path(libc.strip()).resolve().parent.parent


@pytest.mark.parametrize("version", [2, 3])
def test_both_fmus_carry_an_aarch64_binary_that_links_only_libc_and_libm(toolchain, version):
    for name, (library, _, _) in libraries(PLATFORM)[version].items():
        header = subprocess.run(["readelf", "-hd", library], capture_output=True, text=True, check=True).stdout
        assert "AArch64" in header, name
        needed = {line.split("[")[1].split("]")[0] for line in header.splitlines() if "(NEEDED)" in line}
        assert needed <= {"libc.so.6", "libm.so.6"}, (name, needed)


@pytest.mark.parametrize("version", [2, 3])
def test_case_II_under_qemu_gives_the_x86_64_run(toolchain, tmp_path, version):
    cross, sysroot = toolchain
    arm_host = compile_host(cross, tmp_path / "closed_loop_aarch64")
    x86_host = compile_host("cc", tmp_path / "closed_loop_x86_64")
    arm = run(arm_host, libraries(PLATFORM), version, "log", 30.0, runner=(QEMU, "-L", str(sysroot)))
    x86 = run(x86_host, libraries(), version, "log", 30.0)
    assert arm[-2:] == ["allocations 0", "errors 0"]
    a, b = rows(arm), rows(x86)
    assert a.shape == b.shape == (300, 9)
    assert np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0)) <= 1e-9
