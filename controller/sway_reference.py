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

driven by the path (V, V_dot, chi_p_dot) and the lateral force tau_dv (N), the observer's
lateral estimate tau_dv_hat filtered as below: its equilibrium is the crab angle that holds the
vessel against a side force. Linearised, df/dbeta = -(d22 + m22 V_dot / V) / (m22 - m11) at
beta = 0: stable for forward motion (V cos beta > 0) when m22 > m11 and V_dot / V > -d22 / m22
(time constant (m22 - m11) / d22 = 0.47 s with Table 1). u_R, v_R, r_R then give tau_uR and
tau_rR from the surge and yaw equations of eq. 5 (with v_R != 0):
tau_uR = m11 u_dot_R - m22 v_R r_R + d11 u_R, tau_rR = m33 r_dot_R - (m11 - m22) u_R v_R + d33 r_R,
with r_dot_R = chi_p_ddot + beta_ddot, beta_ddot = f_beta f + f_V V_dot + f_Vdot V_ddot
+ f_chi chi_p_ddot (the lateral force held: its derivative is taken as zero).

Integration: beta is advanced over one sample h by classical RK4 with the path inputs
extended by their first-order Taylor expansion (V + V_dot s, V_dot + V_ddot s,
chi_p_dot + chi_p_ddot s) and the lateral force held. A fixed-step scheme keeps the cost per
sample fixed and the state bit-exact on restore (solve_ivp's adaptive start costs more than the
whole step); |h df/dbeta| = 0.21 at h = 0.1 s, deep inside RK4's stability region.

Start and low speed: while the transition process (eq. 7-9) is active, and whenever the path
speed is below `speed_floor` (m/s), the paper's reference (eq. 6, v_R = 0) is used and beta
is held at 0. The transition's path starts at rest, where the heading is ill-defined and a
side force cannot be balanced (d22 V small): started at the speed floor, the ODE drives beta
towards asin(tau_dv / (d22 V)) ~ 0.6 rad within 0.5 s and tau_r to 39 N.m. The ODE starts
from beta = 0 (psi_R continuous) once the switch of eq. 9 has latched and the speed is above
the floor. beta is limited to +-BETA_MAX (the ODE is singular at |beta| = pi/2): at the limit,
with f pushing beyond it, beta_dot = beta_ddot = 0 (beta does not move, so it adds nothing to
r_R), and the lateral force entering f is clipped to a bound on what a crab angle within the
limit can balance (f = 0 at some |beta| <= BETA_MAX needs |F| <= m11 V |chi_p_dot| + |m22 V_dot + d22 V| sin(BETA_MAX)).
Without both, an estimate far beyond any balanceable force (a vessel with slower thrusters
than the model: CyberShip II with 0.3 s thruster lags) drove r_R to 50 rad/s and the vessel
off the path (40 m RMS; 0.15 m with them).

The lateral force F (N) in f is not tau_dv_hat itself but a filtered state of it. The ODE
passes F straight into the reference yaw rate (d beta_dot / d F = 1 / ((m11 - m22) V cos beta),
0.2 rad/s per N at 0.63 m/s), and the estimate is the lateral force the nominal model needs to
explain the measured motion. On a vessel the model describes, that is the external force, which
does not depend on the motion. On a vessel with sway-yaw coupling the diagonal model lacks
(CyberShip II: Y_r, N_v, x_g), the estimate also holds the vessel's own sway response to the
yaw motion the reference commands, and fed back unfiltered it closes the loop
r_R -> r -> tau_dv_hat -> r_R, unstable there (an oscillation of ~0.3 Hz that grows within a few
seconds even when started on a settled vessel). An external force varies slowly (the paper's
assumption for the observer, tau_d_dot -> 0); an estimate that moves fast is the vessel's own
motion seen through a wrong model, or an observer still converging. So F follows the estimate
through a first-order lag whose time constant T grows with how fast the estimate has recently
moved: T = T_v q / (1 + q), q = (rho / ESTIMATE_RATE_SCALE)^4, with rho the recent peak of
|d tau_dv_hat / dt| (memory RATE_MEMORY) and T_v = m22 / d22 the nominal vessel's sway time
constant. The rate is that of tau_dv_hat low-passed with the time constant RATE_SMOOTHING
(1 s): white measurement noise has a large sample-to-sample rate and little power below
1 rad/s, and read unfiltered it held the lag at T_v all along (scenarios/case2_hil.toml,
`best`: 0.036 m RMS against 0.016 m with the low-pass and the scale below); the coupling
oscillation it must catch (~2 rad/s) passes at half its amplitude. An estimate that changes by
less than ESTIMATE_RATE_SCALE (2 N/s: 10x the paper's sway wave, 0.2 N/s; 3x that wave at
0.5 rad/s, 1.5 N/s, is followed) is followed at once (T < 0.06 T_v at half the scale); one that
jumps is followed no faster than the vessel's sway responds. (At 1 N/s the 3x wave at 0.5 rad/s
lagged: 0.090 m RMS against 0.038 m; at 3 N/s `best` on CyberShip II Case II rose to 0.20 m.) F starts, when the ODE
starts, from m11 V chi_p_dot, the lateral force under which beta = 0 is stationary, and the step
from there to the estimate counts as a jump of the estimate (its low-passed rate enters rho):
the handover from the paper's reference is smooth also in r_R (followed at once, the step put
-0.35 rad/s into r_R at the switch of Case I and raised the peak yaw moment from 15.3 to 16.4 N.m).

The MPC linearises about chi_R with v_R != 0 (`vessel.jacobians` is general). The terminal
cost (`terminal`) is designed at (max(u_R, speed_floor), r_R) with v = 0 and uses the rotation
invariance in psi only, which v_R != 0 does not touch; u_R = V cos(beta) stays above the
floor on the shipped paths (|beta| < 0.2 rad).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .flatness import reference as paper_reference
from .flatness import wrap_angle
from .vessel import VesselParams

REFERENCE_MODELS = ("paper", "sway_consistent")
BETA_MAX = math.pi / 4.0  # rad: crab-angle limit
ESTIMATE_RATE_SCALE = 2.0  # N/s: rate of tau_dv_hat above which the lateral force lags it
RATE_MEMORY = 5.0  # s: decay time of the recent peak rate of tau_dv_hat
RATE_SMOOTHING = 1.0  # s: time constant of the low-pass on tau_dv_hat whose rate is measured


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


@dataclass(frozen=True)
class SwaySettings:
    """The sway-consistent reference's settings (ControllerConfig fields): the vessel model, and the speed
    floor (m/s) below which the paper's reference is used."""

    params: VesselParams
    speed_floor: float


class SwayReference:
    """The crab-angle state beta (rad), the lateral force it is driven by (N) and the
    sway-consistent chi_R (6,), tau_R (2,) of each sample."""

    def __init__(self, settings: SwaySettings, h: float):
        """The reference sampled every h (s)."""
        params, speed_floor = settings.params, settings.speed_floor
        if params.m22 <= params.m11:
            raise ValueError(f"reference_model = 'sway_consistent' needs m22 > m11 (m11 = {params.m11}, "
                             f"m22 = {params.m22}): the crab-angle ODE is unstable for forward motion "
                             "otherwise; use reference_model = 'paper'")
        self.params, self.h, self.speed_floor = params, float(h), float(speed_floor)
        self.sway_time_constant = params.m22 / params.d22  # T_v (s)
        self.rate_decay = math.exp(-self.h / RATE_MEMORY)
        self.smoothing = -math.expm1(-self.h / RATE_SMOOTHING)  # 1 - exp(-h / RATE_SMOOTHING)
        self.beta = 0.0
        self.force: float | None = None  # F (N); None while the paper's reference is used
        self.estimate = 0.0  # tau_dv_hat low-passed (RATE_SMOOTHING), N: the observer starts at zero
        self.rate_peak = 0.0  # rho (N/s)

    def rate(self, beta: float, V: float, V_dot: float, chi_dot: float, tau_dv: float) -> float:
        """beta_dot = f(beta) (rad/s) of the module docstring."""
        p = self.params
        sb, cb = math.sin(beta), math.cos(beta)
        return ((tau_dv + (p.m22 * V_dot + p.d22 * V) * sb - p.m11 * V * chi_dot * cb)
                / ((p.m11 - p.m22) * V * cb))

    def lag(self) -> float:
        """T (s) of the lateral force's first-order lag behind tau_dv_hat (module docstring)."""
        q = (self.rate_peak / ESTIMATE_RATE_SCALE) ** 4
        return self.sway_time_constant * q / (1.0 + q)

    def _follow(self, tau_dv: float) -> None:
        """Record the estimate tau_dv_hat (N) of this sample: the recent peak rate of its low-pass, and F when running."""
        smoothed = self.estimate + self.smoothing * (tau_dv - self.estimate)
        self.rate_peak = max(abs(smoothed - self.estimate) / self.h, self.rate_peak * self.rate_decay)
        self.estimate = smoothed
        if self.force is not None:  # exact step of the lag, T held over the sample
            T = self.lag()
            self.force = tau_dv if T == 0.0 else self.force - math.expm1(-self.h / T) * (tau_dv - self.force)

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
        """chi_R (6,), tau_R (2,) [N, N.m] at this sample from derivs (4, 2) and tau_dv_hat (N); advances beta.

        hold: use the paper's reference and keep beta at 0 (the transition process is active).
        """
        derivs = np.asarray(derivs, dtype=float)
        if hold or math.hypot(*derivs[1]) < self.speed_floor:
            self.beta, self.force = 0.0, None
            self._follow(tau_dv)
            return paper_reference(derivs, self.params, previous_heading)
        p = self.params
        chi_p, V, V_dot, V_ddot, chi_dot, chi_ddot = _path(derivs)
        if self.force is None:  # the ODE starts: beta = 0 stationary, the step to the estimate a jump
            self.force = p.m11 * V * chi_dot
            self.rate_peak = max(self.rate_peak, self.smoothing * abs(tau_dv - self.force) / self.h)
        self._follow(tau_dv)
        balanceable = p.m11 * V * abs(chi_dot) + abs(p.m22 * V_dot + p.d22 * V) * math.sin(BETA_MAX)
        force = min(max(self.force, -balanceable), balanceable)
        beta = self.beta
        sb, cb = math.sin(beta), math.cos(beta)
        den = (p.m11 - p.m22) * V * cb
        f = self.rate(beta, V, V_dot, chi_dot, force)
        if abs(beta) >= BETA_MAX and f * beta > 0.0:  # held at the limit: beta does not move
            f = beta_ddot = 0.0
        else:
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
        self._advance(V, V_dot, V_ddot, chi_dot, chi_ddot, force)
        return chi_R, tau_R

    def get_state(self) -> dict:
        """beta (rad), F (N or None), the last estimate (N) and the peak rate (N/s): plain floats."""
        return {"beta": self.beta, "force": self.force, "estimate": self.estimate, "rate_peak": self.rate_peak}

    def set_state(self, state: dict) -> None:
        self.beta, self.estimate, self.rate_peak = (float(state[k]) for k in ("beta", "estimate", "rate_peak"))
        self.force = None if state["force"] is None else float(state["force"])
