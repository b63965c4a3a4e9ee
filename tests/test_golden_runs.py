"""Behaviour is pinned, not a CPU: short runs of the shipped scenarios give the committed
results.csv of tests/data/golden/ within the tolerances of tests/golden.py, under every OpenBLAS
kernel this CPU can run (at least three: each is forced with OPENBLAS_CORETYPE in a process of its
own), and a deliberate change of behaviour (one step of measurement delay) fails the comparison."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import golden

REPO = Path(__file__).resolve().parents[1]
# OPENBLAS_CORETYPE -> (the x86-64 instructions its kernels need, as /proc/cpuinfo names them;
# the kernel OpenBLAS then reports: for Prescott the wheels run their generic Katmai kernels)
KERNELS = {"SkylakeX": ({"avx512f", "avx512vl"}, "SkylakeX"), "Haswell": ({"avx2", "fma"}, "Haswell"),
           "Sandybridge": ({"avx"}, "Sandybridge"), "Nehalem": ({"sse4_2"}, "Nehalem"), "Prescott": ({"pni"}, "Katmai")}


def runnable_kernels() -> list[str]:
    """The kernels of KERNELS this CPU has the instructions for."""
    flags = set()
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return [kernel for kernel, (needs, _) in KERNELS.items() if needs <= flags]


@pytest.mark.parametrize("name", list(golden.RUNS))
def test_short_run_gives_the_golden_results_csv(name, tmp_path):
    assert golden.differences(name, golden.short_run(name, tmp_path)) == []


def test_this_cpu_runs_at_least_three_kernels():
    assert len(runnable_kernels()) >= 3, runnable_kernels()


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_golden_runs_hold_under_a_forced_openblas_kernel(kernel):
    if kernel not in runnable_kernels():
        pytest.skip(f"this CPU lacks {', '.join(sorted(KERNELS[kernel][0]))} for OpenBLAS's {kernel} kernels")
    env = {**os.environ, "OPENBLAS_CORETYPE": kernel, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-m", "tests.golden", "--check"], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.splitlines()[-1])
    assert report["kernels"] == [KERNELS[kernel][1]]  # numpy's and scipy's OpenBLAS both run it
    assert report["differences"] == {run: [] for run in golden.RUNS}


@pytest.mark.parametrize("name", list(golden.RUNS))
def test_one_step_of_measurement_delay_fails_the_comparison(name, tmp_path):
    problems = golden.differences(name, golden.short_run(name, tmp_path, controller__measurement_delay=1))
    assert len(problems) >= 5, problems  # the commands, the estimates and the plant's path
    assert any(p.startswith("controller.tau_u:") for p in problems)


def test_the_exact_columns_are_the_time_and_the_integer_outputs():
    assert {"time", "controller.solver_status"} <= golden.exact_columns("case1_line-method_II")
    assert "plant.x" not in golden.exact_columns("case1_line-method_II")
