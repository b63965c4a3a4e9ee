"""Reference states and inputs from the flat output (x_R, y_R): eq. 6 with the exact r_dot_R.

Implemented reading (docs/design.md):
- psi_R = atan2(y_dot, x_dot), unwrapped to lie within pi of the previous reference
  heading, so that it is continuous like the plant's heading;
- v_R = 0 (Assumption 1), u_R = sqrt(x_dot^2 + y_dot^2), r_R = (y_dd x_d - x_dd y_d) / s^2
  with s^2 = x_d^2 + y_d^2;
- the exact derivative r_dot_R = ((y_ddd x_d - x_ddd y_d) s^2 - 2 (x_d x_dd + y_d y_dd)
  (y_dd x_d - x_dd y_d)) / s^4 (the printed eq. 6 has y_dd x_d - x_dd y_d in the first factor);
- below `hold_speed` (m/s) the heading is undefined: psi_R holds the previous heading,
  r_R = r_dot_R = 0, and u_dot_R is the acceleration along that heading;
- tau_uR = m11 u_dot_R - m22 v_R r_R + d11 u_R, tau_rR = m33 r_dot_R - (m11 - m22) u_R v_R + d33 r_R.
"""
from __future__ import annotations

import math

import numpy as np

from .vessel import VesselParams

HOLD_SPEED = 1e-3  # m/s: below it the reference heading is held


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi) (rad)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def reference(derivs: np.ndarray, params: VesselParams, previous_heading: float,
              hold_speed: float = HOLD_SPEED) -> tuple[np.ndarray, np.ndarray]:
    """chi_R (6,) and tau_R (2,) [N, N.m] from derivs (4, 2) = rows p, p', p'', p''' of (x, y).

    previous_heading (rad): the last reference heading, used for unwrapping and for the
    heading hold at low speed.
    """
    # Python floats: scalar math on them is cheaper than on numpy scalars
    (x, y), (xd, yd), (xdd, ydd), (xddd, yddd) = np.asarray(derivs, dtype=float).tolist()
    s2 = xd * xd + yd * yd
    speed = math.sqrt(s2)
    if speed < hold_speed:
        psi = previous_heading
        u_dot = xdd * math.cos(psi) + ydd * math.sin(psi)
        r = r_dot = 0.0
    else:
        psi = previous_heading + wrap_angle(math.atan2(yd, xd) - previous_heading)
        cross = ydd * xd - xdd * yd
        dot = xd * xdd + yd * ydd
        u_dot = dot / speed
        r = cross / s2
        r_dot = ((yddd * xd - xddd * yd) * s2 - 2.0 * dot * cross) / (s2 * s2)
    p = params
    chi_R = np.array([x, y, psi, speed, 0.0, r])
    tau_R = np.array([p.m11 * u_dot + p.d11 * speed, p.m33 * r_dot + p.d33 * r])
    return chi_R, tau_R
