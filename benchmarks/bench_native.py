"""The native (C) plant against the Python plant, side by side in one run.

Through fmpy: both FMI 2.0 co-simulation FMUs are stepped on the same inputs, one doStep of
each in turn (the order alternating), each doStep call timed alone; the native median has
the Python median as its baseline. fmpy's ctypes call costs a few microseconds per call,
which bounds this ratio. Without a host's overhead: the native plant in the native test
host (tests/native_host/host.c, dlopen, no Python in the process; what a C tool sees)
against the Python plant's `do_step` called in-process, on the same fixed input. The
target is the native plant at least 20x faster per doStep. The fmpy run checks
that the two plants agree.
"""
from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np
from fmpy import extract, read_model_description

from benchmarks.common import Figure
from fmus.build.python import ensure_built
from fmus.build.native import ensure_built as ensure_native_built
from fmus.build.native import platform_directory
from fmus.runtime.plant_fmu import USVPlant
from orchestrator.fmi import Instance

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
HOST = ROOT / "tests" / "native_host" / "host.c"
STATE = ["x", "y", "psi", "u", "v", "r"]
CASE1 = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
             dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
H = 0.1
TARGET = "<= 0.05 (>= 20x faster)"


def _fmpy_steps(python_fmu: Path, native_fmu: Path, steps: int) -> tuple[np.ndarray, np.ndarray, float]:
    """doStep wall times (s) of both plants on the same inputs, and their largest state difference."""
    plants = [Instance(fmu, name, extract(str(fmu))) for fmu, name in ((python_fmu, "python"), (native_fmu, "native"))]
    times = np.empty((2, steps))
    diff = 0.0
    try:
        for p in plants:
            p.initialize(**CASE1)
        vr_in = [[p.vr("tau_u"), p.vr("tau_r")] for p in plants]
        vr_out = [[p.vr(n) for n in STATE] for p in plants]
        for k in range(steps):
            tau = [10.0 * np.sin(0.05 * k), 2.0 * np.cos(0.05 * k)]
            order = (0, 1) if k % 2 else (1, 0)
            for i in order:
                plants[i].slave.setReal(vr_in[i], tau)
                start = time.perf_counter()
                plants[i].slave.doStep(k * H, H)
                times[i, k] = time.perf_counter() - start
            y = [np.array(plants[i].slave.getReal(vr_out[i])) for i in (0, 1)]
            diff = max(diff, float(np.max(np.abs(y[0] - y[1]))))
    finally:
        for p in plants:
            p.close()
    return times[0], times[1], diff


def _host_command(native_fmu: Path, host: Path, steps: int) -> list[str]:
    """The C test host timing `steps` fmi2DoStep calls of the native plant (prints median_ns)."""
    md = read_model_description(str(native_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    [library] = Path(extract(str(native_fmu))).glob(f"binaries/{platform_directory(2)}/USVPlant.so")
    return [str(host), "2", "time", str(library), md.guid, repr(H), repr(steps * H),
            ",".join(str(vr[s]) for s in STATE), f"{vr['tau_u']},{vr['tau_r']}", "10,1",
            *(f"{vr[k]}={v!r}" for k, v in CASE1.items())]


def _without_host_overhead_us(native_fmu: Path, steps: int, rounds: int = 5) -> tuple[float, float]:
    """Median doStep times (us) of the native plant in the C host and of the Python plant in-process,
    in alternating rounds (a shared machine's load hits both alike); medians over the rounds."""
    with tempfile.TemporaryDirectory() as tmp:
        host = Path(tmp) / "host"
        subprocess.run(["cc", "-std=c99", "-O2", "-I", str(Path(fmpy.__file__).parent / "c-code"), str(HOST),
                        "-o", str(host), "-ldl", "-lm"], check=True)
        command = _host_command(native_fmu, host, steps)
        native, python = [], []
        for _ in range(rounds):
            out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
            native.append(float(out.split("median_ns ")[1].split()[0]) / 1e3)
            python.append(_python_in_process_us(steps))
    return float(np.median(native)), float(np.median(python))


def _python_in_process_us(steps: int) -> float:
    """Median USVPlant.do_step time (us), in-process, fixed input tau = [10, 1]."""
    plant = USVPlant(instance_name="in_process")
    for key, value in CASE1.items():
        setattr(plant, key, value)
    plant.setup_experiment(0.0)
    plant.enter_initialization_mode()
    plant.exit_initialization_mode()
    plant.tau_u, plant.tau_r = 10.0, 1.0
    times, done = np.empty(steps), np.empty(steps, dtype=bool)
    for k in range(steps):
        start = time.perf_counter()
        done[k] = plant.do_step(k * H, H)
        times[k] = time.perf_counter() - start
    if not done.all():  # a refused step returns at once: its time is not a step's
        raise RuntimeError(f"USVPlant.do_step failed in {int((~done).sum())} of {steps} steps: "
                           f"{plant.log_queue[-1].msg if plant.log_queue else 'no log'}")
    return float(np.median(times)) * 1e6


def run() -> list[Figure]:
    python_fmu = ensure_built(BUILD, ["USVPlant"])["USVPlant"]
    native_fmu = ensure_native_built(BUILD / "native", ["USVPlant"], versions=(2,))["USVPlant", 2]
    steps = 1000
    t_python, t_native, diff = _fmpy_steps(python_fmu, native_fmu, steps)
    python_us, native_us = np.median(t_python) * 1e6, np.median(t_native) * 1e6
    if diff > 1e-9:
        raise RuntimeError(f"the native and the Python plant differ by {diff:.2e} on the same inputs")
    host_us, in_process_us = _without_host_overhead_us(native_fmu, steps)
    note = f"{steps} alternating 0.1 s steps, Case I disturbance, tau = [10 sin(0.05 k), 2 cos(0.05 k)]; " \
           f"max state difference {diff:.1e}"
    return [
        Figure("native plant doStep 0.1 s via fmpy (FMI 2.0 CS)", native_us, "us",
               "Python plant doStep 0.1 s via fmpy, same run", python_us, TARGET, note),
        Figure("native plant doStep 0.1 s in a C host (dlopen, no Python)", host_us, "us",
               "Python USVPlant.do_step 0.1 s in-process, same run", in_process_us, TARGET,
               f"medians of 5 alternating rounds of {steps} steps, fixed input tau = [10, 1], Case I "
               "disturbance (the boat spins)"),
    ]
