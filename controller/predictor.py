"""Measurement-delay compensation: the delayed state predicted forward with the nominal model (eq. 5).

A measurement that arrives d samples late is the state chi(t_k - d h). The commands applied
over [t_k - d h, t_k] are the controller's own, so the state now is predicted by integrating
eq. 5, M nu_dot = tau - C(nu) nu - D nu + tau_d_hat, from the measured state over the d
samples with each command held over its sample (as the actuator holds it) and the
disturbance estimate held or forecast (Smith-predictor-style compensation; the model mismatch is left to
the feedback and the observer). With an actuation delay of a samples the window runs on to when
the command acts: d + a samples (controller/tracking.py).
"""
from __future__ import annotations

import math

import numpy as np

from .vessel import VesselParams, dynamics

# Longest RK4 substep (s): the fastest pole of eq. 5 at Table 1 values is d22/m22 = 0.5 1/s,
# so the local error ~ (0.5 * 0.05)^5 / 120 per substep is far below any sensor noise.
MAX_SUBSTEP = 0.05


def predict(chi, commands, tau_d_hat, params: VesselParams, h: float) -> np.ndarray:
    """chi (6,) advanced over len(commands) samples of h (s); commands (d, 2) [N, N.m], oldest first.

    tau_d_hat (3,) [N, N, N.m] is held over the window, or (d, 3) one per sample (a forecast,
    held over its sample). Classic RK4 with fixed substeps of at
    most `MAX_SUBSTEP` rather than scipy's solve_ivp: its set-up per call costs more than the
    whole controller step, and the window is short and smooth (the input is piecewise constant
    with breaks on the sample grid, where the substeps end).
    """
    x = np.array(chi, dtype=float)
    n = math.ceil(h / MAX_SUBSTEP - 1e-9)
    dt = h / n
    for tau, tau_d in zip(commands, np.broadcast_to(tau_d_hat, (len(commands), 3))):
        for _ in range(n):
            k1 = dynamics(x, tau, params, tau_d)
            k2 = dynamics(x + 0.5 * dt * k1, tau, params, tau_d)
            k3 = dynamics(x + 0.5 * dt * k2, tau, params, tau_d)
            k4 = dynamics(x + dt * k3, tau, params, tau_d)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
