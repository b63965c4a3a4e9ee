"""The tracking controller of Fig. 2 / eq. 29, its configuration (Table 1) and presets.

One `step(t, measured_state)` per controller sample:
1. reference position: the trajectory, or the transition process (eq. 7-9) until latched;
2. flatness (eq. 6) -> chi_R (6,), tau_R (2,) (or, with reference_model = "sway_consistent",
   the sway-consistent reference of `sway_reference`, which needs step 3's tau_dv_hat);
3. observer estimate tau_d_hat (eq. 11, corrected sign);
4. MPC (eq. 15-28) on the error xi = [chi - chi_R (heading error wrapped), tau_err_prev];
5. eq. 29 with the corrected sign: tau = tau_R + tau_err_prev + dtau - [tau_du_hat, tau_dr_hat]
   (the compensation is subtracted: it cancels tau_d), clipped to [tau_min, tau_max];
   tau_err is then re-derived from the applied tau so that the QP's input band stays exact;
6. the observer records nu and the applied tau (held until the next sample).
The error input tau_err starts at zero: the first command is tau_R + dtau - compensation.

Wave disturbance model (`ControllerConfig.disturbance_model = "wave"`, beyond the paper): step 3
is `wave_observer.WaveObserver` (a bias and an oscillator per axis, the wave frequency known or
frequency-locked), and its forecast replaces the held estimate: the compensation of eq. 29 is
the forecast mean over this sample, the sway-consistent reference takes the sway forecast of this
sample, and the MPC gets a compensation per control step and the sway force the reference does
not balance as a known drift of its error model (`_horizon_terms`). The wave observer's
oscillators start only once the transition process has handed over (`WaveObserver.hold_start`).

Measurement-delay compensation (`ControllerConfig.measurement_delay`, d samples > 0): the
measured state is chi(t - d h). The observer then pairs that measurement with the command
that acted from that time (the command applied d samples ago, kept in a buffer; zero before
the start, the vessel at rest), so its estimate is the disturbance at t - d h; the state at t
is predicted from the measurement over the d samples with the nominal model (eq. 5), the d
commands applied over them and that estimate held (none without the compensation, Method I;
`predictor.predict`), and steps 1-5 run on the predicted state (a Smith-predictor-style
compensation). d = 0 is the controller above, bit for bit.

Actuation-delay compensation (`ControllerConfig.actuation_delay`, a samples > 0): the command
computed at t_k acts from t_k + a h (a Jacobi master, which hands every FMU the outputs of the
previous step, delays it one step: orchestrator/ssp/writer.py). The a commands computed before it
still act meanwhile, so the buffer holds d + a commands; the measured state is predicted over
all d + a samples (the disturbance estimate extrapolated over them by its trend, `_extrapolate`),
to the time the command acts, the command compensates the estimate extrapolated to then, and
steps 1-5 track the reference of that time
t + a h (the transition process advanced by the same time). The output `reference` is that of
the sample time t, the one computed a samples earlier (before the first a samples: the first
one computed), so that it pairs with the vessel's state at t as for a = 0. Both delays combine.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .flatness import reference, wrap_angle
from .limits import check, declare
from .monitor import blend, sway_monitor, wave_monitor
from .mpc import MPC, MPCSettings, discretise
from .observer import DisturbanceObserver, ObserverSettings
from .predictor import DisturbanceTrend, predict
from .settings import settings_of
from .sway_reference import REFERENCE_MODELS, SwayReference, SwaySettings
from .terminal import TerminalCost, TerminalSettings
from .transition import Switch, TrackingDifferentiator, TransitionSettings
from .vessel import VesselParams, jacobians
from .wave_observer import WaveObserver, WaveSettings

PI_2 = math.pi / 2.0
# Limits on values that cannot be meant, each with what goes wrong beyond it:
MAX_HORIZON = 200  # Np: the condensed QP is dense, Np x Nc; Np = Nc = 200 takes ~0.4 s a sample on one
#                    core, Np = 1000 6-8 s, Np = 10000 exhausts the memory (the paper uses Np = 10)
MAX_DELAY_SAMPLES = 100  # (measurement_delay + actuation_delay) / sample_time: the predictor integrates
#                          d + a samples at every sample and keeps d + a commands; 100 samples is 10 s at 0.1 s
MAX_WEIGHT_RATIO = 1e12  # between any entries of Q and R: beyond it the smaller weight vanishes in the
#                          Riccati equation of eq. 21 (16 digits), which then fails for any kappa
MAX_REFERENCE_SPEED = 100.0  # m/s: no surface vessel is that fast (Table 1's boat: tau_max / d11 = 4 m/s);
#                              far beyond it the terminal design's Riccati equation fails (1e4 m/s)
MAX_OSQP_ITERATIONS = 100_000  # osqp_max_iter: 10x the default; at ~1-5 us an iteration a sample's QPs stay
#                                within a second (2^31 - 1 iterations never return)
MIN_OSQP_EPS = 1e-12  # osqp_eps: residuals of the QP's data (entries up to ~1e4) cannot go much below it in
#                       double precision; below, OSQP runs to its iteration limit every sample

DISTURBANCE_MODELS = ("constant", "wave")
INPUT_UNITS = ("N", "N.m")  # per entry of [tau_u, tau_r]
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")  # per entry of [x, y, psi, u, v, r]
AXES = {6: ("x", "y", "psi", "u", "v", "r"), 3: ("u", "v", "r"), 2: ("u", "r")}  # the entries of a tuple field



@dataclass
class ControllerConfig:
    """Every tuning value of Table 1 (paper defaults as read in docs/design.md) and the method switches.

    Each field's metadata holds what it does, its unit and its single-field limits
    (`limits.declare`); the controller FMUs make their parameters and the native controller its
    checks from them. Tuples are per axis: [tau_u, tau_r], [u, v, r] or the 6 states.
    kappa: checked at the speed floor and at the trajectory's initial speed (at h = 0.1 s the
        window is kappa < 1.0103 at 0.1 m/s and < 1.04 at 0.5 m/s). Within the window a larger
        kappa tracks better (Case II RMS error 0.148 m at 1.01, 0.108 m at 1.03 with speed_floor 0.4).
    slack_weight: w of the penalty w (s^T s + 1^T s) on the soft state-error bounds.
    osqp_scaling: `mpc.equilibrate`. measurement_delay: the module docstring,
        d = round(measurement_delay / sample_time) samples.
    reference_model "sway_consistent": `sway_reference`, started once the transition process is over.
    """

    params: VesselParams = field(default_factory=VesselParams, metadata=declare(
        "the controller's model of the vessel (Table 1)"))
    sample_time: float = field(default=0.1, metadata=declare(
        "controller sample period; the command is held between samples", "s", low=0, low_open=True))
    Np: int = field(default=10, metadata=declare(
        "prediction horizon N_p in samples (Table 1)", low=1, high=MAX_HORIZON,
        reason=f"the dense QP grows as Np x Nc: Np = Nc = {MAX_HORIZON} already takes ~0.4 s a sample; the paper "
        "uses 10"))
    Nc: int = field(default=10, metadata=declare("control horizon N_c in samples, <= Np (Table 1)", low=1))
    Q: tuple = field(default=(100.0,) * 6, metadata=declare(
        "state-error weight, diagonal of Q (eq. 24; Table 1: 100 I6)", low=0, low_open=True))
    R: tuple = field(default=(1.0, 1.0), metadata=declare(
        "input-increment weight, diagonal of R (eq. 24; Table 1: I)", low=0, low_open=True))
    kappa: float = field(default=1.01, metadata=declare(
        "eq. 21 factor, 1 < kappa < 1/rho(A+BK): 1 < kappa < 1.0103 at 0.1 s with the design at the 0.1 m/s "
        "speed floor", low=1, low_open=True,
        reason="eq. 21 needs kappa > 1, and below 1/rho(A+BK): 1.0103 at h = 0.1 s and the 0.1 m/s speed floor"))
    tau_min: tuple = field(default=(-48.0, -48.0), metadata=declare(
        "lower bound of the applied input (eq. 27; Table 1: -48)", INPUT_UNITS, high=0, high_open=True))
    tau_max: tuple = field(default=(48.0, 48.0), metadata=declare(
        "upper bound of the applied input (eq. 27; Table 1: 48)", INPUT_UNITS, low=0, low_open=True))
    dtau_min: tuple = field(default=(-10.0, -10.0), metadata=declare(
        "lower bound of the input increment per sample (Table 1: -10)", INPUT_UNITS, high=0, high_open=True))
    dtau_max: tuple = field(default=(10.0, 10.0), metadata=declare(
        "upper bound of the input increment per sample (Table 1: 10)", INPUT_UNITS, low=0, low_open=True))
    chi_err_min: tuple = field(default=(-10.0, -8.0, -PI_2, -2.0, -2.0, -2.0), metadata=declare(
        "lower soft bound of the state error (Table 1)", STATE_UNITS, high=0, high_open=True))
    chi_err_max: tuple = field(default=(10.0, 8.0, PI_2, 2.0, 2.0, 2.0), metadata=declare(
        "upper soft bound of the state error (Table 1)", STATE_UNITS, low=0, low_open=True))
    observer_gains: tuple = field(default=(3.0, 3.0, 3.0), metadata=declare(
        "disturbance-observer bandwidth l (eq. 11; Table 1: 3)", ("1/s",) * 3, low=0, low_open=True))
    k_r: float = field(default=0.5, metadata=declare(
        "tracking-differentiator acceleration bound k_r of eq. 8 (Table 1: 0.5), > 0", "m/s2",
        low=0, low_open=True))
    switch_distance: float = field(default=1.0, metadata=declare(
        "distance below which eq. 9 switches to the true reference (latched)", "m", low=0))
    use_observer: bool = field(default=True, metadata=declare(
        "compensate the observed disturbance (false: Method I)"))
    use_transition: bool = field(default=True, metadata=declare(
        "arrange the transition process, eq. 7-9 (false: Method II)"))
    use_terminal_cost: bool = field(default=True, metadata=declare(
        "quasi-infinite terminal cost, eq. 21 (false: Method III)"))
    speed_floor: float = field(default=0.1, metadata=declare(
        "lowest reference speed used for the terminal-cost design", "m/s",
        low=0, low_open=True, high=MAX_REFERENCE_SPEED,
        reason="no surface vessel is faster; give a floor below the reference speed"))
    terminal_refresh_speed: float = field(default=0.05, metadata=declare(
        "reference-speed move after which the LQR gain K is redesigned", "m/s", low=0, low_open=True))
    terminal_refresh_yaw_rate: float = field(default=0.02, metadata=declare(
        "reference-yaw-rate move after which K is redesigned", "rad/s", low=0, low_open=True))
    slack_weight: float = field(default=1e4, metadata=declare(
        "penalty on the slack of the soft state-error bounds", low=0, low_open=True))
    osqp_eps: float = field(default=1e-6, metadata=declare(
        "OSQP absolute and relative tolerance", low=MIN_OSQP_EPS,
        reason="double precision cannot resolve the QP's residuals more finely: OSQP would run to osqp_max_iter "
        "every sample; the default is 1e-06"))
    osqp_scaling: int = field(default=3, metadata=declare(
        "Ruiz equilibration iterations of the full QP, the one with the soft state bounds (0: none; the "
        "input-only QP is only cost-scaled)", low=0))
    osqp_max_iter: int = field(default=10000, metadata=declare(
        "OSQP iteration limit per sample", low=1, high=MAX_OSQP_ITERATIONS,
        reason="each sample solves up to two QPs; the default is 10000"))
    paper_printed_signs: bool = field(default=False, metadata=declare(
        "use the printed (wrong) signs of eq. 11 and 29, for comparison only"))
    measurement_delay: float = field(default=0.0, metadata=declare(
        "transport delay of the measurements that the controller compensates, rounded to whole samples "
        "(0: none)", "s", low=0))
    actuation_delay: float = field(default=0.0, metadata=declare(
        "delay from the sample to when its command acts, compensated by predicting to that time and tracking "
        "the reference of that time; rounded to whole samples (0: none; one step for a Jacobi master)", "s", low=0))
    reference_model: str = field(default="paper", metadata=declare(
        "paper: eq. 6 with v_R = 0 (Assumption 1) | sway_consistent (beyond the paper): heading from the sway "
        "equation of eq. 5 with the observer's tau_dv_hat, needs m22 > m11",
        items=REFERENCE_MODELS))
    disturbance_model: str = field(default="constant", metadata=declare(
        "constant: the paper's observer (eq. 11), its estimate held over the horizon | wave (beyond the paper): "
        "a bias and an oscillator at the wave frequency per axis, forecast over the horizon and in eq. 29",
        items=DISTURBANCE_MODELS))
    wave_frequency: float = field(default=0.2, metadata=declare(
        "wave model: the wave frequency omega, known (wave_frequency_gain = 0) or the frequency lock's first "
        "guess", "rad/s", low=0, low_open=True))
    wave_frequency_gain: float = field(default=0.5, metadata=declare(
        "wave model: frequency-lock gain kappa, omega_dot = kappa omega (w - omega) on average (error time "
        "constant 1/(kappa omega)); 0: omega fixed at wave_frequency", low=0))
    wave_frequency_min: float = field(default=0.02, metadata=declare(
        "wave model: lowest frequency the lock may reach", "rad/s", low=0, low_open=True))
    wave_frequency_max: float = field(default=1.0, metadata=declare(
        "wave model: highest frequency the lock may reach, < pi / (2 sample_time)", "rad/s", low=0, low_open=True))
    wave_bandwidth: tuple = field(default=(2.0, 2.0, 2.0), metadata=declare(
        "wave model: bandwidth l of the main observer's bias pole", ("1/s",) * 3, low=0, low_open=True))
    wave_oscillator_ratio: float = field(default=1.5, metadata=declare(
        "wave model: the main observer's two oscillator poles at this multiple of omega (at most l / 3), "
        "1/s per rad/s; larger tracks a vessel the model describes better and a mismatched one worse "
        "(controller/wave_observer.py)", low=0, low_open=True))
    wave_lock_ratio: float = field(default=1.5, metadata=declare(
        "wave model: the narrow-band observer's poles (forecast, frequency lock) at this multiple of omega, "
        "1/s per rad/s", low=0, low_open=True))

    def __post_init__(self):
        if not isinstance(self.params, VesselParams):
            raise TypeError(f"params = {self.params!r}: must be a VesselParams")
        check(self, AXES)  # every single-field limit of the metadata; the relational checks follow
        if self.Nc > self.Np:
            raise ValueError(f"Nc = {self.Nc} > Np = {self.Np}: the control horizon must not exceed the prediction horizon")
        self._check_delays()
        weights = self.Q + self.R
        if max(weights) > MAX_WEIGHT_RATIO * min(weights):
            raise ValueError(f"Q = {self.Q}, R = {self.R}: the weights span {max(weights) / min(weights):.3g}, beyond "
                             f"the limit of {MAX_WEIGHT_RATIO:g} (the smaller ones vanish against the larger in eq. "
                             "21's Riccati equation); bring them within a factor 1e12 of one another")
        self._check_wave_model()

    def _check_delays(self) -> None:
        """measurement_delay, actuation_delay and their sum against MAX_DELAY_SAMPLES samples."""
        longest = MAX_DELAY_SAMPLES * self.sample_time
        for name in ("measurement_delay", "actuation_delay"):
            value = getattr(self, name)
            if value > longest:
                raise ValueError(f"{name} = {value:g} s is beyond the limit of {MAX_DELAY_SAMPLES} samples "
                                 f"({longest:g} s at sample_time = {self.sample_time:g} s): the predictor integrates "
                                 f"every delayed sample at every sample; give a delay <= {longest:g} s")
        if self.measurement_delay + self.actuation_delay > longest:
            raise ValueError(f"measurement_delay + actuation_delay = {self.measurement_delay:g} + "
                             f"{self.actuation_delay:g} s is beyond the limit of {MAX_DELAY_SAMPLES} samples "
                             f"({longest:g} s at sample_time = {self.sample_time:g} s): the predictor integrates "
                             f"every delayed sample at every sample; give delays summing to <= {longest:g} s")

    def _check_wave_model(self) -> None:
        """The wave model's frequency window: min < max < pi / (2 sample_time), the frequency within."""
        w_min, w_max, nyquist = self.wave_frequency_min, self.wave_frequency_max, math.pi / (2.0 * self.sample_time)
        if not (w_min < w_max < nyquist):
            raise ValueError(f"wave_frequency_min = {w_min!r}, wave_frequency_max = {w_max!r}: need "
                             f"0 < min < max < pi / (2 sample_time) = {nyquist:.4g} rad/s")
        if not (w_min <= self.wave_frequency <= w_max):
            raise ValueError(f"wave_frequency = {self.wave_frequency!r}: must lie in [wave_frequency_min, "
                             f"wave_frequency_max] = [{w_min}, {w_max}] rad/s")

    @property
    def delay_samples(self) -> int:
        """d: the measurement delay in whole samples, round(measurement_delay / sample_time)."""
        return int(round(self.measurement_delay / self.sample_time))

    @property
    def actuation_samples(self) -> int:
        """a: the actuation delay in whole samples, round(actuation_delay / sample_time)."""
        return int(round(self.actuation_delay / self.sample_time))


PRESETS = {
    "proposed": {},
    "method_I": {"use_observer": False},
    "method_II": {"use_transition": False},
    "method_III": {"use_terminal_cost": False},
    # beyond the paper: the best configuration this project offers (docs/beyond_the_paper.md)
    "best": {"reference_model": "sway_consistent", "disturbance_model": "wave"},
}


def preset(name: str, **overrides) -> ControllerConfig:
    """The configuration of a method of the paper, with any field overridden."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")
    names = {f.name for f in dataclasses.fields(ControllerConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown ControllerConfig field(s) {unknown}; valid fields: {', '.join(sorted(names))}")
    return ControllerConfig(**{**PRESETS[name], **overrides})


@dataclass
class ControlOutput:
    """One controller sample: tau (2,) [N, N.m], reference (6,), disturbance_estimate (3,), QP status.

    qp_status: 0 = solved, else OSQP's status value (2 = solved inaccurate, solution used;
    others: the fallback increment was applied); solve_time: OSQP wall time (s);
    state_bounds_active: the soft state-error bounds bound (the full QP was solved);
    timing: wall times (s) of the parts of the step;
    wave_frequency: the wave model's frequency omega (rad/s) after this sample (0: constant model).
    sway_weight, wave_weight: the share of the sway-consistent reference and of the wave model (1: the
    part's model, 0: the paper's method; `monitor`), 0 for a part not configured; sway_ratio,
    wave_ratio: their monitors' residual ratios q (0 before a monitor starts or without the part).
    """

    tau: np.ndarray
    reference: np.ndarray
    disturbance_estimate: np.ndarray
    qp_status: int
    qp_status_text: str
    solve_time: float
    state_bounds_active: bool = False
    timing: dict = field(default_factory=dict)
    wave_frequency: float = 0.0
    sway_weight: float = 0.0
    wave_weight: float = 0.0
    sway_ratio: float = 0.0
    wave_ratio: float = 0.0


def _finite_vector(value, n: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} has shape {arr.shape}, expected ({n},)")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} = {arr.tolist()} holds NaN or inf; pass a finite [x, y, psi, u, v, r]")
    return arr


def _reference_speed(derivs, t: float) -> float:
    """|(x_R', y_R')| (m/s) of trajectory derivatives (4, 2); ValueError beyond MAX_REFERENCE_SPEED."""
    speed = math.hypot(float(derivs[1][0]), float(derivs[1][1]))
    if not speed <= MAX_REFERENCE_SPEED:
        raise ValueError(f"the reference speed {speed:.6g} m/s at t = {t:.6g} s is beyond the limit of "
                         f"{MAX_REFERENCE_SPEED:g} m/s (no surface vessel is that fast); lower the trajectory's speed")
    return speed


class TrackingController:
    """The controller of eq. 29 tracking `trajectory` (an object with evaluate(t) -> (4, 2))."""

    def __init__(self, trajectory, config: ControllerConfig, initial_state, t0: float = 0.0):
        self.trajectory, self.config = trajectory, config
        c = config
        chi0 = _finite_vector(initial_state, 6, "initial_state")
        h = c.sample_time
        transition = settings_of(TransitionSettings, c)
        self.td = TrackingDifferentiator(transition, chi0[:2], h) if c.use_transition else None
        self.switch = Switch(transition)
        observer = settings_of(ObserverSettings, c)
        if c.disturbance_model == "wave":
            self.observer = WaveObserver(settings_of(WaveSettings, c), h)
            self.paper_observer = DisturbanceObserver(observer, h, chi0[3:])
            self.paper_estimate = np.zeros(3)  # the paper's estimate at the last sample (N, N, N.m)
        else:
            self.observer = DisturbanceObserver(observer, h, chi0[3:])
        self.forecasting = c.disturbance_model == "wave" and c.use_observer
        self.wave_monitor = wave_monitor(h) if self.forecasting else None
        self.compensation_sign = 1.0 if c.paper_printed_signs else -1.0
        self.terminal = TerminalCost(settings_of(TerminalSettings, c), h) if c.use_terminal_cost else None
        self.mpc = MPC(settings_of(MPCSettings, c))
        self.tau_min, self.tau_max = np.array(c.tau_min), np.array(c.tau_max)
        self.sway = SwayReference(settings_of(SwaySettings, c), h) if c.reference_model == "sway_consistent" else None
        self.sway_monitor = None if self.sway is None else sway_monitor(h)
        self.heading = float(chi0[2])  # last reference heading (rad, continuous)
        self.tau_err = np.zeros(2)  # tau_err(k-1) of eq. 18
        self.applied = np.zeros((c.delay_samples + c.actuation_samples, 2))  # the last d + a commands, oldest first
        self.references = np.zeros((c.actuation_samples, 6))  # the references of the next a sample times, oldest first
        self.trend = DisturbanceTrend(h)  # of the estimate, over the d + a samples (`_extrapolate`)
        self.samples = 0
        self.t_last = float(t0)
        speed = _reference_speed(trajectory.evaluate(t0), t0)
        if self.terminal is not None:  # a kappa outside eq. 21's window fails here, not mid-run
            self.terminal.check(c.speed_floor, 0.0)
            self.terminal.check(speed, 0.0)

    def _reference_derivatives(self, t: float, position: np.ndarray) -> np.ndarray:
        derivs = np.asarray(self.trajectory.evaluate(t), dtype=float)
        _reference_speed(derivs, t)
        if self.td is None or self.switch.update(math.hypot(position[0] - derivs[0, 0], position[1] - derivs[0, 1])):
            return derivs
        return np.vstack([self.td.step(derivs[0]), np.zeros((1, 2))])

    def _horizon_terms(self, ahead: np.ndarray, tau_R: np.ndarray, balanced_v: float, weight: float = 1.0
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The MPC's input offsets (Nc, 2) and drift (Np, 6) from the wave model's forecast `ahead` (>= Np, 3).

        At step i of the horizon the compensation of eq. 29 will be the forecast over that step,
        offset_i = tau_R - [ahead_u, ahead_r]_i, so the forecast cancels in surge and yaw. The sway
        force, which no actuator cancels, drives the error model (Euler, as eq. 15) by what the
        reference, held over the horizon (eq. 20), does not balance:
        drift_i = h [0, 0, 0, 0, (ahead_v,i - balanced_v) / m22, 0], balanced_v the sway force the
        reference was computed with (0 for the paper's, v_R = 0; this sample's forecast for the
        sway-consistent one, times its weight). The drift is scaled by the wave model's weight: at 0 the
        paper's MPC, whose error model has none.
        """
        c = self.config
        offsets = tau_R + self.compensation_sign * ahead[:c.Nc, [0, 2]]
        drift = np.zeros((c.Np, 6))
        drift[:, 4] = weight * c.sample_time / c.params.m22 * (ahead[:c.Np, 1] - balanced_v)
        return offsets, drift

    def step(self, t: float, measured_state) -> ControlOutput:
        """Command for the sample at time t (s) from the measured state (6,)."""
        t_start = time.perf_counter()
        chi = _finite_vector(measured_state, 6, "measured_state")
        if not math.isfinite(t):
            raise ValueError(f"t = {t!r} is not a finite time")
        c = self.config
        nu = chi[3:]
        tau_d_hat = self.observer.estimate(nu)
        d = len(self.applied)  # d + a of the module docstring: the samples predicted over
        # the wave model's forecast: mean disturbance over each sample from the estimate's (d samples old) on,
        # blended with the paper's held estimate by the wave monitor's weight (None at weight 0)
        forecast, wave_weight = None, 0.0
        if self.forecasting:
            tau_d_hat, forecast, wave_weight = self._monitored_forecast(nu, tau_d_hat, d + c.Np)
        disturbance = tau_d_hat if c.use_observer else np.zeros(3)  # over this sample (held: the paper)
        window = disturbance  # over the d samples predicted over
        if forecast is not None:
            disturbance, window = forecast[d], forecast[:d]
        if d:  # pair the measurement with the command acting then, predict to when this command acts
            self._hold(nu, np.array([self.applied[0, 0], 0.0, self.applied[0, 1]]))
            if c.use_observer and c.actuation_samples:
                window, disturbance, forecast = self._extrapolate(d, tau_d_hat, forecast)
            chi = predict(chi, self.applied, window, c.params, c.sample_time)
        derivs = self._reference_derivatives(t + c.actuation_samples * c.sample_time, chi[:2])
        if c.disturbance_model == "wave" and self.td is not None and not self.switch.latched:
            self.observer.hold_start()  # the wave model's oscillators wait for the transient's end
        if self.sway is None:
            chi_R, tau_R = reference(derivs, c.params, self.heading)
            sway_weight = 0.0
        else:
            chi_R, tau_R, sway_weight = self._monitored_sway_reference(derivs, disturbance[1], chi)
        self.heading = float(chi_R[2])
        offset = tau_R + self.compensation_sign * disturbance[[0, 2]]  # applied tau = offset + tau_err
        err = chi - chi_R
        err[2] = wrap_angle(err[2])
        A, B = jacobians(chi_R, tau_R, c.params)
        Ad, Bd = discretise(A, B, c.sample_time)
        P = None if self.terminal is None else self.terminal.weight(chi_R[3], chi_R[5], chi_R[2])
        t_lin = time.perf_counter()
        if forecast is None:
            qp = self.mpc.solve(err, self.tau_err, Ad, Bd, P, offset)
        else:
            balanced_v = sway_weight * disturbance[1]
            qp = self.mpc.solve(err, self.tau_err, Ad, Bd, P,
                                *self._horizon_terms(forecast[d:], tau_R, balanced_v, wave_weight))
        tau = np.minimum(np.maximum(offset + self.tau_err + qp.du0, self.tau_min), self.tau_max)  # = np.clip, faster
        self.tau_err = tau - offset
        if d:
            self.applied = np.vstack([self.applied[1:], tau])
        else:
            self._hold(nu, np.array([tau[0], 0.0, tau[1]]))
        reported = self._reference_of_the_sample(chi_R)
        self.samples += 1
        self.t_last = float(t)
        timing = {"linearisation_terminal": t_lin - t_start, "qp_build": qp.build_time,
                  "qp_solve": qp.solve_time, "total": time.perf_counter() - t_start}
        return ControlOutput(tau, reported, tau_d_hat, qp.status, qp.status_text, qp.solve_time,
                             qp.state_bounds_active, timing, getattr(self.observer, "omega", 0.0),
                             sway_weight, wave_weight,
                             0.0 if self.sway_monitor is None else self.sway_monitor.ratio,
                             0.0 if self.wave_monitor is None else self.wave_monitor.ratio)

    def _hold(self, nu: np.ndarray, tau3: np.ndarray) -> None:
        """The observers record nu (3,) and the command tau3 acting until the next sample."""
        self.observer.hold(nu, tau3)
        if self.wave_monitor is not None:
            self.paper_observer.hold(nu, tau3)

    def _monitored_forecast(self, nu: np.ndarray, wave_estimate: np.ndarray, n: int
                            ) -> tuple[np.ndarray, np.ndarray | None, float]:
        """(estimate (3,), forecast (n, 3) or None, weight) of the wave model blended with the paper's
        observer by the wave monitor (`monitor`), which this updates once the wave model's oscillators run."""
        paper = self.paper_observer.estimate(nu)
        wave = self.observer
        if wave.samples > wave.start_samples and wave.innovation is not None:
            self.wave_monitor.update(wave.innovation, wave.sample_mean - self.paper_estimate)
        self.paper_estimate = paper
        weight = self.wave_monitor.weight
        if weight <= 0.0:
            return paper, None, 0.0
        return blend(paper, wave_estimate, weight), blend(paper, wave.forecast(n), weight), weight

    def _monitored_sway_reference(self, derivs: np.ndarray, tau_dv: float, chi: np.ndarray
                                  ) -> tuple[np.ndarray, np.ndarray, float]:
        """(chi_R (6,), tau_R (2,), weight): the sway-consistent reference blended with the paper's by
        the sway monitor (`monitor`), which this updates while the crab-angle ODE runs."""
        c = self.config
        chi_s, tau_s = self.sway.reference(derivs, tau_dv, self.heading,
                                           hold=not (self.td is None or self.switch.latched))
        if self.sway.force is None:  # the paper's reference (start, low speed)
            return chi_s, tau_s, self.sway_monitor.weight
        self.sway_monitor.update((chi[4] - chi_s[4], 0.0, 0.0), (chi[4], 0.0, 0.0))
        weight = self.sway_monitor.weight
        if weight >= 1.0:
            return chi_s, tau_s, 1.0
        chi_p, tau_p = reference(derivs, c.params, self.heading)
        if weight > 0.0:
            chi_s = chi_s.copy()
            chi_s[2] = chi_p[2] + wrap_angle(chi_s[2] - chi_p[2])
        return blend(chi_p, chi_s, weight), blend(tau_p, tau_s, weight), weight

    def _extrapolate(self, d: int, tau_d_hat: np.ndarray, forecast: np.ndarray | None):
        """The disturbance over the d samples predicted over (d, 3), over the sample the command acts (3,)
        and the wave model's forecast (or None) from then on, extrapolated from the estimate's trend
        (controller/predictor.py): the command gets estimate + d trend, what a delay-free controller
        would have then. The paper's observer holds a point estimate that lags a steady rate by 1/l
        (eq. 11: e_dot = tau_d_dot - L e), so window sample j takes it at j + 1/2 + 1 / (l h) samples;
        the wave model's forecast is the mean over a sample, unbiased in steady state, at j; its own
        forecast is kept for the change over the MPC's horizon."""
        now = tau_d_hat if forecast is None else forecast[0]
        trend = self.trend.update(now)
        acting = now + d * trend
        if forecast is None:
            lead = 0.5 + 1.0 / (np.array(self.config.observer_gains) * self.config.sample_time)
            return now + (np.arange(d)[:, None] + lead) * trend, acting, None
        forecast = forecast.copy()
        forecast[d:] += acting - forecast[d]
        forecast[:d] = now + np.arange(d)[:, None] * trend
        return forecast[:d], forecast[d], forecast

    def _reference_of_the_sample(self, chi_R: np.ndarray) -> np.ndarray:
        """The reference of this sample's time: chi_R itself without an actuation delay, else the one
        computed a samples earlier (the first one computed until there is one), chi_R queued."""
        if not len(self.references):
            return chi_R
        if not self.samples:
            self.references[:] = chi_R
        reported = self.references[0].copy()
        self.references = np.vstack([self.references[1:], chi_R])
        return reported

    def get_state(self) -> dict:
        """The whole internal state as plain picklable data (numpy arrays, floats, bools)."""
        state = {
            "td_x1": None if self.td is None else self.td.x1.copy(),
            "td_x2": None if self.td is None else self.td.x2.copy(),
            "latched": self.switch.latched,
            "observer": self.observer.get_state(),
            "tau_err": self.tau_err.copy(),
            "applied": self.applied.copy(),
            "references": self.references.copy(),
            "trend": self.trend.get_state(),
            "heading": self.heading,
            "sway": None if self.sway is None else self.sway.get_state(),
            "sway_monitor": None if self.sway_monitor is None else self.sway_monitor.get_state(),
            "wave_monitor": None if self.wave_monitor is None else {
                **self.wave_monitor.get_state(), "paper_observer": self.paper_observer.get_state(),
                "paper_estimate": self.paper_estimate.copy()},
            "samples": self.samples,
            "t_last": self.t_last,
            "mpc": self.mpc.get_state(),
            "terminal": None if self.terminal is None else self.terminal.get_state(),
        }
        return copy.deepcopy(state)

    def set_state(self, state: dict) -> None:
        """Restore a state from get_state(); the following outputs are then bit-identical."""
        state = copy.deepcopy(state)
        if self.td is not None:
            self.td.x1, self.td.x2 = state["td_x1"], state["td_x2"]
        self.switch.latched = bool(state["latched"])
        self.observer.set_state(state["observer"])
        self.tau_err = state["tau_err"]
        self.applied = state["applied"]
        self.references = state["references"]
        self.trend.set_state(state["trend"])
        self.heading = float(state["heading"])
        if self.sway is not None:
            self.sway.set_state(state["sway"])
            self.sway_monitor.set_state(state["sway_monitor"])
        if self.wave_monitor is not None:
            self.wave_monitor.set_state(state["wave_monitor"])
            self.paper_observer.set_state(state["wave_monitor"]["paper_observer"])
            self.paper_estimate = np.array(state["wave_monitor"]["paper_estimate"])
        self.samples, self.t_last = int(state["samples"]), float(state["t_last"])
        self.mpc.set_state(state["mpc"])
        if self.terminal is not None:
            self.terminal.set_state(state["terminal"])
