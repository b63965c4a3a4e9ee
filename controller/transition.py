"""Transition process: Han's tracking differentiator (eq. 7-8) and the switching of eq. 9.

The differentiator runs on x and y independently, starts at the vessel's initial
position at rest, and tracks the reference position as eq. 9 prints it:
u_f = fhan(x1 - eta_R, x2, k_r, dt), x1 <- x1 + dt x2, x2 <- x2 + dt u_f.
Its (x1, x2, u_f) are the position, velocity and acceleration handed to the flatness
step (jerk taken as zero) until the vessel first comes within `switch_distance` of the
true reference point; from then on the switch is latched to the true reference.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _fsg(x: np.ndarray, d: float) -> np.ndarray:
    return (np.sign(x + d) - np.sign(x - d)) / 2.0


def fhan(x1: np.ndarray, x2: np.ndarray, k_r: float, dt: float) -> np.ndarray:
    """Han's time-optimal synthesis function, eq. 8, elementwise; |fhan| <= k_r (m/s2)."""
    d = k_r * dt * dt
    a0 = x1 + dt * x2
    a1 = np.sqrt(d * (d + 8.0 * np.abs(a0)))
    a2 = dt * x2 + np.sign(a0) * (a1 - d) / 2.0
    a = (x1 + 2.0 * dt * x2) * _fsg(a0, d) + a2 * (1.0 - _fsg(a0, d))
    return -k_r * (a / d) * _fsg(a, d) - k_r * np.sign(a) * (1.0 - _fsg(a, d))


@dataclass(frozen=True)
class TransitionSettings:
    """The transition process's settings (ControllerConfig fields): the acceleration bound k_r (m/s2) of
    eq. 8 and the distance (m) below which eq. 9 switches to the true reference."""

    k_r: float
    switch_distance: float


class TrackingDifferentiator:
    """Eq. 7/9 on (x, y): state x1 (2,) m, x2 (2,) m/s; sample time dt (s), k_r (m/s2)."""

    def __init__(self, settings: TransitionSettings, initial_position, dt: float):
        self.k_r, self.dt = float(settings.k_r), float(dt)
        self.x1 = np.array(initial_position, dtype=float)
        self.x2 = np.zeros(2)

    def step(self, target: np.ndarray) -> np.ndarray:
        """(3, 2) rows (x1, x2, u_f) at this sample, then advance one sample towards target (2,)."""
        u_f = fhan(self.x1 - target, self.x2, self.k_r, self.dt)
        out = np.array([self.x1, self.x2, u_f])
        self.x1 = self.x1 + self.dt * self.x2
        self.x2 = self.x2 + self.dt * u_f
        return out


class Switch:
    """Eq. 9's switch, latched: once dis <= switch_distance (m) the true reference is used for good."""

    def __init__(self, settings: TransitionSettings):
        self.distance = float(settings.switch_distance)
        self.latched = False

    def update(self, dis: float) -> bool:
        """Latch if dis (m) <= distance; True once latched."""
        self.latched = self.latched or dis <= self.distance
        return self.latched
