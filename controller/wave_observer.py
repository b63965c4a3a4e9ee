"""Wave-disturbance observer (beyond the paper): a bias and an oscillator per axis, frequency-locked.

The paper's observer (eq. 11, `observer`) treats the disturbance as constant and lags a wave.
Here each axis j of tau_d = [tau_du, tau_dv, tau_dr] carries an internal model of a wave on a
current, with the state x_j = [b, q1, q2] (N; N.m for r):

    tau_dj(t) = b + q1(t),  b constant,  q = [q1, q2] rotating at the wave frequency omega (rad/s):
    q(t + s) = R(omega s) q(t),  R(a) = [[cos a, sin a], [-sin a, cos a]];
    over a sample h: x(k+1) = Phi x(k),  Phi = blockdiag(1, R(omega h)).

Measurement: eq. 5 integrated over the sample [t_k, t_k + h] with the applied tau_j held (as the
actuator holds it) and the velocity terms by the trapezoidal rule,

    z_k = m_jj (nu_j(k+1) - nu_j(k)) - h (tau_j(k) - (n_j(nu(k)) + n_j(nu(k+1))) / 2),
    n(nu) = C(nu) nu + D nu   (the sign of eq. 10, as in `observer`),

is the integral of tau_dj over the sample: z_k = H x(k), H = [h, sin(omega h)/omega, (1 - cos(omega h))/omega].

Observer (one update per sample, when nu(k+1) arrives):

    x^(k+1) = Phi x^(k) + K (z_k - H x^(k)),  so the error obeys e(k+1) = (Phi - K H) e(k).

K places the eigenvalues of Phi - K H at exp(-l h) (the bias pole, l the bandwidth, 1/s) and
twice at exp(-c omega h) (the oscillator poles, c = `oscillator_ratio`), by Ackermann's formula
K = (Phi - a1 I)(Phi - a2 I)(Phi - a3 I) O^-1 [0, 0, 1]^T, O = [H; H Phi; H Phi^2] (observable for
0 < omega h < pi). The oscillator poles scale with omega so that K, which grows as
l (c omega)^2 / omega^2 when a bias and a slow wave must be told apart, stays bounded at any wave
frequency. Internal-model principle: the estimate is exact in steady state for any bias plus a
sinusoid at omega; for a sinusoid at another frequency w its error gain is
|E(jw)| = w |omega^2 - w^2| / |(jw + l)(jw + c omega)^2|, against w / |jw + l| for the paper's
observer (at l = 3, c = 3, omega = 0.2: 0.003 and 0.033 at w = 0.1 rad/s). The price is the
step response: a step of the current is met with a 10-20 % overshoot decaying at c omega.

Start: for the first ceil(5 / (l h)) samples (l the smallest bandwidth) only the bias is
estimated, b^ <- b^ + (1 - a)(z_k - H x^)/h, a = exp(-l h) (the pole of the paper's observer; the
oscillator held at zero): the unknown current at the start would otherwise excite the oscillator,
and the overshoot would raise the start's peak thrust.

Outputs: the estimate at t_k, tau_d^ = b^ + q1^ (3,); the forecast over the next N samples, the mean
of the model's disturbance over sample k + i (what a command held over that sample must cancel),
H Phi^i x^(k) / h, i = 0 .. N - 1 (N, 3).

Frequency lock (gain kappa > 0; kappa = 0 keeps omega as given), after each full update. In steady
state the linear observer's oscillator estimate, driven by a wave at w, is an ellipse traversed at
w whatever omega is, so the angle it turns per sample measures w (exactly on average over a
period, and at every sample once omega = w, when the ellipse is a circle):

    theta_j = atan2(q2_old q1_new - q1_old q2_new, q1_old q1_new + q2_old q2_new),
    w_j = clip(theta_j / h, omega_min, omega_max),  g_j = |q_j|^2 / (|q_j|^2 + floor_j^2),
    omega <- clip(omega + kappa omega h G (w_bar - omega), omega_min, omega_max),
    w_bar = sum_j g_j w_j / sum_j g_j,  G = max_j g_j

(g_j: the confidence of axis j, near 0 when its oscillation is below its amplitude floor, so noise
alone barely moves omega). Averaged, omega_dot = kappa G omega (w - omega), a logistic equation:
with waves well above the floors, omega(t) = w / (1 + (w / omega_0 - 1) exp(-kappa w t)), within
5 % of w after ln(19) / (kappa w) from omega_0 = w / 2 and ln(10.5) / (kappa w) from 2 w (29 s and
24 s at kappa = 0.5, w = 0.2 rad/s): a fixed number of wave periods at any frequency. K is
re-placed for each new omega.
"""
from __future__ import annotations

import math

import numpy as np

from .vessel import VesselParams, coriolis

START_TIME_CONSTANTS = 5.0  # the bias-only start lasts this many 1/l (its error then below 1 %)


def transition(omega: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi (3, 3) and H (3,) of the module docstring for the frequency omega (rad/s) and sample h (s)."""
    c, s = math.cos(omega * h), math.sin(omega * h)
    Phi = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    return Phi, np.array([h, s / omega, (1.0 - c) / omega])


def observer_gains(Phi: np.ndarray, H: np.ndarray, poles) -> np.ndarray:
    """K (axes, 3): for each row of poles (axes, 3), the gain with eig(Phi - K_j H) = that row (Ackermann).

    Closed form for this Phi = blockdiag(1, R): O^-1 [0, 0, 1]^T = (r0 x r1) / (r2 . (r0 x r1)) for the
    rows r_i = H Phi^i of O, and prod_i (Phi - a_i I) = blockdiag(prod (1 - a_i), [[X, Y], [-Y, X]]) with
    X + jY = prod (cos + j sin - a_i) (matrices [[x, y], [-y, x]] multiply as x + jy). Written out
    because scipy.signal.place_poles rejects a pole repeated more often than the rank of the input
    matrix (1 here) and costs far more than this per call; the test compares the two on distinct poles.
    """
    c, s = float(Phi[1, 1]), float(Phi[1, 2])
    h0, h1, h2 = H.tolist()
    r1 = (h0, h1 * c - h2 * s, h1 * s + h2 * c)  # H Phi
    r2 = (h0, r1[1] * c - r1[2] * s, r1[1] * s + r1[2] * c)  # H Phi^2
    normal = (h1 * r1[2] - h2 * r1[1], h2 * r1[0] - h0 * r1[2], h0 * r1[1] - h1 * r1[0])  # H x H Phi
    det = r2[0] * normal[0] + r2[1] * normal[1] + r2[2] * normal[2]
    l0, l1, l2 = (n / det for n in normal)  # O^-1 e_3
    gains = np.empty((len(poles), 3))
    for j, row in enumerate(np.asarray(poles, dtype=float).tolist()):
        bias, rot = 1.0, 1.0 + 0.0j
        for a in row:
            bias *= 1.0 - a
            rot *= complex(c - a, s)
        gains[j] = (bias * l0, rot.real * l1 + rot.imag * l2, rot.real * l2 - rot.imag * l1)
    return gains


class WaveObserver:
    """The observer of the module docstring on nu = [u, v, r] (m/s, m/s, rad/s), one update per sample.

    bandwidths l (3,) 1/s; omega the initial (or known) wave frequency (rad/s); gain kappa of the
    frequency lock (0: omega fixed); omega_band (omega_min, omega_max) rad/s; floors (3,) N, N, N.m;
    printed_sign: the paper's printed Coriolis sign (as `observer`); oscillator_ratio c.
    The same calls as `observer.DisturbanceObserver`: estimate(nu) advances to this sample,
    hold(nu, tau3) records the command applied until the next one.
    """

    def __init__(self, params: VesselParams, bandwidths, sample_time: float, omega: float, gain: float,
                 omega_band, floors, printed_sign: bool = False, oscillator_ratio: float = 3.0):
        self.params, self.h = params, float(sample_time)
        self.m, self.d = np.diag(params.M), np.diag(params.D)
        self.l = np.asarray(bandwidths, dtype=float)
        self.ratio = float(oscillator_ratio)
        self.gain = float(gain)
        self.omega_min, self.omega_max = (float(w) for w in omega_band)
        self.floor2 = np.asarray(floors, dtype=float) ** 2
        self.coriolis_sign = 1.0 if printed_sign else -1.0
        self.x = np.zeros((3, 3))  # rows: axes u, v, r; columns: b, q1, q2
        self.start_samples = int(math.ceil(START_TIME_CONSTANTS / (float(self.l.min()) * self.h)))
        self.samples = 0  # updates so far
        self.nu_prev: np.ndarray | None = None  # nu and tau3 of the last sample, until the next arrives
        self.tau_prev: np.ndarray | None = None
        self._set_omega(float(omega))

    def _set_omega(self, omega: float) -> None:
        self.omega = omega
        self.Phi, self.H = transition(omega, self.h)
        lw = np.full(3, self.ratio * omega)
        self.poles = np.exp(-np.column_stack([self.l, lw, lw]) * self.h)
        self.K = observer_gains(self.Phi, self.H, self.poles)

    def _n(self, nu: np.ndarray) -> np.ndarray:
        """n(nu) = C(nu) nu + D nu (3,), with the Coriolis sign of eq. 10 (or the printed one)."""
        return -self.coriolis_sign * coriolis(nu, self.params) + self.d * nu

    def estimate(self, nu: np.ndarray) -> np.ndarray:
        """Advance to this sample with the measured nu (3,), then return tau_d^ (3,) [N, N, N.m]."""
        if self.tau_prev is not None:
            h = self.h
            z = self.m * (nu - self.nu_prev) - h * (self.tau_prev - 0.5 * (self._n(self.nu_prev) + self._n(nu)))
            old = self.x[:, 1:].copy()
            innovation = z - self.x @ self.H
            if self.samples < self.start_samples:  # start: bias only, pole exp(-l h) (the paper's observer)
                self.x[:, 0] += (1.0 - self.poles[:, 0]) / h * innovation
            else:
                self.x = self.x @ self.Phi.T + self.K * innovation[:, None]
                if self.gain > 0.0:
                    self._lock(old, self.x[:, 1:])
            self.samples += 1
            self.tau_prev = None
        return self.x[:, 0] + self.x[:, 1]

    def _lock(self, old: np.ndarray, new: np.ndarray) -> None:
        """One step of the frequency lock (module docstring) from the oscillator estimates old, new (3, 2)."""
        theta = np.arctan2(old[:, 1] * new[:, 0] - old[:, 0] * new[:, 1], (old * new).sum(axis=1))
        w = np.clip(theta / self.h, self.omega_min, self.omega_max)
        power = (new * new).sum(axis=1)
        g = power / (power + self.floor2)
        total = g.sum()
        if total > 0.0:
            w_bar = float(g @ w) / total
            omega = self.omega + self.gain * self.omega * self.h * float(g.max()) * (w_bar - self.omega)
            self._set_omega(min(max(omega, self.omega_min), self.omega_max))

    def hold(self, nu: np.ndarray, tau3: np.ndarray) -> None:
        """Record this sample's nu (3,) and the applied tau3 = [tau_u, 0, tau_r] held until the next one."""
        self.nu_prev = np.array(nu, dtype=float)
        self.tau_prev = np.array(tau3, dtype=float)

    def forecast(self, n: int) -> np.ndarray:
        """(n, 3): the model's mean disturbance over samples k .. k + n - 1 from this sample's estimate."""
        angles = self.omega * self.h * np.arange(n)
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        q1, q2 = self.x[:, 1], self.x[:, 2]
        # R(i omega h) q, then H / h of the module docstring
        r1, r2 = c * q1 + s * q2, -s * q1 + c * q2
        return self.x[:, 0] + (r1 * self.H[1] + r2 * self.H[2]) / self.h

    def get_state(self) -> dict:
        return {"x": self.x.copy(), "omega": self.omega, "samples": self.samples,
                "nu_prev": None if self.nu_prev is None else self.nu_prev.copy(),
                "tau_prev": None if self.tau_prev is None else self.tau_prev.copy()}

    def set_state(self, state: dict) -> None:
        self.x = np.array(state["x"])
        self.samples = int(state["samples"])
        self.nu_prev = None if state["nu_prev"] is None else np.array(state["nu_prev"])
        self.tau_prev = None if state["tau_prev"] is None else np.array(state["tau_prev"])
        self._set_omega(float(state["omega"]))
