"""Nonlinear disturbance observer of eq. 11 with the sign of eq. 10, exactly discretised.

Continuous form (corrected sign, DESIGN.md): tau_d_hat = z + L M nu,
z_dot = -L tau_d_hat - L (-C(nu) nu - D nu + tau), L = diag(l). The paper prints
+M^-1 C(nu) nu; with it the estimate converges to tau_d - 2 C(nu) nu.

Discretisation: with nu and tau held over the sample h, z_dot = -L (z + w),
w = L M nu - C(nu) nu - D nu + tau, is linear with constant input, so the exact
(zero-order-hold) solution is z+ = e^{-l h} z - (1 - e^{-l h}) w elementwise. Its pole
e^{-l h} lies in (0, 1) for every h > 0 and l > 0: stable for any sample time.
"""
from __future__ import annotations

import numpy as np

from .vessel import VesselParams


class DisturbanceObserver:
    """NDO on nu = [u, v, r]; gains l (3,) in 1/s; estimate tau_d_hat (3,) [N, N, N.m]."""

    def __init__(self, params: VesselParams, gains, sample_time: float, initial_nu,
                 printed_sign: bool = False):
        """printed_sign=True reproduces the paper's +C(nu) nu of eq. 11 (for comparison only)."""
        self.params = params
        self.l = np.asarray(gains, dtype=float)
        self.M = params.M
        self.D = params.D
        self.decay = np.exp(-self.l * sample_time)
        self.coriolis_sign = 1.0 if printed_sign else -1.0
        self.z = -self.l * (self.M @ np.asarray(initial_nu, dtype=float))  # estimate starts at zero

    def estimate(self, nu: np.ndarray) -> np.ndarray:
        """tau_d_hat (3,) for the measured nu (3,)."""
        return self.z + self.l * (self.M @ nu)

    def update(self, nu: np.ndarray, tau3: np.ndarray) -> None:
        """Advance z over one sample with nu (3,) and the applied tau3 = [tau_u, 0, tau_r] held."""
        w = self.l * (self.M @ nu) + self.coriolis_sign * (self.params.C(nu) @ nu) - self.D @ nu + tau3
        self.z = self.decay * self.z - (1.0 - self.decay) * w
