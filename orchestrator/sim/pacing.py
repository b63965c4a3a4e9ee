"""Real-time pacing and the timing measurements of a run (`TimingMonitor`).

`TimingMonitor` is a master observer (`start` starts its clock after initialisation,
`after_step` measures each communication point). With `factor` set it paces the run:
communication point t_k is not passed before wall time start + (t_k - t_0) / factor
(factor 1 = real time, 10 = ten times faster). The schedule is absolute: a late point does
not shift the deadlines after it, so a controller that is slow once can catch up and one
that is always slow misses every deadline.

Measured at every point, paced or not:
- the wall time of the step (from the previous point's release to this point),
- each FMU's doStep wall time (as the master reports it),
- lateness = arrival - deadline (s, > 0 is a deadline miss). Unpaced runs have no wall-clock
  deadline; their lateness is projected: what it would be at factor 1 given the measured
  step times (arrival_k = max(arrival_{k-1}, deadline_{k-1}) + step time_k). So every run
  shows whether it would keep up with real time.
The controller's compute time per step is its doStep wall time as a fraction of its sample
period (p50, p95, p99, max); a fraction above 1 cannot keep real time. The files and the
screen lines of the report: orchestrator/report/timing.py.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from orchestrator.sim.hooks import Observer, System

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

    def start(self, t: float, system: System | None = None) -> None:
        """Start the wall clock at simulation time t (s), the first communication point (when
        it is due: System.wait_for_start)."""
        due = system.wait_for_start() if system is not None else None
        self._t0 = t
        self._wall0 = self._release = self.clock()
        if due is not None:  # the schedule of a remote unit's clock, not of this wake-up
            self._wall0 = due
        self._virtual_release = 0.0

    def after_step(self, t: float, step_index: int, system: System | None,
                   step_wall_times: Mapping[str, float]) -> None:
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
        """The timing report as a JSON-ready dict (seconds unless named fraction).

        wall_time: from the first communication point (after initialisation) to the end;
        stepping_speed: simulated s per second of it (`factor` is the pacing factor asked
        for; the run's `run_speed` metric also counts instantiation and initialisation).
        """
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
            "stepping_speed": sim / wall if wall > 0 else float("nan"),
            "controller_compute_fraction": summary(ctrl / self.sample_period),
            "fmu_step_time": {name: summary(np.asarray(v)) for name, v in self.fmu_times.items()},
        }

    def points(self) -> dict[str, np.ndarray]:
        """Per communication point (shape (n,), s): time, step_wall, lateness, <instance>.doStep."""
        out = {"time": np.asarray(self.times), "step_wall": np.asarray(self.step_wall),
               "lateness": np.asarray(self.lateness)}
        out.update({f"{name}.doStep": np.asarray(v) for name, v in sorted(self.fmu_times.items())})
        return out
