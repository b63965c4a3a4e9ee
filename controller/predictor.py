"""Measurement-delay compensation: the delayed state predicted forward with the nominal model (eq. 5).

A measurement that arrives d samples late is the state chi(t_k - d h). The commands applied
over [t_k - d h, t_k] are the controller's own, so the state now is predicted by integrating
eq. 5, M nu_dot = tau - C(nu) nu - D nu + tau_d_hat, from the measured state over the d
samples with each command held over its sample (as the actuator holds it) and the
disturbance estimate held or forecast (Smith-predictor-style compensation; the model mismatch is left to
the feedback and the observer). With an actuation delay of a samples the window runs on to when
the command acts: d + a samples (controller/tracking.py).

Over that window the disturbance moves on. Held at the estimate of the measurement's time it lags by
the window: a Jacobi run (a = 1) of Case I `best` tracked to 0.0063 m against the delay-free
0.0039 m, with the state predicted to 5e-6 m, and the same run with the true disturbance over the
command's sample and the MPC's horizon to 0.0024 m. So the disturbance is extrapolated from the
estimate's trend (`DisturbanceTrend`), its change over the last sample: the command acts with the
estimate a delay-free controller would have then, estimate + (d + a) trend, and the window uses the
disturbance of each of its samples (controller/tracking.py `_extrapolate`). An estimate that moves
faster than an external disturbance does is not one: it holds the response of a vessel the model
does not describe (masses x 0.25 under Jacobi: a limit cycle at 11 rad/s, the estimate's rate
~250 N/s against ~1 N/s on the paper's vessel), and extrapolating it breaks the loop (a 60 s
stand-in run of Case I: 27 m RMS against 2.8 m held). So the trend is weighted by 1 / (1 + q), q = (rho / TREND_RATE_SCALE)^4, rho
the recent peak of its rate per axis (decay time TREND_MEMORY): followed at the paper's wave
(1 N/s: weight 0.94), dropped where the estimate races (the estimate then held, as before).
Only with an actuation delay: a measurement delay alone keeps the estimate held (or forecast) over
its window, as sensor noise passes the trend (scenarios/case2_hil.toml `best`, 0.2 s: 0.0196 m RMS
extrapolated against 0.0156 m held).
"""
from __future__ import annotations

import math

import numpy as np

from .vessel import VesselParams, dynamics

TREND_RATE_SCALE = 2.0  # N/s (N.m/s in yaw): a disturbance estimate moving faster is followed less (module docstring)
TREND_MEMORY = 5.0  # s: decay time of the recent peak rate of the estimate
# Longest RK4 substep (s): the fastest pole of eq. 5 at Table 1 values is d22/m22 = 0.5 1/s,
# so the local error ~ (0.5 * 0.05)^5 / 120 per substep is far below any sensor noise.
MAX_SUBSTEP = 0.05
SUBSTEP_SLACK = 1e-9  # h / MAX_SUBSTEP this far above a whole number (round-off) takes no extra substep


def predict(chi, commands, tau_d_hat, params: VesselParams, h: float) -> np.ndarray:
    """chi (6,) advanced over len(commands) samples of h (s); commands (d, 2) [N, N.m], oldest first.

    tau_d_hat (3,) [N, N, N.m] is held over the window, or (d, 3) one per sample (a forecast,
    held over its sample). Classic RK4 with fixed substeps of at
    most `MAX_SUBSTEP` rather than scipy's solve_ivp: its set-up per call costs more than the
    whole controller step, and the window is short and smooth (the input is piecewise constant
    with breaks on the sample grid, where the substeps end).
    """
    x = np.array(chi, dtype=float)
    n = math.ceil(h / MAX_SUBSTEP - SUBSTEP_SLACK)
    dt = h / n
    for tau, tau_d in zip(commands, np.broadcast_to(tau_d_hat, (len(commands), 3))):
        for _ in range(n):
            k1 = dynamics(x, tau, params, tau_d)
            k2 = dynamics(x + 0.5 * dt * k1, tau, params, tau_d)
            k3 = dynamics(x + 0.5 * dt * k2, tau, params, tau_d)
            k4 = dynamics(x + dt * k3, tau, params, tau_d)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class DisturbanceTrend:
    """The disturbance estimate's change over the last sample (3,) [N, N, N.m], weighted (module docstring)."""

    def __init__(self, h: float):
        self.h, self.decay = float(h), math.exp(-h / TREND_MEMORY)
        self.previous: np.ndarray | None = None  # the estimate of the last sample
        self.peak = np.zeros(3)  # rho (N/s, N/s, N.m/s)

    def update(self, estimate) -> np.ndarray:
        """Record this sample's estimate (3,) and return its trend per sample (zero at the first)."""
        estimate = np.array(estimate, dtype=float)
        change = np.zeros(3) if self.previous is None else estimate - self.previous
        self.previous = estimate
        self.peak = np.maximum(np.abs(change) / self.h, self.peak * self.decay)
        return change / (1.0 + (self.peak / TREND_RATE_SCALE) ** 4)

    def get_state(self) -> dict:
        return {"previous": None if self.previous is None else self.previous.copy(), "peak": self.peak.copy()}

    def set_state(self, state: dict) -> None:
        self.previous = None if state["previous"] is None else np.array(state["previous"])
        self.peak = np.array(state["peak"])
