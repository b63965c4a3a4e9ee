"""Run-time consistency monitors of the beyond-the-paper parts (the sway-consistent reference, the
wave model): each blends back to the paper's method where its model does not describe the vessel.

A part's model makes a prediction each sample that the paper's method makes too, in a simpler
form; the monitor compares the two prediction residuals on the measured motion:

- the sway-consistent reference (`sway_reference`) predicts the vessel's sway velocity v_R; the
  paper's reference (eq. 6, Assumption 1) predicts v = 0. Residuals v - v_R and v (m/s);
- the wave model (`wave_observer`) predicts the mean disturbance over the coming sample from its
  bias and oscillator; the paper's observer (eq. 11) holds its estimate. Residuals: the wave
  model's innovation z_k / h - H x^_k / h and z_k / h - tau_d_hat (the paper's estimate at the
  sample's start), summed over the three axes (N, N.m taken alike).

Each residual (3 axes; the sway one has one) is first low-passed with the time constant
`prefilter` (s): for the wave model RESIDUAL_SMOOTHING, 1 s, since white velocity noise enters
its residuals differenced, adds the same power to both and pulls q towards 1 (unfiltered, the
HIL case's noise turned the wave model off); the sway residuals are velocities, where the noise
is small against the sway and the filter's lag cost more than it saved (station keeping on
CyberShip II 0.86 m RMS with it, 0.58 m without); the sum of its squares is then averaged by a
first-order low-pass of time constant `memory` (s), and the ratio q = sqrt((P_model + floor^2) / (P_paper + floor^2)) says how much of what the paper's
method leaves unexplained the part's model explains (q << 1: it describes the vessel; q near 1
or above: it does not; `floor`, in the residual's unit, keeps q near 1 where both residuals are
negligible, so that a part without anything to explain falls back too). With hysteresis the part
turns off when q rises above `off_ratio` and on again when q falls below `on_ratio` < off_ratio;
its weight w (1: the part's model, 0: the paper's method) moves towards that at the rate
1 / `blend_time` per second, so the handover is continuous. The controller updates a monitor
only while its part runs past the start (the crab-angle ODE once the transition process has
handed over; the wave model once its oscillators run, after its bias-only start), where both residuals hold the start's
transient; and q decides only after a warm-up: `memory` seconds of updates (the averages filled),
WAVE_WARM_UP for the wave monitor (its oscillators converge first). A longer warm-up is no
safer: the part runs unchecked meanwhile (10 s for the sway monitor let station keeping on
CyberShip II diverge, 24 m RMS; with 5 s the monitor turns it off in time).
"""
from __future__ import annotations

import math


class ConsistencyMonitor:
    """The low-passed residual powers, the ratio q, the hysteresis state and the weight w of one part."""

    def __init__(self, sample_time: float, memory: float, off_ratio: float, on_ratio: float, blend_time: float,
                 floor: float, prefilter: float = 0.0, warm_up: float | None = None):
        if not 0.0 < on_ratio < off_ratio:
            raise ValueError(f"on_ratio = {on_ratio!r}, off_ratio = {off_ratio!r}: need 0 < on_ratio < off_ratio")
        self.h = float(sample_time)
        self.smoothing = -math.expm1(-self.h / memory)  # 1 - exp(-h / memory)
        self.off_ratio, self.on_ratio = float(off_ratio), float(on_ratio)
        self.step = self.h / blend_time  # the weight's move per sample
        self.floor2 = float(floor) ** 2
        self.prefilter = 1.0 if prefilter == 0.0 else -math.expm1(-self.h / prefilter)  # 1: none
        self.model_residual, self.paper_residual = [0.0] * 3, [0.0] * 3  # the low-passed residuals
        self.model_power = self.paper_power = 0.0
        self.ratio = 0.0  # q; 0 until the first update
        self.updates = 0
        self.warm_up = math.ceil((memory if warm_up is None else warm_up) / self.h)  # updates before q decides
        self.active = True
        self.weight = 1.0

    def update(self, model_residual, paper_residual) -> None:
        """One sample: the residuals (3 numbers) of the part's model and of the paper's method."""
        model2 = paper2 = 0.0
        for i in range(3):
            self.model_residual[i] += self.prefilter * (float(model_residual[i]) - self.model_residual[i])
            self.paper_residual[i] += self.prefilter * (float(paper_residual[i]) - self.paper_residual[i])
            model2 += self.model_residual[i] * self.model_residual[i]
            paper2 += self.paper_residual[i] * self.paper_residual[i]
        self.model_power += self.smoothing * (model2 - self.model_power)
        self.paper_power += self.smoothing * (paper2 - self.paper_power)
        self.ratio = math.sqrt((self.model_power + self.floor2) / (self.paper_power + self.floor2))
        self.updates += 1
        if self.updates < self.warm_up:
            return
        if self.active and self.ratio > self.off_ratio:
            self.active = False
        elif not self.active and self.ratio < self.on_ratio:
            self.active = True
        target = 1.0 if self.active else 0.0
        self.weight = min(max(target, self.weight - self.step), self.weight + self.step)

    def get_state(self) -> dict:
        return {"model_residual": list(self.model_residual), "paper_residual": list(self.paper_residual),
                "model_power": self.model_power, "paper_power": self.paper_power, "ratio": self.ratio,
                "updates": self.updates, "active": self.active, "weight": self.weight}

    def set_state(self, state: dict) -> None:
        self.model_power, self.paper_power, self.ratio, self.weight = (
            float(state[k]) for k in ("model_power", "paper_power", "ratio", "weight"))
        self.updates, self.active = int(state["updates"]), bool(state["active"])
        self.model_residual = [float(v) for v in state["model_residual"]]
        self.paper_residual = [float(v) for v in state["paper_residual"]]


# The monitors' settings (the same for both parts; module docstring):
MEMORY = 5.0  # s: time constant of the residual powers' low-pass, and the warm-up
OFF_RATIO = 0.9  # q above it: the sway part turns off
WAVE_OFF_RATIO = 1.0  # q above it: the wave part turns off (its model explains less than the paper's observer);
#                       the HIL case's velocity noise holds its q near 0.7-0.9, and the thrust loss there reached 0.91
ON_RATIO = 0.4  # q below it: the part turns on again
BLEND_TIME = 5.0  # s for the weight to move from 1 to 0 or back
RESIDUAL_SMOOTHING = 1.0  # s: time constant of the residuals' low-pass
SWAY_FLOOR = 0.005  # m/s: residual floor of the sway monitor
WAVE_FLOOR = 0.05  # N (N.m): residual floor of the wave monitor
WAVE_WARM_UP = 8.0  # s: the wave monitor's warm-up: its oscillators, started from zero, converge (q above 1
#                     on the paper's vessel until 11 s after they start, at 0.55 after 8 s)


def sway_monitor(sample_time: float) -> ConsistencyMonitor:
    """The sway-consistent reference's monitor (its residuals unfiltered: module docstring)."""
    return ConsistencyMonitor(sample_time, MEMORY, OFF_RATIO, ON_RATIO, BLEND_TIME, SWAY_FLOOR)


def wave_monitor(sample_time: float) -> ConsistencyMonitor:
    """The wave model's monitor."""
    return ConsistencyMonitor(sample_time, MEMORY, WAVE_OFF_RATIO, ON_RATIO, BLEND_TIME, WAVE_FLOOR,
                              RESIDUAL_SMOOTHING, WAVE_WARM_UP)


def blend(paper, model, weight: float):
    """paper + weight (model - paper), exactly one of them at weight 0 and 1."""
    if weight >= 1.0:
        return model
    if weight <= 0.0:
        return paper
    return paper + weight * (model - paper)
