"""Real-time pacing and the timing report of a run.

`TimingMonitor` is a master observer (`start` starts its clock after initialisation,
`after_step` measures each communication point). With `factor` set it paces the run: communication point t_k is not
passed before wall time start + (t_k - t_0) / factor (factor 1 = real time, 10 = ten times
faster). The schedule is absolute: a late point does not shift the deadlines after it, so a
controller that is slow once can catch up and one that is always slow misses every deadline.

Measured at every point, paced or not:
- the wall time of the step (from the previous point's release to this point),
- each FMU's doStep wall time (as the master reports it),
- lateness = arrival - deadline (s, > 0 is a deadline miss). Unpaced runs have no wall-clock
  deadline; their lateness is projected: what it would be at factor 1 given the measured
  step times (arrival_k = max(arrival_{k-1}, deadline_{k-1}) + step time_k). So every run
  shows whether it would keep up with real time.
The controller's compute time per step is its doStep wall time as a fraction of its sample
period (p50, p95, p99, max); a fraction above 1 cannot keep real time.
"""
from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orchestrator.errors import ScenarioError, reject_unknown_keys
from orchestrator.master import Observer

PERCENTILES = (50, 95, 99)


def summary(values: np.ndarray) -> dict[str, float]:
    """p50, p95, p99 and max of `values` (same unit); NaN entries for an empty sample."""
    if len(values) == 0:
        return {"p50": float("nan"), "p95": float("nan"), "p99": float("nan"), "max": float("nan")}
    out = {f"p{q}": float(np.percentile(values, q)) for q in PERCENTILES}
    out["max"] = float(np.max(values))
    return out


@dataclass
class TimingMonitor(Observer):
    """Observer measuring (and with `factor`, pacing) every communication point.

    step_size: communication step h (s); sample_period: the controller's sample period (s,
    default h); factor: real-time factor, None = as fast as possible; controller: name of the
    controller instance. clock and sleep are injectable for tests of the arithmetic.
    """

    step_size: float
    sample_period: float | None = None
    factor: float | None = None
    controller: str = "controller"
    clock: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep
    times: list[float] = field(default_factory=list, init=False)
    step_wall: list[float] = field(default_factory=list, init=False)
    lateness: list[float] = field(default_factory=list, init=False)
    fmu_times: dict[str, list[float]] = field(default_factory=dict, init=False)

    def __post_init__(self):
        if self.step_size <= 0:
            raise ValueError(f"step size must be > 0 s, got {self.step_size}")
        if self.factor is not None and not self.factor > 0:
            raise ValueError(f"real-time factor must be > 0 (1 = real time, 10 = ten times faster), got {self.factor}")
        if self.sample_period is None:
            self.sample_period = self.step_size
        self._t0: float | None = None

    def start(self, t: float, system: object = None) -> None:
        """Start the wall clock at simulation time t (s), the first communication point."""
        self._t0 = t
        self._wall0 = self._release = self.clock()
        self._virtual_release = 0.0

    def after_step(self, t: float, step_index: int, system: object, step_wall_times: Mapping[str, float]) -> None:
        """Record the point just reached at simulation time t (s) and, if paced, wait for it."""
        now = self.clock()
        interval = now - self._release
        self.times.append(t)
        self.step_wall.append(interval)
        for name, seconds in step_wall_times.items():
            self.fmu_times.setdefault(name, []).append(seconds)
        if self.factor is None:
            arrival = self._virtual_release + interval
            deadline = t - self._t0
            self.lateness.append(arrival - deadline)
            self._virtual_release = max(arrival, deadline)
            self._release = now
            return
        deadline = self._wall0 + (t - self._t0) / self.factor
        self.lateness.append(now - deadline)
        if now < deadline:
            self.sleep(deadline - now)
        self._release = self.clock()

    def finish(self) -> None:
        self.wall_time = self.clock() - self._wall0 if self._t0 is not None else 0.0

    def report(self) -> dict:
        """The timing report as a JSON-ready dict (seconds unless named fraction)."""
        lateness = np.asarray(self.lateness)
        ctrl = np.asarray(self.fmu_times.get(self.controller, []))
        wall = getattr(self, "wall_time", self.clock() - self._wall0 if self._t0 is not None else 0.0)
        sim = self.times[-1] - self._t0 if self.times else 0.0
        return {
            "paced": self.factor is not None,
            "factor": self.factor,
            "lateness_kind": "measured" if self.factor is not None else "projected at factor 1",
            "step_size": self.step_size,
            "sample_period": self.sample_period,
            "controller": self.controller,
            "points": len(self.times),
            "deadline_misses": int(np.sum(lateness > 0)),
            "lateness": summary(lateness),
            "simulated_time": sim,
            "wall_time": wall,
            "realtime_ratio": sim / wall if wall > 0 else float("nan"),
            "controller_compute_fraction": summary(ctrl / self.sample_period),
            "fmu_step_time": {name: summary(np.asarray(v)) for name, v in self.fmu_times.items()},
        }

    def points(self) -> dict[str, np.ndarray]:
        """Per communication point (shape (n,), s): time, step_wall, lateness, <instance>.doStep."""
        out = {"time": np.asarray(self.times), "step_wall": np.asarray(self.step_wall),
               "lateness": np.asarray(self.lateness)}
        out.update({f"{name}.doStep": np.asarray(v) for name, v in sorted(self.fmu_times.items())})
        return out


def write_timing(out_dir: Path, report: Mapping, points: Mapping[str, np.ndarray]) -> list[Path]:
    """Write timing.json (the report), timing.csv (one row a point) and timing.png into out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "timing.json", out_dir / "timing.csv", out_dir / "timing.png"]
    paths[0].write_text(json.dumps(_nan_to_null(report), indent=2) + "\n")
    with paths[1].open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(points))
        writer.writerows(zip(*(map(repr, np.asarray(v).tolist()) for v in points.values())))
    _plot(paths[2], report, points)
    return paths


def _nan_to_null(value: object) -> object:
    """`value` with every NaN float replaced by None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _nan_to_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_null(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value


def _plot(path: Path, report: Mapping, points: Mapping[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    name, period = report["controller"], report["sample_period"]
    ctrl = np.asarray(points.get(f"{name}.doStep", [])) / period
    if len(ctrl):
        ax1.hist(ctrl, bins=50, color="tab:blue")
        ax1.axvline(1.0, color="tab:red", label="sample period")
        ax1.axvline(np.percentile(ctrl, 99), color="k", ls="--", label="p99")
        ax1.legend()
    ax1.set_xlabel(f"{name} doStep time / sample period ({period:g} s)")
    ax1.set_ylabel("steps")
    ax1.set_title("controller compute time")
    ax2.hist(np.asarray(points["lateness"]) * 1e3, bins=50, color="tab:gray")
    ax2.axvline(0.0, color="tab:red", label="deadline")
    ax2.legend()
    ax2.set_xlabel(f"lateness of each communication point, ms ({report['lateness_kind']})")
    ax2.set_title(f"{report['deadline_misses']} deadline misses")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def format_report(report: Mapping) -> str:
    """The timing report as a few lines for the screen (one line if no point was recorded)."""
    if not report["points"]:
        return "timing: no communication point recorded (the run failed before its first step)"
    pace = f"paced at factor {report['factor']:g}" if report["paced"] else "not paced (as fast as possible)"
    lat = report["lateness"]
    cf = report["controller_compute_fraction"]
    lines = [
        f"timing: {report['points']} points, {pace}; {report['simulated_time']:g} s simulated in "
        f"{report['wall_time']:.3g} s wall ({report['realtime_ratio']:.3g}x real time)",
        f"  deadline misses: {report['deadline_misses']} of {report['points']} "
        f"(lateness {report['lateness_kind']}: p50 {lat['p50'] * 1e3:.3g} ms, p99 {lat['p99'] * 1e3:.3g} ms, "
        f"max {lat['max'] * 1e3:.3g} ms)",
        f"  {report['controller']} compute / sample period ({report['sample_period']:g} s): "
        f"p50 {cf['p50']:.3g}, p95 {cf['p95']:.3g}, p99 {cf['p99']:.3g}, max {cf['max']:.3g}",
    ]
    return "\n".join(lines)


REALTIME_KEYS = ("factor", "controller", "sample_period")


def _positive(table: Mapping, key: str, expected: str) -> float | None:
    """table[key] if it is a number > 0, None if absent; ScenarioError saying `expected` otherwise."""
    value = table.get(key)
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0):
        raise ScenarioError(f"[realtime]: {key} must be {expected}, got {value!r}")
    return value


def monitor_from_scenario(scenario: object, resolved: Mapping[str, object], factor: float | None = None) -> TimingMonitor:
    """The TimingMonitor of a scenario: its `[realtime]` table, overridden by `factor`.

    `[realtime]` keys: factor (pace every run of this scenario), controller (instance whose
    compute time is reported; default the instance with role "controller"), sample_period (s;
    default the controller's `sample_time` parameter or start value, else the step size).
    factor: the CLI's `--realtime` value (None: the scenario's factor, if any).
    """
    table = scenario.extras.get("realtime", {})
    if not isinstance(table, dict):
        raise ScenarioError("'realtime' must be a table: write it as [realtime]")
    reject_unknown_keys(table, REALTIME_KEYS, "[realtime]")
    h = scenario.experiment.step_size
    role = next((s.name for s in scenario.fmus if s.role == "controller"), "controller")
    controller = table.get("controller", role)
    names = [s.name for s in scenario.fmus]
    if "controller" in table and controller not in names:
        raise ScenarioError(f"[realtime]: controller {controller!r} is not an FMU instance (instances: {', '.join(names)})")
    period = _positive(table, "sample_period", "a number of seconds > 0")
    scenario_factor = _positive(table, "factor", "a number > 0 (1 = real time, 10 = ten times faster)")
    if period is None and controller in resolved:
        spec = next(s for s in scenario.fmus if s.name == controller)
        start = {v.name: v.start for v in resolved[controller].description.modelVariables}
        period = spec.parameters.get("sample_time", start.get("sample_time"))
    period = max(float(period), h) if period is not None else h
    return TimingMonitor(h, sample_period=period, factor=factor if factor is not None else scenario_factor,
                         controller=controller)
