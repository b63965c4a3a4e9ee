"""Co-simulation throughput (figure 5 below) and memory (figure 6) through both FMUs.

5. Simulated seconds per wall second of Case I (100 s) and Case II (150 s), proposed
   method, h = 0.1 s:
   - process start excluded: `run_scenario` in a warm process (FMUs already extracted,
     modules imported), against libcosim (libcosimpy, what a user would pick instead)
     running the same two FMUs with the same step and connections in its own process;
   - whole process included: `python -m orchestrator.cli run` in a fresh process
     (interpreter start, imports, extraction, CSV and plots), against the warm figure;
   - master overhead per step: wall time of the loop minus the FMUs' doStep time,
     against the FMUs' doStep time per step.
6. Memory: peak RSS of a fresh process running Case II, against the same process after
   its imports; RSS after 20 runs in one process against after the first run.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from benchmarks.common import Figure

REPO = Path(__file__).resolve().parents[1]
CASES = {"Case I": ("scenarios/case1_line.toml", 100.0), "Case II": ("scenarios/case2_sine.toml", 150.0)}
MEMORY_RUNS = 20
MEMORY_STOP = 20.0  # s simulated per run in the 20-run growth test (growth is per run, not per step)


def _python(code: str, timeout: float = 900.0) -> dict:
    """Run `code` in a fresh interpreter at the repo root; it prints one JSON line last."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})
    if proc.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _warm_run(scenario: str) -> dict:
    """Ours, process start excluded: a warm-up run, then the timed run, in this process."""
    from orchestrator.sim.hooks import Observer
    from orchestrator.runner import run_scenario

    class DoStepTime(Observer):
        """Wall time of the stepping loop and of the FMUs' doStep calls in it."""

        def __init__(self):
            self.total, self.steps, self.loop_start, self.loop_end = 0.0, 0, 0.0, 0.0
            self.per_instance: dict[str, float] = {}

        def start(self, t, system):
            self.loop_start = time.perf_counter()

        def after_step(self, t, step_index, system, step_wall_times):
            self.total += sum(step_wall_times.values())
            for name, wall in step_wall_times.items():
                self.per_instance[name] = self.per_instance.get(name, 0.0) + wall
            self.steps += 1
            self.loop_end = time.perf_counter()

    run_scenario(REPO / scenario, variant="proposed", overrides={"stop_time": 5.0, "t_settle": 0.0})
    fmu_time = DoStepTime()
    start = time.perf_counter()
    res = run_scenario(REPO / scenario, variant="proposed", observers=[fmu_time])
    wall = time.perf_counter() - start
    if res.status != "ok":
        raise RuntimeError(res.error)
    simulated = res.time[-1] - res.time[0]
    return {"rtf": simulated / wall, "wall": wall, "steps": fmu_time.steps, "dostep": fmu_time.total,
            "loop": fmu_time.loop_end - fmu_time.loop_start, "setup": fmu_time.loop_start - start,
            "per_step_us": {k: 1e6 * v / fmu_time.steps for k, v in fmu_time.per_instance.items()},
            "x_end": float(res.outputs["plant.x"][-1])}


LIBCOSIM = """
import json, sys, time
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
from orchestrator import fmi as F
from orchestrator.bind import check_scenario
from orchestrator.spec.scenario import load_scenario

log_output_level(CosimLogLevel.ERROR)
sc = load_scenario({scenario!r}).with_variant("proposed")
resolved = check_scenario(sc)
execution = CosimExecution.from_step_size(int(round(sc.experiment.step_size * 1e9)))
index = {{s.name: execution.add_local_slave(CosimLocalSlave(fmu_path=str(resolved[s.name].path),
                                                           instance_name=s.name)) for s in sc.fmus}}
observer = CosimObserver.create_last_value()
execution.add_observer(observer)
for spec in sc.fmus:
    variables = F.variables(resolved[spec.name].description)
    for name, value in spec.parameters.items():
        var = variables[name]
        setter = {{"Real": execution.real_initial_value, "String": execution.string_initial_value}}.get(
            var.type, execution.integer_initial_value)
        assert setter(index[spec.name], var.valueReference, value if var.type == "String" else
                      (float(value) if var.type == "Real" else int(value))), name
for c in sc.connections:
    out = F.variables(resolved[c.source].description)[c.source_variable]
    inp = F.variables(resolved[c.target].description)[c.target_variable]
    assert execution.connect_real_variables(index[c.source], out.valueReference, index[c.target],
                                            inp.valueReference) == 0, str(c)
start = time.perf_counter()
assert execution.simulate_until(int(round(sc.experiment.stop_time * 1e9)))
wall = time.perf_counter() - start
x = F.variables(resolved["plant"].description)["x"].valueReference
print(json.dumps({{"rtf": sc.experiment.stop_time / wall, "wall": wall,
                   "x_end": observer.last_real_values(index["plant"], [x])[0]}}))
"""

MEMORY = """
import gc, json, resource
from orchestrator.runner import run_scenario
def rss_mb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() / 2**20
import orchestrator.sim.master, orchestrator.report.plots, numpy, scipy, fmpy  # the imports a run needs
after_imports = rss_mb()
res = run_scenario("scenarios/case2_sine.toml", variant="proposed")
assert res.status == "ok", res.error
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
rss = []
for i in range({runs}):
    r = run_scenario("scenarios/case2_sine.toml", variant="proposed", overrides={{"stop_time": {stop}, "t_settle": 0.0}})
    assert r.status == "ok", r.error
    del r
    gc.collect()  # cyclic garbage is not a leak: measure what survives a collection
    rss.append(rss_mb())
print(json.dumps({{"after_imports": after_imports, "peak": peak, "rss": rss}}))
"""


def _whole_process(scenario: str) -> float:
    """Wall time (s) of `python -m orchestrator.cli run SCENARIO` in a fresh process."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", scenario, "--out", out],
                              cwd=REPO, capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"usv-cosim run failed: {proc.stderr[-2000:]}")
    return wall


def run() -> list[Figure]:
    figures = []
    for case, (scenario, stop) in CASES.items():
        ours = _warm_run(scenario)
        cosim = _python(LIBCOSIM.format(scenario=scenario))
        figures.append(Figure(
            name=f"{case} ({stop:.0f} s) simulated s per wall s, process start excluded",
            value=ours["rtf"], unit="x real time", baseline="libcosim, same FMUs and step",
            baseline_value=cosim["rtf"], target=">= 200x (Case II)" if case == "Case II" else "",
            note=f"run_scenario {ours['wall']:.2f} s wall for {ours['steps']} steps: "
                 f"{100 * ours['dostep'] / ours['wall']:.0f} % inside the FMUs' doStep, "
                 f"{ours['setup']:.2f} s instantiation + initialisation; "
                 f"final x ours {ours['x_end']:.3f} m, libcosim {cosim['x_end']:.3f} m"))
        per_step = 1e6 * (ours["loop"] - ours["dostep"]) / ours["steps"]
        figures.append(Figure(
            name=f"{case} master overhead per step (loop minus doStep)", value=per_step, unit="us",
            baseline="FMUs' doStep per step (both)", baseline_value=1e6 * ours["dostep"] / ours["steps"],
            note="fmi2Set/Get of connected inputs and all 25 outputs (pythonfmu getters), recording; "
                 "doStep per step: " + ", ".join(f"{k} {v:.0f} us" for k, v in ours["per_step_us"].items())))
        whole = _whole_process(scenario)
        figures.append(Figure(
            name=f"{case} simulated s per wall s, whole process (usv-cosim run)", value=stop / whole,
            unit="x real time", baseline="process start excluded (above)", baseline_value=ours["rtf"],
            note=f"{whole:.2f} s wall: interpreter start, imports, FMU extraction, run, CSV, plots"))
    mem = _python(MEMORY.format(runs=MEMORY_RUNS, stop=MEMORY_STOP))
    figures.append(Figure(
        name="Case II peak resident memory (fresh process)", value=mem["peak"], unit="MB",
        baseline="RSS of the same process after its imports", baseline_value=mem["after_imports"],
        note="ru_maxrss (includes import-time peaks); the FMUs run in this interpreter"))
    growth = mem["rss"][-1] - mem["rss"][0]
    figures.append(Figure(
        name=f"RSS after {MEMORY_RUNS} Case II runs in one process", value=mem["rss"][-1], unit="MB",
        baseline="after the first of them", baseline_value=mem["rss"][0], target="no growth",
        note=f"{growth:+.1f} MB over {MEMORY_RUNS - 1} runs ({growth / (MEMORY_RUNS - 1):+.2f} MB/run), "
             f"each run {MEMORY_STOP:.0f} s simulated, RSS read after gc.collect()"))
    return figures
