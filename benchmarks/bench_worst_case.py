"""The native controller's worst case: its step in the native host against the same host with the
controller of main (the same-run baseline: main's sources built here; USV_COSIM_BASELINE_REF names
another commit), and the machine's own scheduling jitter, all in one run.

- Case II (150 s, 1500 samples) in tests/native_host/closed_loop.c (dlopen, both native FMUs,
  FMI 2.0, no Python), ROUNDS rounds alternating between this controller and main's: the controller's doStep (set inputs, doStep, get
  outputs) median, p99, max and the count of steps over twice the median, in wall time and in
  the thread's CPU time (what the step costs without the time other processes held the core);
  per figure the median over the rounds; the note names the samples of the slowest steps.
- A bare loop sleeping to each tick of a 1 ms period (benchmarks/jitter.c, clock_nanosleep):
  how late it wakes, what the machine adds to any real-time loop here.
The aim (median <= 30 us, p99 <= 60 us, max <= 200 us, max <= 2x median) is for a quiet
machine; the note gives the load average.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.bench_native_controller import _host, _host_time
from benchmarks.common import Figure
from fmus.build.native import ensure_built as ensure_native_built

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
ROUNDS = 3
BASELINE_REF = "main"
TARGET = "median <= 30 us, p99 <= 60 us, max <= 200 us and <= 2x median"
STATS = ("median", "p99", "max", "steps over 2x the median")


def _baseline_controller(tmp: Path) -> Path:
    """USVController.fmu (FMI 2.0) built from the sources of BASELINE_REF (git archive), by its own builder."""
    ref = os.environ.get("USV_COSIM_BASELINE_REF", BASELINE_REF)
    archive = subprocess.run(["git", "archive", ref], cwd=ROOT, capture_output=True)
    if archive.returncode != 0:
        raise RuntimeError(f"cannot read the baseline {ref!r} from git ({archive.stderr.decode().strip()}); set "
                           "USV_COSIM_BASELINE_REF to a commit or branch of this repository")
    source = tmp / "baseline-source"
    source.mkdir()
    subprocess.run(["tar", "-x", "-C", str(source)], input=archive.stdout, check=True)
    script = ("import sys; from pathlib import Path; from fmus.build.native import ensure_built; "
              "print(ensure_built(Path(sys.argv[1]), ['USVController'], versions=(2,))[('USVController', 2)])")
    out = subprocess.run([sys.executable, "-c", script, str(tmp / "baseline-fmus")], cwd=source, capture_output=True,
                         text=True, check=True)
    return Path(out.stdout.strip().splitlines()[-1])


def _jitter(tmp: Path, period_us: int = 1000, ticks: int = 3000) -> list[float]:
    """[median, p99, max, ticks over 2x the median] of the bare loop's lateness (ns)."""
    program = tmp / "jitter"
    subprocess.run(["cc", "-std=c99", "-O2", str(ROOT / "benchmarks" / "jitter.c"), "-o", str(program)], check=True)
    out = subprocess.run([str(program), str(period_us), str(ticks)], capture_output=True, text=True, check=True).stdout
    return [float(x) for x in out.split()[1:]]


def run() -> list[Figure]:
    native = {name: path for (name, _), path in
              ensure_native_built(BUILD / "native", ["USVController", "USVPlant"], versions=(2,)).items()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        baseline = {**native, "USVController": _baseline_controller(tmp)}
        host = _host(tmp)
        load = os.getloadavg()[0]
        reports = {"ours": [], "baseline": []}
        jitter = []
        for _ in range(ROUNDS):
            for label, fmus in (("ours", native), ("baseline", baseline)):
                reports[label].append(_host_time(host, fmus))
            jitter.append(_jitter(tmp))
    load = max(load, os.getloadavg()[0])
    late = np.median(np.array(jitter), axis=0)
    slowest = {label: [int(r["controller_cpu_ns"][4]) for r in reports[label]] for label in reports}
    note = (f"Case II, 1500 samples, native host, median of {ROUNDS} alternating rounds; load average {load:.1f}; "
            f"the bare 1 ms loop woke late by median {late[0] / 1e3:.0f} us, p99 {late[1] / 1e3:.0f} us, "
            f"max {late[2] / 1e3:.0f} us; slowest step (thread CPU) at samples {slowest['ours']} "
            f"(baseline {slowest['baseline']})")
    figures = []
    for key, clock in (("controller_ns", "wall"), ("controller_cpu_ns", "thread CPU")):
        ours = np.median([r[key] for r in reports["ours"]], axis=0)
        base = np.median([r[key] for r in reports["baseline"]], axis=0)
        for i, stat in enumerate(STATS):
            unit, scale = ("steps", 1.0) if i == 3 else ("us", 1e3)
            figures.append(Figure(f"native controller doStep, native host, {clock} time, {stat}", ours[i] / scale,
                                  unit, f"same, main's controller ({os.environ.get('USV_COSIM_BASELINE_REF', BASELINE_REF)})",
                                  base[i] / scale, TARGET, note))
    figures.append(Figure("bare loop to a 1 ms period (clock_nanosleep): wake-up lateness, max", late[2] / 1e3, "us",
                          "same, median", late[0] / 1e3, "", f"3000 ticks, median of {ROUNDS} runs between the "
                          f"controller rounds; p99 {late[1] / 1e3:.0f} us; load average {load:.1f}"))
    return figures
