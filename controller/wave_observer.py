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

Two observers of this model run on the same z_k, one update per sample when nu(k+1) arrives:

    x^(k+1) = Phi x^(k) + K (z_k - H x^(k)),  the error obeys e(k+1) = (Phi - K H) e(k).

- The main observer (estimate and compensation) places the eigenvalues of Phi - K H at
  exp(-l h) (l the bandwidth, 1/s) and twice at exp(-l_w h), l_w = min(c omega, l / 3)
  (c = oscillator_ratio): K, which grows as l l_w^2 / omega^2 when a bias and a slow wave must
  be told apart, stays bounded at any wave frequency, and the noise it passes at high
  frequency, (l + 2 l_w)/s, stays within 5/3 of l/s, the paper's. Internal-model principle:
  the estimate is exact in steady state for any bias plus a sinusoid at omega; for a sinusoid
  at another frequency w the error gain is |E(jw)| = w |omega^2 - w^2| / |(jw + l)(jw + l_w)^2|,
  against w / |jw + l| for the paper's observer (at w = 0.1 rad/s, l = 2, omega = 0.2: 0.015
  with c = 1.5, 0.004 with c = 3; 0.033 for the paper's l = 3). A step of the current is met
  with a 10-20 % overshoot decaying at l_w.
  Robustness sets c (default 1.5): the estimate of a vessel the model does not describe holds
  its own response to the commands (thruster lag, other damping), and the compensation feeds
  it back through F(s) = 1 - E(s), whose peak |F| the internal model raises above the paper
  observer's 1: 1.10 at c = 1, 1.14 at c = 1.5, 1.17 at c = 2, 1.21 at c = 3 (l = 2,
  omega = 0.2, near 0.6-1.1 rad/s). On CyberShip II (scenarios/case{1,2}_hifi.toml) with its
  thruster lags of 0.2 s every c tracks to 0.09-0.11 m RMS; at 0.25 s c = 3 falls into a limit
  cycle on Case II (0.40 m against the paper method's 0.30 m), c = 2 grows (0.13 m) and
  c = 1-1.5 do not (0.09-0.11 m); on the paper's vessel c = 1.5 gives 0.0039 m in Case I,
  c = 3 0.0021 m.
- The narrow-band observer (forecast and frequency lock) has its three eigenvalues at
  exp(-c_f omega h) (c_f = lock_ratio): its oscillator estimate q_f carries the wave with
  little of the measurement noise.
K is Ackermann's formula K = (Phi - a1 I)(Phi - a2 I)(Phi - a3 I) O^-1 [0, 0, 1]^T,
O = [H; H Phi; H Phi^2] (observable for 0 < omega h < pi; `observer_gains`).

Start: for the first n_s = ceil(5 / (l h)) samples (l the smallest bandwidth) only the bias is
estimated, b^ <- b^ + (1 - a)(z_k - H x^)/h, a = exp(-l h) (the pole of the paper's observer;
the oscillators held at zero, the narrow-band bias set to b^): the unknown current at the start
would otherwise excite the oscillators, and the overshoot raise the start's peak thrust. The
controller extends the start while its own transient lasts (`hold_start`: the transition
process of eq. 7-9 until the switch latches, then n_s samples more): the estimate of a vessel
the model does not describe holds its response to the start's large, saturated commands, and
oscillators started on it fell into a limit cycle with the thrusters at their limits
(CyberShip II, scenarios/case1_hifi.toml: 0.32 m RMS with c = 3 started at 2.5 s, 0.10 m with
the start held through the transient; 0.30 m with c = 1.5 and 0.25 s thruster lags, 0.11 m).

Outputs: the estimate at t_k, tau_d^ = b^ + q1^ (3,); the forecast of the mean disturbance over
sample k + i, i = 0 .. N - 1 (what a command held over that sample must cancel), the main
observer's mean over sample k plus the narrow-band oscillator's change,
H x^ / h + H (Phi^i - I) x_f^ / h (N, 3).

Frequency lock (gain kappa > 0; kappa = 0 keeps omega as given), from ceil(3 / (c_f omega_0 h))
samples after the start on (the narrow-band observer settled), after each update.
In steady state a linear observer's oscillator estimate, driven by a wave at w, is an ellipse
traversed at w whatever omega is (a circle once omega = w), so the lag-one products of q_f,
averaged over the axes and in time, turn by w h per sample:

    cross = sum_j (q2_old q1_new - q1_old q2_new),  dot = sum_j (q1_old q1_new + q2_old q2_new),
    C <- C + mu (cross - C),  D <- D + mu (dot - D),  mu = kappa omega h,
    omega <- clip(atan2(C, D) / h, max(omega (1 - mu), omega_min), min(omega (1 + mu), omega_max)),
    K re-placed for the new omega,

with C, D started at dot [sin(omega_0 h), cos(omega_0 h)] (the guess weighs as much as the
first products), and omega moving by at most a fraction mu per sample (the product average's
own rate: a jump of the frequency would upset the observers). The products weigh each sample
by the oscillation's power, so noise that dips the amplitude barely moves omega (averaging
the angles instead does: in trials with the force noise of scenarios/case2_force_noise.toml
on a 0.2 rad/s wave it drifted to 0.3-0.55 rad/s). Averaged, omega
relaxes towards w with the time constant 1/(kappa w) of the product average (10 s at
kappa = 0.5, w = 0.2 rad/s): within 5 % after about three of them, a fixed number of wave
periods at any frequency (measured convergence times: tests/test_controller_wave.py, docs/beyond_the_paper.md).
Without any wave (noise alone) nothing locks: omega follows the noise's mean frequency within
[omega_min, omega_max], and l_w <= l / 3 bounds what that costs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .vessel import VesselParams, coriolis

START_TIME_CONSTANTS = 5.0  # the bias-only start lasts this many 1/l (its error then below 1 %)
LOCK_TIME_CONSTANTS = 3.0  # the lock starts this many 1/(c_f omega_0) after the start


def transition(omega: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi (3, 3) and H (3,) of the module docstring for the frequency omega (rad/s) and sample h (s)."""
    c, s = math.cos(omega * h), math.sin(omega * h)
    Phi = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    return Phi, np.array([h, s / omega, (1.0 - c) / omega])


def observer_gains(Phi: np.ndarray, H: np.ndarray, poles) -> np.ndarray:
    """K (rows, 3): for each row of poles (rows, 3), the gain with eig(Phi - K_j H) = that row (Ackermann).

    Closed form for this Phi = blockdiag(1, R): O^-1 [0, 0, 1]^T = (r0 x r1) / (r2 . (r0 x r1)) for the
    rows r_i = H Phi^i of O, and prod_i (Phi - a_i I) = blockdiag(prod (1 - a_i), [[X, Y], [-Y, X]]) with
    X + jY = prod (cos + j sin - a_i) (matrices [[x, y], [-y, x]] multiply as x + jy). Written out
    because scipy.signal.place_poles rejects a pole repeated more often than the rank of the input
    matrix (1 here) and costs about 50x this per call; the test compares the two on distinct poles.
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


@dataclass(frozen=True)
class WaveSettings:
    """The wave model's settings (ControllerConfig fields): the vessel model; the bandwidths l (3,) 1/s;
    wave_frequency, the initial (or known) omega (rad/s); wave_frequency_gain, kappa of the frequency lock
    (0: omega fixed); the band [wave_frequency_min, wave_frequency_max] (rad/s) the lock stays in;
    paper_printed_signs, the paper's printed Coriolis sign (as `observer`); the oscillator ratio c and
    the lock ratio c_f of the module docstring."""

    params: VesselParams
    wave_bandwidth: tuple
    wave_frequency: float
    wave_frequency_gain: float
    wave_frequency_min: float
    wave_frequency_max: float
    paper_printed_signs: bool
    wave_oscillator_ratio: float
    wave_lock_ratio: float


class WaveObserver:
    """The observers and the lock of the module docstring on nu = [u, v, r] (m/s, m/s, rad/s), sampled
    every sample_time (s), with the `WaveSettings`.

    The same calls as `observer.DisturbanceObserver`: estimate(nu) advances to this sample,
    hold(nu, tau3) records the command applied until the next one; and forecast(n).
    """

    def __init__(self, settings: WaveSettings, sample_time: float):
        s, omega = settings, settings.wave_frequency
        self.params, self.h = s.params, float(sample_time)
        self.m, self.d = np.diag(s.params.M), np.diag(s.params.D)
        self.l = [float(v) for v in s.wave_bandwidth]
        self.bias_poles = np.exp(-np.asarray(self.l) * self.h)  # exp(-l h) per axis
        self.ratio, self.lock_ratio = float(s.wave_oscillator_ratio), float(s.wave_lock_ratio)
        self.gain = float(s.wave_frequency_gain)
        self.omega_min, self.omega_max = float(s.wave_frequency_min), float(s.wave_frequency_max)
        self.coriolis_sign = 1.0 if s.paper_printed_signs else -1.0
        self.start_length = math.ceil(START_TIME_CONSTANTS / (min(self.l) * self.h))  # n_s
        self.lock_delay = math.ceil(LOCK_TIME_CONSTANTS / (self.lock_ratio * omega * self.h))
        self.start_samples = self.start_length  # the bias-only start ends at this update (`hold_start`)
        # rows 0-2: the main observer, 3-5: the narrow-band one, axes u, v, r; columns b, q1, q2
        self.X = np.zeros((6, 3))
        self.C = self.D = 0.0  # averaged lag-one products of the lock
        self.samples = 0  # updates so far
        self.nu_prev: np.ndarray | None = None  # nu, n(nu) and tau3 of the last sample, until the next arrives
        self.n_prev: np.ndarray | None = None
        self.tau_prev: np.ndarray | None = None
        self.sample_mean: np.ndarray | None = None  # z_k / h of the last update (3,), N: the mean disturbance
        self.innovation: np.ndarray | None = None  # (z_k - H x^_k) / h of this sample's update (3,), N; None in the start
        self._set_omega(float(omega))

    @property
    def lock_samples(self) -> int:
        """The update from which the frequency lock runs (module docstring)."""
        return self.start_samples + self.lock_delay

    def hold_start(self) -> None:
        """Keep the bias-only start for n_s updates from now (the controller's transient lasts)."""
        self.start_samples = self.samples + self.start_length

    def _set_omega(self, omega: float) -> None:
        self.omega = omega
        self.Phi, self.H = transition(omega, self.h)
        self.PhiT = self.Phi.T.copy()
        h, narrow = self.h, math.exp(-self.lock_ratio * omega * self.h)
        poles = [(a, w, w) for a, w in zip(self.bias_poles.tolist(),
                                           (math.exp(-min(self.ratio * omega, l / 3.0) * h) for l in self.l))]
        self.K = observer_gains(self.Phi, self.H, poles + [(narrow, narrow, narrow)] * 3)

    def _n(self, nu: np.ndarray) -> np.ndarray:
        """n(nu) = C(nu) nu + D nu (3,), with the Coriolis sign of eq. 10 (or the printed one)."""
        return -self.coriolis_sign * coriolis(nu, self.params) + self.d * nu

    def estimate(self, nu: np.ndarray) -> np.ndarray:
        """Advance to this sample with the measured nu (3,), then return tau_d^ (3,) [N, N, N.m]."""
        self.innovation = None
        if self.tau_prev is not None:
            h, X = self.h, self.X
            z = self.m * (nu - self.nu_prev) - h * (self.tau_prev - 0.5 * (self.n_prev + self._n(nu)))
            self.sample_mean = z / h
            if self.samples < self.start_samples:  # bias only, pole exp(-l h) (the paper's observer)
                X[:3, 0] += (1.0 - self.bias_poles) * (z / h - X[:3, 0])
                X[3:, 0] = X[:3, 0]
            else:
                old = X[3:, 1:].copy()
                innovation = np.concatenate([z, z]) - np.dot(X, self.H)
                self.innovation = innovation[:3] / h
                self.X = np.dot(X, self.PhiT) + self.K * innovation[:, None]
                if self.gain > 0.0 and self.samples >= self.lock_samples:
                    self._lock(old, self.X[3:, 1:])
            self.samples += 1
            self.tau_prev = None
        return self.X[:3, 0] + self.X[:3, 1]

    def _lock(self, old: np.ndarray, new: np.ndarray) -> None:
        """One step of the frequency lock (module docstring) from the narrow-band oscillator's old, new (3, 2)."""
        cross = float((old[:, 1] * new[:, 0] - old[:, 0] * new[:, 1]).sum())
        dot = float((old * new).sum())
        if self.samples == self.lock_samples:  # the guess weighs as much as the products now
            self.C, self.D = dot * math.sin(self.omega * self.h), dot * math.cos(self.omega * self.h)
        mu = self.gain * self.omega * self.h
        self.C += mu * (cross - self.C)
        self.D += mu * (dot - self.D)
        low, high = max(self.omega * (1.0 - mu), self.omega_min), min(self.omega * (1.0 + mu), self.omega_max)
        self._set_omega(min(max(math.atan2(self.C, self.D) / self.h, low), high))

    def hold(self, nu: np.ndarray, tau3: np.ndarray) -> None:
        """Record this sample's nu (3,) and the applied tau3 = [tau_u, 0, tau_r] held until the next one."""
        self.nu_prev = np.array(nu, dtype=float)
        self.n_prev = self._n(self.nu_prev)
        self.tau_prev = np.array(tau3, dtype=float)

    def forecast(self, n: int) -> np.ndarray:
        """(n, 3): the forecast mean disturbance over samples k .. k + n - 1 (module docstring)."""
        angles = self.omega * self.h * np.arange(n)
        c, s = np.cos(angles)[:, None] - 1.0, np.sin(angles)[:, None]
        q1, q2 = self.X[3:, 1], self.X[3:, 2]
        r1, r2 = c * q1 + s * q2, c * q2 - s * q1  # (R(i omega h) - I) q_f
        return (np.dot(self.X[:3], self.H) + r1 * self.H[1] + r2 * self.H[2]) / self.h

    def get_state(self) -> dict:
        copy = lambda a: None if a is None else a.copy()  # noqa: E731
        return {"X": self.X.copy(), "omega": self.omega, "C": self.C, "D": self.D, "samples": self.samples,
                "start_samples": self.start_samples,
                "nu_prev": copy(self.nu_prev), "n_prev": copy(self.n_prev), "tau_prev": copy(self.tau_prev)}

    def set_state(self, state: dict) -> None:
        self.X = np.array(state["X"])
        self.C, self.D, self.samples = float(state["C"]), float(state["D"]), int(state["samples"])
        self.start_samples = int(state["start_samples"])
        self.nu_prev, self.n_prev, self.tau_prev = (None if state[k] is None else np.array(state[k])
                                                    for k in ("nu_prev", "n_prev", "tau_prev"))
        self._set_omega(float(state["omega"]))
