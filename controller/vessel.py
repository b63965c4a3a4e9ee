"""3-DOF surface-vessel model of eq. 1/5 (Wang et al. 2022) and its Jacobians (eq. 13-14).

State chi (6,) = [x, y, psi, u, v, r] (m, m, rad, m/s, m/s, rad/s); actuated input
tau (2,) = [tau_u, tau_r] (N, N.m), the sway force being zero (underactuated);
disturbance tau_d (3,) = [tau_du, tau_dv, tau_dr] (N, N, N.m).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .limits import check, declare


@dataclass(frozen=True)
class VesselParams:
    """Inertia (kg, kg, kg.m2) and linear damping (kg/s, kg/s, kg.m2/s); Table 1 defaults.

    Each field's metadata holds its description, unit and limits (the controller FMU's parameters)."""

    m11: float = field(default=25.8, metadata=declare("surge inertia incl. added mass", "kg", low=0, low_open=True))
    m22: float = field(default=33.8, metadata=declare("sway inertia incl. added mass", "kg", low=0, low_open=True))
    m33: float = field(default=2.76, metadata=declare("yaw inertia incl. added mass", "kg.m2", low=0, low_open=True))
    d11: float = field(default=12.0, metadata=declare("linear surge damping", "kg/s", low=0, low_open=True))
    d22: float = field(default=17.0, metadata=declare("linear sway damping", "kg/s", low=0, low_open=True))
    d33: float = field(default=0.5, metadata=declare("linear yaw damping", "kg.m2/s", low=0, low_open=True))

    def __post_init__(self):
        check(self, {})

    @property
    def M(self) -> np.ndarray:
        """Inertia matrix (3, 3)."""
        return np.diag([self.m11, self.m22, self.m33])

    @property
    def D(self) -> np.ndarray:
        """Linear damping matrix D (3, 3)."""
        return np.diag([self.d11, self.d22, self.d33])

    def C(self, nu: np.ndarray) -> np.ndarray:
        """Coriolis-centripetal matrix C(nu) (3, 3) of eq. 1."""
        u, v, _ = nu
        return np.array([
            [0.0, 0.0, -self.m22 * v],
            [0.0, 0.0, self.m11 * u],
            [self.m22 * v, -self.m11 * u, 0.0],
        ])


def coriolis(nu, params: VesselParams) -> np.ndarray:
    """C(nu) nu (3,) of eq. 1."""
    u, v, r = np.asarray(nu, dtype=float).tolist()  # Python floats: cheaper scalar math
    return np.array([-params.m22 * v * r, params.m11 * u * r, (params.m22 - params.m11) * u * v])


def dynamics(chi, tau, params: VesselParams, tau_d=None) -> np.ndarray:
    """chi_dot (6,) of eq. 1: eta_dot = J(psi) nu, M nu_dot = tau - C(nu) nu - D nu + tau_d."""
    x, y, psi, u, v, r = chi
    tau_u, tau_r = tau
    du, dv, dr = (0.0, 0.0, 0.0) if tau_d is None else tau_d
    p = params
    c, s = np.cos(psi), np.sin(psi)
    return np.array([
        u * c - v * s,
        u * s + v * c,
        r,
        (p.m22 * v * r - p.d11 * u + tau_u + du) / p.m11,
        (-p.m11 * u * r - p.d22 * v + dv) / p.m22,
        ((p.m11 - p.m22) * u * v - p.d33 * r + tau_r + dr) / p.m33,
    ])


def jacobians(chi, tau, params: VesselParams) -> tuple[np.ndarray, np.ndarray]:
    """A = df/dchi (6, 6) and B = df/dtau (6, 2) of the nominal model at (chi, tau) (eq. 13-14).

    B does not depend on the point; A does not depend on tau (the model is affine in tau).
    """
    _, _, psi, u, v, r = np.asarray(chi, dtype=float).tolist()  # Python floats: cheaper scalar math
    p = params
    c, s = math.cos(psi), math.sin(psi)
    A = np.array([
        [0.0, 0.0, -u * s - v * c, c, -s, 0.0],
        [0.0, 0.0, u * c - v * s, s, c, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, -p.d11 / p.m11, p.m22 * r / p.m11, p.m22 * v / p.m11],
        [0.0, 0.0, 0.0, -p.m11 * r / p.m22, -p.d22 / p.m22, -p.m11 * u / p.m22],
        [0.0, 0.0, 0.0, (p.m11 - p.m22) * v / p.m33, (p.m11 - p.m22) * u / p.m33, -p.d33 / p.m33],
    ])
    B = np.zeros((6, 2))
    B[3, 0] = 1.0 / p.m11
    B[5, 1] = 1.0 / p.m33
    return A, B
