"""Memory and time of recording a long run (orchestrator/sim/recorder.py), without FMUs.

The Recorder writes each block of rows to an unlinked temporary file instead of holding
every step: its resident memory must not grow with the length of the run. The baseline,
measured in the same run, is what holding the steps costs: a preallocated
(steps + 1) x columns float64 array filled row by row (the recorder before it streamed its rows).
Each variant runs in a fresh process; memory is VmRSS growth while the rows are recorded.
"""
from __future__ import annotations

import json
import subprocess
import sys

from benchmarks.common import Figure

STEPS = 1_000_000
COLUMNS = 40  # about the outputs of the plant and the controller

SCRIPT = """
import json, time
import numpy as np
from orchestrator.sim.recorder import Recorder

def rss_mb():
    with open("/proc/self/status") as fh:
        return next(int(l.split()[1]) for l in fh if l.startswith("VmRSS")) / 1024

class System:
    def __init__(self):
        self.values = [0.0] * {columns}
    def instance_outputs(self):
        return [("plant", [f"v{{i}}" for i in range({columns})], self.values)]

system, n = System(), {steps}
before = rss_mb()
start = time.perf_counter()
if {held}:  # the baseline: every step held in memory
    data = np.full((n + 1, {columns} + 1), np.nan)
    for k in range(n + 1):
        system.values[0] = float(k)
        data[k, 0] = 0.1 * k
        data[k, 1:] = system.values
else:
    rec = Recorder(n)
    rec.start(0.0, system)
    for k in range(n):
        system.values[0] = float(k)
        rec.after_step(0.1 * (k + 1), k, system, {{}})
wall = time.perf_counter() - start
during = rss_mb()
if not {held}:
    rec.finish()
    assert len(rec.time) == n + 1 and rec.outputs["plant.v0"][-1] == n - 1
print(json.dumps({{"growth": during - before, "wall": wall}}))
"""


def _measure(held: bool) -> dict:
    proc = subprocess.run([sys.executable, "-c", SCRIPT.format(steps=STEPS, columns=COLUMNS, held=held)],
                          capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr[-2000:])
    return json.loads(proc.stdout)


def run() -> list[Figure]:
    ours, held = _measure(False), _measure(True)
    size = (STEPS + 1) * (COLUMNS + 1) * 8 / 2**20
    return [
        Figure(name=f"resident memory growth recording {STEPS:.0e} steps x {COLUMNS} columns", value=ours["growth"],
               unit="MB", baseline="every step held in memory", baseline_value=held["growth"],
               target="independent of the run length", note=f"the steps are {size:.0f} MB of float64; VmRSS"),
        Figure(name=f"wall time recording {STEPS:.0e} steps", value=ours["wall"], unit="s",
               baseline="every step held in memory", baseline_value=held["wall"],
               note="Recorder.after_step with blocks written to an unlinked temporary file"),
    ]
