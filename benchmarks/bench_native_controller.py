"""The native (C) controller against the Python controller, side by side in one run.

- Controller step over Case II (150 s, 1500 samples): both controller FMUs (FMI 2.0) stepped
  through fmpy on the same measurements (the Python plant closing the loop with the Python
  controller's command, which the native one matches to 1e-12), each doStep timed alone:
  median, p99 and max of the native one, the Python one's as baselines.
- Without a host's overhead: the native controller in the native closed-loop host
  (tests/native_host/closed_loop.c, dlopen, both native FMUs, no Python in the process) against
  the Python library's TrackingController.step in-process on the same Case II; and there the
  native controller with method = "best" (the wave disturbance model) against `proposed`.
- Case II through both native FMUs in the fmpy master (orchestrator) and in the native host,
  as real-time factors; baseline the Python pair in the fmpy master.
- A sweep (sweep_robustness.toml's axes, a subset of its cases, shortened) on one worker with
  the native pair against the Python pair: cases per minute.
- case2_hil.toml paced at 10x real time with the native controller: deadline misses.
- A waypoint file of 1e5, 3e5 and 1e6 rows: the native controller's set-up (read and spline fit)
  against the Python library's.
- Every variant of every shipped scenario (case1_line, case2_sine, case2_hil), whole runs, with
  the native controller and with the Python one: the largest relative difference of their
  metrics (three significant figures: < 5e-4).
The targets are the aims set for the native controller (docs/performance.md); this machine is
shared, so the tails (p99, max) carry its load.
"""
from __future__ import annotations

import math
import os
import subprocess
import tempfile
import time
from pathlib import Path

import fmpy
import numpy as np
from fmpy import extract, read_model_description

from benchmarks.common import Figure
from controller import trajectory
from controller.tracking import TrackingController, preset
from fmus.build.python import ensure_built
from orchestrator.fmi import Instance
from fmus.build.native import ensure_built as ensure_native_built
from fmus.build.native import platform_directory
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import load_scenario
from orchestrator.sweep_exec import call_case, run_cosim_case

ROOT = Path(__file__).resolve().parents[1]
BUILD = ROOT / "build" / "fmus"
SCENARIOS = ROOT / "scenarios"
HOST = ROOT / "tests" / "native_host" / "closed_loop.c"
STATE = ("x", "y", "psi", "u", "v", "r")
COMMAND = ("tau_u", "tau_r")
SINE = dict(trajectory_kind="sine", trajectory_speed=0.5, trajectory_amplitude=10.0, trajectory_wavenumber=0.1,
            trajectory_offset=2.0)
PLANT = dict(x0=-1.0, dist_u_bias=5.0, dist_u_amp=5.0, dist_u_omega=0.2, dist_v_bias=1.0, dist_v_amp=1.0,
             dist_v_omega=0.2, dist_r_bias=5.0, dist_r_amp=5.0, dist_r_omega=0.2)
H, T = 0.1, 150.0
STEP_TARGET = "median < 30 us, p99 < 60 us, max < 200 us"


def _stats_us(seconds) -> tuple[float, float, float]:
    us = np.asarray(seconds) * 1e6
    return float(np.median(us)), float(np.percentile(us, 99)), float(us.max())


def _fmpy_controller_steps(python_fmu: Path, native_fmu: Path, plant_fmu: Path) -> tuple[np.ndarray, np.ndarray, float]:
    """doStep wall times (s) of both controllers on the same measurements over Case II, and the
    largest difference of their commands."""
    controllers = [Instance(fmu, name) for fmu, name in ((python_fmu, "python"), (native_fmu, "native"))]
    plant = Instance(plant_fmu, "plant")
    steps = int(round(T / H))
    times, diff = np.empty((2, steps)), 0.0
    try:
        plant.initialize(**PLANT)
        for c in controllers:
            c.initialize(**SINE)
        vr_in = [[c.vr(n) for n in STATE] for c in controllers]
        vr_out = [[c.vr(n) for n in COMMAND] for c in controllers]
        vr_state, vr_tau = [plant.vr(n) for n in STATE], [plant.vr(n) for n in COMMAND]
        for k in range(steps):
            chi = plant.slave.getReal(vr_state)
            taus = []
            for i in ((0, 1) if k % 2 else (1, 0)):
                controllers[i].slave.setReal(vr_in[i], chi)
                start = time.perf_counter()
                controllers[i].slave.doStep(k * H, H)
                times[i, k] = time.perf_counter() - start
            taus = [np.array(c.slave.getReal(v)) for c, v in zip(controllers, vr_out)]
            diff = max(diff, float(np.max(np.abs(taus[0] - taus[1]))))
            plant.slave.setReal(vr_tau, list(taus[0]))
            plant.slave.doStep(k * H, H)
    finally:
        for q in (*controllers, plant):
            q.close()
    return times[0], times[1], diff


def _host(tmp: Path) -> Path:
    host = tmp / "closed_loop"
    subprocess.run(["cc", "-std=c99", "-O2", "-I", str(Path(fmpy.__file__).parent / "c-code"), str(HOST), "-o",
                    str(host), "-ldl", "-lm"], check=True)
    return host


def _host_time(host: Path, native: dict[str, Path], method: str = "proposed") -> dict[str, list[float]]:
    """The native host's `time` report of Case II with the controller's `method`: {label: numbers}."""
    args = []
    vrs = {}
    for name in ("USVPlant", "USVController"):
        md = read_model_description(str(native[name]))
        [library] = Path(extract(str(native[name]))).glob(f"binaries/{platform_directory(2)}/{name}.so")
        vrs[name] = {v.name: v.valueReference for v in md.modelVariables}
        args += [str(library), md.guid]
    pv, cv = vrs["USVPlant"], vrs["USVController"]
    command = [str(host), "2", "time", *args, repr(H), repr(T), ",".join(str(pv[s]) for s in STATE),
               ",".join(str(pv[c]) for c in COMMAND), ",".join(str(cv[s]) for s in STATE),
               ",".join(str(cv[c]) for c in COMMAND), *(f"p{pv[n]}={v!r}" for n, v in PLANT.items()),
               *(f"cs{cv[n + '_name']}={v}" if isinstance(v, str) else f"c{cv[n]}={v!r}"  # a choice by its name
                 for n, v in {**SINE, "method": method}.items())]
    out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    report = {line.split()[0]: [float(x) for x in line.split()[1:]] for line in out.splitlines()}
    if report["allocations"] != [0.0] or report["errors"] != [0.0]:
        raise RuntimeError(f"the native host allocated or logged errors: {out}")
    return report


def _python_in_process_steps() -> np.ndarray:
    """TrackingController.step wall times (s) over Case II with a plain Euler stand-in plant."""
    config = preset("proposed")
    from controller.vessel import dynamics
    traj = trajectory.sine(0.5, 10.0, 0.1, 2.0)
    chi = np.array([-1.0, 0, 0, 0, 0, 0])
    ctrl = TrackingController(traj, config, chi)
    steps = int(round(T / H))
    times = np.empty(steps)
    for k in range(steps):
        start = time.perf_counter()
        tau = ctrl.step(k * H, chi).tau
        times[k] = time.perf_counter() - start
        for _ in range(10):
            s = np.sin(0.2 * k * H)
            chi = chi + 0.01 * dynamics(chi, tau, config.params, np.array([5 + 5 * s, 1 + s, 5 + 5 * s]))
    return times


def _scenario_with(tmp: Path, fmus: dict[str, Path]) -> Path:
    """case2_sine.toml with the FMUs replaced by paths."""
    text = (SCENARIOS / "case2_sine.toml").read_text()
    for name, path in fmus.items():
        text = text.replace(f'fmu = "{name}"', f'fmu = "{path.as_posix()}"')
    path = tmp / f"case2_{'_'.join(sorted(p.parent.name for p in fmus.values()))}.toml"
    path.write_text(text)
    return path


def _sweep_rate(scenario: Path, cases: list[tuple[str, dict]]) -> float:
    """Cases per minute of `cases` (variant, overrides) run one after the other in this process."""
    run_cosim_case(str(scenario), "proposed", {"stop_time": 1.0, "t_settle": 0.0})  # warm-up: FMU extraction, imports
    start = time.perf_counter()
    for variant, overrides in cases:
        out = call_case(run_cosim_case, str(scenario), variant, overrides)
        if out["status"] != "ok":
            raise RuntimeError(f"sweep case {variant} {overrides} failed: {out['error']}")
    return 60.0 * len(cases) / (time.perf_counter() - start)


def run() -> list[Figure]:
    python = ensure_built(BUILD, ["USVController", "USVPlant"])
    native = {name: path for (name, _), path in
              ensure_native_built(BUILD / "native", ["USVController", "USVPlant"], versions=(2,)).items()}
    load = os.getloadavg()[0]
    t_python, t_native, diff = _fmpy_controller_steps(python["USVController"], native["USVController"],
                                                      python["USVPlant"])
    if diff > 1e-6:
        raise RuntimeError(f"the native and the Python controller differ by {diff:.2e} N on the same inputs")
    nat, py = _stats_us(t_native), _stats_us(t_python)
    note = f"Case II, 1500 samples, alternating order, same measurements; max command difference {diff:.1e} N; " \
           f"load average {load:.1f}"
    figures = [Figure(f"native controller doStep via fmpy, {label}", nat[i], "us",
                      f"Python controller FMU doStep, {label}", py[i], STEP_TARGET, note)
               for i, label in enumerate(("median", "p99", "max"))]
    figures.append(Figure("native controller doStep via fmpy, steps over 10x the median", float(np.sum(
        t_native > 10 * np.median(t_native))), "steps", "Python controller FMU, same", float(np.sum(
            t_python > 10 * np.median(t_python))), "0", note))
    in_process = _stats_us(_python_in_process_steps())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        report = _host_time(_host(tmp), native)
        ns = report["controller_ns"]
        for i, label in enumerate(("median", "p99", "max")):
            figures.append(Figure(f"native controller doStep in the native host (no Python), {label}", ns[i] / 1e3,
                                  "us", f"Python TrackingController.step in-process, {label}", in_process[i],
                                  STEP_TARGET, "Case II, 1500 samples, both native FMUs in tests/native_host/closed_loop.c"))
        best = _host_time(_host(tmp), native, "best")["controller_ns"]
        figures.append(Figure("native controller doStep in the native host, method best, median", best[0] / 1e3, "us",
                              "same, method proposed, median", ns[0] / 1e3, "",
                              "Case II, 1500 samples; best adds the wave observer, its forecast over the horizon "
                              f"and the MPC's drift term; p99 {best[1] / 1e3:.1f} us (proposed {ns[1] / 1e3:.1f} us)"))
        host_factor = T / report["wall_s"][0]
        fmpy_native = run_scenario(_scenario_with(tmp, native), variant="proposed")
        fmpy_python = run_scenario(SCENARIOS / "case2_sine.toml", variant="proposed")
        for r in (fmpy_native, fmpy_python):
            if r.status != "ok":
                raise RuntimeError(f"Case II failed: {r.error}")
        figures += [
            Figure("Case II (150 s), both native FMUs, native host", host_factor, "x real time",
                   "both Python FMUs, fmpy master", fmpy_python.metrics["run_speed"], ">= 3000x",
                   "stepping loop only"),
            Figure("Case II (150 s), both native FMUs, fmpy master", fmpy_native.metrics["run_speed"],
                   "x real time", "both Python FMUs, fmpy master", fmpy_python.metrics["run_speed"], "",
                   f"RMS position error {fmpy_native.metrics['rms_position_error']:.6g} m (Python pair "
                   f"{fmpy_python.metrics['rms_position_error']:.6g} m)"),
        ]
        cases = [(variant, {"stop_time": 40.0, "plant.dist_u_amp": 5.0 * a, "plant.dist_v_amp": 1.0 * a,
                            "plant.dist_r_amp": 5.0 * a})
                 for variant in ("proposed", "method_I", "method_II", "method_III") for a in (0.0, 2.0)]
        native_rate = _sweep_rate(_scenario_with(tmp, native), cases)
        python_rate = _sweep_rate(SCENARIOS / "case2_sine.toml", cases)
        figures.append(Figure("sweep, native pair, 1 worker", native_rate, "cases/min", "Python pair, 1 worker",
                              python_rate, "", f"{len(cases)} cases of sweep_robustness.toml's variant x amplitude "
                              "axes, 40 s each, in one process after a warm-up"))
        hil = load_scenario(SCENARIOS / "case2_hil.toml").with_fmu("controller", str(native["USVController"]))
        paced = run_scenario(hil, variant="proposed_delay_compensated", realtime=10.0)
        if paced.status != "ok":
            raise RuntimeError(f"case2_hil paced failed: {paced.error}")
        figures.append(Figure("case2_hil paced at 10x real time, native controller: deadline misses",
                              float(paced.timing["deadline_misses"]), "steps", "", None, "0",
                              f"of {paced.timing['points']} points; variant proposed_delay_compensated"))
        figures += _scenario_metrics(native["USVController"])
        figures += _waypoint_setup(Path(tmp))
    return figures


def _waypoint_setup(tmp: Path) -> list[Figure]:
    """A waypoint file of n rows (10 Hz) read and its spline fitted: the native controller's set-up
    against the Python library's (waypoints_from_csv, scipy's make_interp_spline), for n = 1e5, 3e5, 1e6."""
    from fmus.build import controller_core as nc
    core = nc.Core(nc.ensure_shared_library(BUILD / "native-core"))
    figures = []
    for n in (10 ** 5, 3 * 10 ** 5, 10 ** 6):
        path = tmp / f"route_{n}.csv"
        path.write_text("t,x,y\n" + "".join(f"{i // 10}.{i % 10},{0.05 * i!r},{3.0 * math.sin(1e-4 * i)!r}\n"
                                            for i in range(n)))
        start = time.perf_counter()
        core.controller({"trajectory_kind": "waypoints", "trajectory_file": str(path)}, (0.0,) * 6).close()
        native = time.perf_counter() - start
        start = time.perf_counter()
        trajectory.waypoints_from_csv(path)
        python = time.perf_counter() - start
        figures.append(Figure(f"native controller set-up, {n} waypoint rows", native, "s", "Python library",
                              python, "linear in the rows", "CSV read and quintic spline fitted"))
    return figures


METRICS = ("rms_position_error", "max_position_error", "mean_cross_track_error", "max_cross_track_error",
           "peak_tau_u", "peak_tau_r", "max_dtau_u", "max_dtau_r", "observer_rms_error_u", "observer_rms_error_v",
           "observer_rms_error_r", "solver_failures", "settling_time")


def _scenario_metrics(native_controller: Path) -> list[Figure]:
    """The largest relative metric difference, native against Python controller, over every variant
    that tracks (Python RMS position error below 5 m); and the RMS errors of those that do not (there
    the closed loop is chaotic: the Python controller itself diverges from its own run on inputs
    one ulp apart)."""
    worst, where, runs, lost = 0.0, "", 0, []
    for case in ("case1_line", "case2_sine", "case2_hil"):
        scenario = load_scenario(SCENARIOS / f"{case}.toml")
        for variant in scenario.variants:
            python = run_scenario(scenario, variant=variant)
            native = run_scenario(scenario.with_fmu("controller", str(native_controller)), variant=variant)
            if python.status != native.status:
                raise RuntimeError(f"{case} {variant}: Python {python.status}, native {native.status}")
            if python.metrics["rms_position_error"] > 5.0:
                lost.append(f"{case} {variant}: RMS {python.metrics['rms_position_error']:.4g} m (Python), "
                            f"{native.metrics['rms_position_error']:.4g} m (native)")
                continue
            runs += 1
            for name in METRICS:
                a, b = native.metrics[name], python.metrics[name]
                if np.isfinite(a) and np.isfinite(b) and abs(a - b) / max(abs(b), 1e-12) > worst:
                    worst, where = abs(a - b) / max(abs(b), 1e-12), f"{case} {variant} {name}"
    return [Figure("closed-loop metrics, native vs Python controller: largest relative difference", worst, "",
                   "", None, "< 5e-4 (three significant figures)",
                   f"{runs} whole runs (every variant of case1_line, case2_sine, case2_hil that tracks); "
                   f"largest at {where}; not tracking, so not compared: {'; '.join(lost) or 'none'}")]
