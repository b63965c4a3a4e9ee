"""Sway-consistent reference (beyond the paper): the crab angle beta from the sway equation of eq. 5.

The paper's eq. 6 takes v_R = 0 (Assumption 1), which violates the sway equation of eq. 5
on curves; (x, y) is not a flat output when m11 != m22. Here the reference heading is
psi_R = chi_p + beta, with the path's course chi_p = atan2(y_dot, x_dot), its speed
V = |(x_dot, y_dot)| (m/s) and the crab angle beta (rad). The path velocity in the body frame
at psi_R gives u_R = V cos(beta), v_R = -V sin(beta), and r_R = chi_p_dot + beta_dot.
Inserted in the sway equation m22 v_dot + m11 u r + d22 v = tau_dv (tau_v = 0) this is the
first-order ODE

    beta_dot = f(beta) = [tau_dv + (m22 V_dot + d22 V) sin(beta) - m11 V chi_p_dot cos(beta)]
                         / ((m11 - m22) V cos(beta)),

driven by the path (V, V_dot, chi_p_dot) and the observer's lateral estimate tau_dv_hat (N):
its equilibrium is the crab angle that holds the vessel against a side force. Linearised,
df/dbeta = -(d22 + m22 V_dot / V) / (m22 - m11) at beta = 0: stable for forward motion
(V cos beta > 0) when m22 > m11 and V_dot / V > -d22 / m22 (time constant (m22 - m11) / d22
= 0.47 s with Table 1). u_R, v_R, r_R then give tau_uR and tau_rR from the surge and yaw
equations of eq. 5 (with v_R != 0):
tau_uR = m11 u_dot_R - m22 v_R r_R + d11 u_R, tau_rR = m33 r_dot_R - (m11 - m22) u_R v_R + d33 r_R,
with r_dot_R = chi_p_ddot + beta_ddot, beta_ddot = f_beta f + f_V V_dot + f_Vdot V_ddot
+ f_chi chi_p_ddot (the estimate tau_dv_hat held: its derivative is taken as zero).

Integration: beta is advanced over one sample h by classical RK4 with the path inputs
extended by their first-order Taylor expansion (V + V_dot s, V_dot + V_ddot s,
chi_p_dot + chi_p_ddot s) and tau_dv_hat held. A fixed-step scheme keeps the cost per sample
fixed and the state bit-exact on restore (solve_ivp's adaptive start costs more than the
whole step); |h df/dbeta| = 0.21 at h = 0.1 s, deep inside RK4's stability region.

Start and low speed: while the transition process (eq. 7-9) is active, and whenever the path
speed is below `speed_floor` (m/s), the paper's reference (eq. 6, v_R = 0) is used and beta
is held at 0. The transition's path starts at rest, where the heading is ill-defined and a
side force cannot be balanced (d22 V small): started at the speed floor, the ODE drives beta
towards asin(tau_dv / (d22 V)) ~ 0.6 rad within 0.5 s and tau_r to 39 N.m. The ODE starts
from beta = 0 (psi_R continuous) once the switch of eq. 9 has latched and the speed is above
the floor. beta is limited to +-BETA_MAX (the ODE is singular at |beta| = pi/2).

The MPC linearises about chi_R with v_R != 0 (`vessel.jacobians` is general). The terminal
cost (`terminal`) is designed at (max(u_R, speed_floor), r_R) with v = 0 and uses the rotation
invariance in psi only, which v_R != 0 does not touch; u_R = V cos(beta) stays above the
floor on the shipped paths (|beta| < 0.2 rad).
"""
from __future__ import annotations

import math

import numpy as np

from .flatness import reference as paper_reference
from .flatness import wrap_angle
from .vessel import VesselParams

REFERENCE_MODELS = ("paper", "sway_consistent")
BETA_MAX = math.pi / 4.0  # rad: crab-angle limit


def _path(derivs: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """(chi_p, V, V_dot, V_ddot, chi_p_dot, chi_p_ddot) of the path from derivs (4, 2), V > 0."""
    (_, _), (xd, yd), (xdd, ydd), (xddd, yddd) = derivs
    s2 = xd * xd + yd * yd
    V = math.sqrt(s2)
    dot = xd * xdd + yd * ydd
    cross = ydd * xd - xdd * yd
    V_dot = dot / V
    V_ddot = (xdd * xdd + ydd * ydd + xd * xddd + yd * yddd) / V - dot * dot / (V * s2)
    chi_dot = cross / s2
    chi_ddot = ((yddd * xd - xddd * yd) * s2 - 2.0 * dot * cross) / (s2 * s2)
    return math.atan2(yd, xd), V, V_dot, V_ddot, chi_dot, chi_ddot


class SwayReference:
    """The crab-angle state beta (rad) and the sway-consistent chi_R (6,), tau_R (2,) of each sample."""

    def __init__(self, params: VesselParams, h: float, speed_floor: float):
        if params.m22 <= params.m11:
            raise ValueError(f"reference_model = 'sway_consistent' needs m22 > m11 (m11 = {params.m11}, "
                             f"m22 = {params.m22}): the crab-angle ODE is unstable for forward motion "
                             "otherwise; use reference_model = 'paper'")
        self.params, self.h, self.speed_floor = params, float(h), float(speed_floor)
        self.beta = 0.0

    def rate(self, beta: float, V: float, V_dot: float, chi_dot: float, tau_dv: float) -> float:
        """beta_dot = f(beta) (rad/s) of the module docstring."""
        p = self.params
        sb, cb = math.sin(beta), math.cos(beta)
        return ((tau_dv + (p.m22 * V_dot + p.d22 * V) * sb - p.m11 * V * chi_dot * cb)
                / ((p.m11 - p.m22) * V * cb))

    def _advance(self, V, V_dot, V_ddot, chi_dot, chi_ddot, tau_dv) -> None:
        """beta <- beta(t + h): RK4, path inputs by first-order Taylor expansion, tau_dv held."""
        h = self.h

        def f(beta, s):
            return self.rate(beta, V + V_dot * s, V_dot + V_ddot * s, chi_dot + chi_ddot * s, tau_dv)

        b = self.beta
        k1 = f(b, 0.0)
        k2 = f(b + 0.5 * h * k1, 0.5 * h)
        k3 = f(b + 0.5 * h * k2, 0.5 * h)
        k4 = f(b + h * k3, h)
        self.beta = min(max(b + h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0, -BETA_MAX), BETA_MAX)

    def reference(self, derivs: np.ndarray, tau_dv: float, previous_heading: float, hold: bool = False
                  ) -> tuple[np.ndarray, np.ndarray]:
        """chi_R (6,), tau_R (2,) [N, N.m] at this sample from derivs (4, 2) and tau_dv (N); advances beta.

        hold: use the paper's reference and keep beta at 0 (the transition process is active).
        """
        derivs = np.asarray(derivs, dtype=float)
        if hold or math.hypot(*derivs[1]) < self.speed_floor:
            self.beta = 0.0
            return paper_reference(derivs, self.params, previous_heading)
        p = self.params
        chi_p, V, V_dot, V_ddot, chi_dot, chi_ddot = _path(derivs)
        beta = self.beta
        sb, cb = math.sin(beta), math.cos(beta)
        den = (p.m11 - p.m22) * V * cb
        f = self.rate(beta, V, V_dot, chi_dot, tau_dv)
        # partial derivatives of f (module docstring) for beta_ddot
        f_beta = ((p.m22 * V_dot + p.d22 * V) * cb + p.m11 * V * chi_dot * sb) / den + f * sb / cb
        f_V = (p.d22 * sb - p.m11 * chi_dot * cb) / den - f / V
        f_Vdot = p.m22 * sb / den
        f_chi = -p.m11 * V * cb / den
        beta_ddot = f_beta * f + f_V * V_dot + f_Vdot * V_ddot + f_chi * chi_ddot
        psi = previous_heading + wrap_angle(chi_p + beta - previous_heading)
        u, v, r = V * cb, -V * sb, chi_dot + f
        u_dot = V_dot * cb - V * sb * f
        r_dot = chi_ddot + beta_ddot
        chi_R = np.array([derivs[0, 0], derivs[0, 1], psi, u, v, r])
        tau_R = np.array([p.m11 * u_dot - p.m22 * v * r + p.d11 * u,
                          p.m33 * r_dot - (p.m11 - p.m22) * u * v + p.d33 * r])
        self._advance(V, V_dot, V_ddot, chi_dot, chi_ddot, tau_dv)
        return chi_R, tau_R
