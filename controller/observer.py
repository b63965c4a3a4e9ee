"""Nonlinear disturbance observer of eq. 11 with the sign of eq. 10, exactly discretised.

Continuous form (corrected sign, docs/design.md): tau_d_hat = z + L M nu,
z_dot = -L tau_d_hat - L (-C(nu) nu - D nu + tau), L = diag(l), i.e. z_dot = -L (z + w) with
w = L M nu - C(nu) nu - D nu + tau; the estimate error then obeys e_dot = tau_d_dot - L e.
The paper prints +M^-1 C(nu) nu; with it the estimate converges to tau_d - 2 C(nu) nu.

Discretisation: z_dot = -L (z + w(t)) is linear in z. Over a sample [t_k, t_k + h] the
applied tau is held (as the actuator holds it) and nu is taken linear between its two
measurements (first-order hold); the solution is then exact:
z_{k+1} = a z_k - (1 - a) w_k - beta (w_{k+1} - w_k), a = e^{-l h},
beta = (1 - a) - (1 - a - a l h) / (l h), elementwise. The pole a lies in (0, 1) for every
h > 0 and l > 0: stable for any sample time. (Holding nu too would leave an O(h) lag in
the estimate whenever nu changes.) So the propagation over a sample happens when the
next measurement arrives: `estimate(nu_k)` first advances z from t_{k-1}, then estimates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .vessel import VesselParams, coriolis


@dataclass(frozen=True)
class ObserverSettings:
    """The observer's settings (ControllerConfig fields): the vessel model, the gains l (3,) 1/s, and
    paper_printed_signs, which reproduces the paper's +C(nu) nu of eq. 11 (for comparison only)."""

    params: VesselParams
    observer_gains: tuple
    paper_printed_signs: bool


class DisturbanceObserver:
    """NDO on nu = [u, v, r] (m/s, m/s, rad/s); gains l (3,) 1/s; estimate tau_d_hat (3,) [N, N, N.m]."""

    def __init__(self, settings: ObserverSettings, sample_time: float, initial_nu):
        """The observer sampled every sample_time (s), starting from nu = initial_nu (3,) with a zero estimate."""
        params = self.params = settings.params
        self.l = np.asarray(settings.observer_gains, dtype=float)
        self.LM = self.l * np.diag(params.M)
        self.d = np.diag(params.D)
        lh = self.l * sample_time
        self.decay = np.exp(-lh)
        self.beta = (1.0 - self.decay) - (1.0 - self.decay - self.decay * lh) / lh
        self.coriolis_sign = 1.0 if settings.paper_printed_signs else -1.0
        self.z = -self.LM * np.asarray(initial_nu, dtype=float)  # the estimate starts at zero
        self.w_prev: np.ndarray | None = None  # w at the last sample, with the tau applied then
        self.tau_prev: np.ndarray | None = None

    def _w(self, nu: np.ndarray, tau3: np.ndarray) -> np.ndarray:
        return self.LM * nu + self.coriolis_sign * coriolis(nu, self.params) - self.d * nu + tau3

    def estimate(self, nu: np.ndarray) -> np.ndarray:
        """Advance z to this sample with the measured nu (3,), then return tau_d_hat (3,)."""
        if self.tau_prev is not None:
            w_now = self._w(nu, self.tau_prev)
            self.z = self.decay * self.z - (1.0 - self.decay) * self.w_prev - self.beta * (w_now - self.w_prev)
            self.tau_prev = None
        return self.z + self.LM * nu

    def hold(self, nu: np.ndarray, tau3: np.ndarray) -> None:
        """Record this sample's nu (3,) and the applied tau3 = [tau_u, 0, tau_r] held until the next one."""
        self.w_prev = self._w(nu, tau3)
        self.tau_prev = np.array(tau3, dtype=float)

    def get_state(self) -> dict:
        return {"z": self.z.copy(), "w_prev": None if self.w_prev is None else self.w_prev.copy(),
                "tau_prev": None if self.tau_prev is None else self.tau_prev.copy()}

    def set_state(self, state: dict) -> None:
        self.z = np.array(state["z"])
        self.w_prev = None if state["w_prev"] is None else np.array(state["w_prev"])
        self.tau_prev = None if state["tau_prev"] is None else np.array(state["tau_prev"])
