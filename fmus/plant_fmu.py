"""USVPlant: the 3-DOF underactuated USV of eq. 1 (Wang et al. 2022) as an FMI 2.0 CS slave.

    eta_dot = J(psi) nu
    M nu_dot + C(nu) nu + D nu = tau + tau_d,   tau = [sat(tau_u), 0, sat(tau_r)]

with M = diag(m11, m22, m33), D = diag(d11, d22, d33), C(nu) as printed in the paper, and
the disturbance of the interface contract tau_d,i(t) = bias_i + amp_i sin(omega_i t).
Inputs are held over a communication step (zero-order hold) and saturated at
+-tau_u_max, +-tau_r_max. State eta = [x, y, psi] (m, m, rad; psi not wrapped),
nu = [u, v, r] (m/s, m/s, rad/s).

Integration. Each doStep is cut into equal substeps of at most H_MAX = 0.1 s; each
substep is one Gragg-Bulirsch-Stoer step (`gbs_step`: modified midpoint rule with
n = 2, 4, ..., 12 substeps, Aitken-Neville extrapolation in h^2; Hairer, Norsett and
Wanner, Solving ODEs I, sec. II.9). Rows are added until two successive extrapolants
agree to RTOL = ATOL = 1e-9 (RMS of |a - b| / (ATOL + RTOL |a|)); a substep that does
not converge with n = 12 is halved, at most MAX_HALVINGS times, then doStep fails with
an error. The difference of the last two rows is the error of the lower-order one, so
the accepted value is better than the tolerance. There is no memory from one doStep to
the next (no step-size history): FMU get/set state is exact.

Why hand-written numerics (measured on Case I, 0.1 s steps, a shared loaded machine):
scipy's integrators at this size cost their Python overhead, not arithmetic. Per step,
solve_ivp DOP853 rtol 1e-10 ~500 us; odeint (LSODA, analytic Jacobian) ~370 us and
2e-7 off at 0.01 s steps; ode('dop853') reused ~200 us. This integrator, plain floats
in one loop, ~95 us while the boat spins at up to 17 rad/s and 40-80 us in a Case I
closed loop (5-7x faster than solve_ivp). Error after 10 s of Case I against DOP853 at
rtol 1e-13: <= 8.4e-9 for steps of 0.01 to 1 s (solve_ivp DOP853 rtol 1e-10: 1.0e-9;
the spec is 1e-6). Figures: `python -m benchmarks.run --only bench_fmus`. The plant
imports neither scipy nor numpy, so it does not load scipy.optimize, scipy.fft or
their _uarray into a host.
"""
from __future__ import annotations

import math
from typing import NamedTuple

from pythonfmu import Fmi2Causality, Fmi2Variability
from pythonfmu.default_experiment import DefaultExperiment

from ._fmi import STEPPING, TERMINATED, FmuBase

RTOL = 1e-9
ATOL = 1e-9
H_MAX = 0.1  # s, longest GBS substep
SEQUENCE = (2, 4, 6, 8, 10, 12)  # midpoint substeps per extrapolation row (harmonic sequence)
MAX_HALVINGS = 10  # shortest substep H_MAX / 2**10 ~ 0.1 ms
# Aitken-Neville weights: T[j][k+1] = T[j][k] + (T[j][k] - T[j-1][k]) / ((n_j / n_(j-k-1))^2 - 1),
# the error of the midpoint rule being a series in even powers of the substep (Gragg; HNW I, sec. II.9).
_NEVILLE = [[1.0 / ((n / SEQUENCE[j - k - 1]) ** 2 - 1.0) for k in range(j)] for j, n in enumerate(SEQUENCE)]

# Table 1 of the paper (Do and Pan's model ship).
MODEL_DEFAULTS = {"m11": 25.8, "m22": 33.8, "m33": 2.76, "d11": 12.0, "d22": 17.0, "d33": 0.5}
MODEL_UNITS = {"m11": "kg", "m22": "kg", "m33": "kg.m2", "d11": "kg/s", "d22": "kg/s", "d33": "kg.m2/s"}
STATE = ("x", "y", "psi", "u", "v", "r")
STATE_UNITS = {"x": "m", "y": "m", "psi": "rad", "u": "m/s", "v": "m/s", "r": "rad/s"}
STATE_MEANING = {"x": "position north in the earth frame", "y": "position east in the earth frame",
                 "psi": "heading (not wrapped, continuous)", "u": "surge velocity (body frame)",
                 "v": "sway velocity (body frame)", "r": "yaw rate"}
AXES = {"u": ("N", "surge"), "v": ("N", "sway"), "r": ("N.m", "yaw")}


class Coefficients(NamedTuple):
    """The parameters the right-hand side of eq. 1 reads, in the order the integrator unpacks them;
    the disturbance on axis a is tau_da(t) = dist_a_bias + dist_a_amp sin(dist_a_omega t)."""

    m11: float
    m22: float
    m33: float
    d11: float
    d22: float
    d33: float
    dist_u_bias: float
    dist_v_bias: float
    dist_r_bias: float
    dist_u_amp: float
    dist_v_amp: float
    dist_r_amp: float
    dist_u_omega: float
    dist_v_omega: float
    dist_r_omega: float


def usv_rhs(t: float, chi, p: Coefficients, tau_u: float, tau_r: float) -> tuple:
    """d chi / dt of eq. 1 (6 floats); chi = [x, y, psi, u, v, r]."""
    m11, m22, m33, d11, d22, d33, bu, bv, br, au, av, ar, wu, wv, wr = p
    _, _, psi, u, v, r = chi
    c, s = math.cos(psi), math.sin(psi)
    return (c * u - s * v,
            s * u + c * v,
            r,
            (tau_u + bu + au * math.sin(wu * t) + m22 * v * r - d11 * u) / m11,
            (bv + av * math.sin(wv * t) - m11 * u * r - d22 * v) / m22,
            (tau_r + br + ar * math.sin(wr * t) + (m11 - m22) * u * v - d33 * r) / m33)


def _midpoint(t: float, H: float, n: int, chi, f0: tuple, p: Coefficients, tau_u: float, tau_r: float) -> tuple:
    """Gragg's modified midpoint rule over [t, t + H] with n substeps (HNW I, sec. II.9), no smoothing.

    f0 = usv_rhs at (t, chi), shared by all rows. The right-hand side is eq. 1 written out
    inline (the same formula as `usv_rhs`): 1.2 us an evaluation against 2.4 us calling
    usv_rhs and building lists (measured), and the evaluations are the whole cost.
    """
    m11, m22, m33, d11, d22, d33, bu, bv, br, au, av, ar, wu, wv, wr = p
    h = H / n
    h2 = 2.0 * h
    x0, y0, s0, u0, v0, r0 = chi
    x1, y1, s1, u1, v1, r1 = (a + h * b for a, b in zip(chi, f0))
    fu, fr, mdiff = tau_u + bu, tau_r + br, m11 - m22
    for m in range(1, n):
        tm = t + m * h
        c, s = math.cos(s1), math.sin(s1)
        x0, y0, s0, u0, v0, r0, x1, y1, s1, u1, v1, r1 = (
            x1, y1, s1, u1, v1, r1,
            x0 + h2 * (c * u1 - s * v1),
            y0 + h2 * (s * u1 + c * v1),
            s0 + h2 * r1,
            u0 + h2 * (fu + au * math.sin(wu * tm) + m22 * v1 * r1 - d11 * u1) / m11,
            v0 + h2 * (bv + av * math.sin(wv * tm) - m11 * u1 * r1 - d22 * v1) / m22,
            r0 + h2 * (fr + ar * math.sin(wr * tm) + mdiff * u1 * v1 - d33 * r1) / m33)
    return x1, y1, s1, u1, v1, r1


def _extrapolate(t: float, H: float, chi, p: Coefficients, tau_u: float, tau_r: float) -> list | None:
    """chi at t + H from the extrapolation table, or None if it does not converge (or overflows)."""
    try:
        f0 = usv_rhs(t, chi, p, tau_u, tau_r)
        previous = []
        for j, n in enumerate(SEQUENCE):
            row = [_midpoint(t, H, n, chi, f0, p, tau_u, tau_r)]
            for k, w in enumerate(_NEVILLE[j]):
                row.append([a + (a - b) * w for a, b in zip(row[k], previous[k])])
            if j:
                err = sum([((a - b) / (ATOL + RTOL * abs(a))) ** 2 for a, b in zip(row[j], row[j - 1])])
                if err <= 6.0:  # RMS of the scaled difference <= 1; False for NaN
                    return row[j]
            previous = row
    except (ValueError, OverflowError):  # math.cos of an overflowed heading
        pass
    return None


def gbs_step(t: float, H: float, chi, p: Coefficients, tau_u: float, tau_r: float, halvings: int = 0) -> list:
    """chi (6 floats) at t + H (s) from chi at t, inputs held; halves H where the extrapolation fails."""
    out = _extrapolate(t, H, chi, p, tau_u, tau_r)
    if out is not None:
        return out
    if halvings == MAX_HALVINGS:
        raise RuntimeError(f"the integration did not converge to rtol = atol = {RTOL:g} on a substep of {H:.3g} s "
                           f"at t = {t:.6g} s (state {[float(a) for a in chi]}); the model is too stiff or diverges: "
                           "check the inertias m11..m33 against the dampings d11..d33 "
                           "(time constants m_ii / d_ii below ~1 ms)")
    half = 0.5 * H
    chi = gbs_step(t, half, chi, p, tau_u, tau_r, halvings + 1)
    return gbs_step(t + half, half, chi, p, tau_u, tau_r, halvings + 1)


class USVPlant(FmuBase):
    """Underactuated USV plant (eq. 1) with the contract's disturbance; see the module docstring."""

    author = "usv-cosim"
    description = "Underactuated USV, 3-DOF model of Wang et al. 2022 eq. 1, with sinusoidal disturbance"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        IN, OUT = Fmi2Causality.input, Fmi2Causality.output

        def P(name, value, description, unit, tunable=False):  # until initialised, outputs follow the parameters
            variability = Fmi2Variability.tunable if tunable else Fmi2Variability.fixed
            self._real(name, value, Fmi2Causality.parameter, description, unit, variability=variability)

        self._real("tau_u", 0.0, IN, "surge force command (saturated at tau_u_max)", "N")
        self._real("tau_r", 0.0, IN, "yaw moment command (saturated at tau_r_max)", "N.m")
        for name in STATE:
            self._real(name, 0.0, OUT, STATE_MEANING[name], STATE_UNITS[name])
        for axis, (unit, word) in AXES.items():
            self._real(f"tau_d{axis}", 0.0, OUT, f"{word} disturbance acting now (ground truth)", unit)
        for name, value in MODEL_DEFAULTS.items():
            kind = "inertia incl. added mass" if name[0] == "m" else "linear hydrodynamic damping"
            P(name, value, f"{kind} {name} (Table 1)", MODEL_UNITS[name])
        for name in STATE:
            P(f"{name}0", 0.0, f"initial {name}: {STATE_MEANING[name]}", STATE_UNITS[name])
        for axis, (unit, word) in AXES.items():
            P(f"dist_{axis}_bias", 0.0, f"{word} disturbance bias: tau_d{axis} = bias + amp*sin(omega*t) (tunable)",
              unit, tunable=True)
            P(f"dist_{axis}_amp", 0.0, f"{word} disturbance amplitude (tunable)", unit, tunable=True)
            P(f"dist_{axis}_omega", 0.0, f"{word} disturbance angular frequency (tunable)", "rad/s", tunable=True)
        P("tau_u_max", 48.0, "surge force saturation |tau_u| <= tau_u_max (Table 1; tunable, >= 0)", "N", tunable=True)
        P("tau_r_max", 48.0, "yaw moment saturation |tau_r| <= tau_r_max (Table 1; tunable, >= 0)", "N.m", tunable=True)
        self._initial_outputs()

    # -- FMI hooks (fmus/_fmi.py) ---------------------------------------------------
    def _on_setup(self, start_time):
        self._initial_outputs()

    def _on_exit_initialisation(self):
        problem = self._invalid_parameter()
        if problem:
            raise ValueError(problem)
        self._initial_outputs()

    def _check_set(self, name, value):
        """During the run the tunable parameters (disturbance, saturation) must stay usable;
        before, anything goes until fmi2ExitInitializationMode checks them all."""
        if self._phase != STEPPING:
            return None
        if not math.isfinite(value):
            return f"a tunable parameter must be finite during the run (t = {self.time:.6g} s)"
        if name in ("tau_u_max", "tau_r_max") and value < 0:
            return f"an actuator limit must be >= 0 (0 = actuator lost; t = {self.time:.6g} s)"
        return None

    def _on_set(self, name):
        """Before initialisation the outputs follow the parameters; during the run a new
        disturbance acts from the current time on (the saturation is read at each step)."""
        if self._phase != STEPPING:
            self._initial_outputs()
        elif name.startswith("dist_"):
            self._coefficients = self._read_coefficients()
            self._update_disturbance(self.time)

    def _on_step(self, t, h):
        self._integrate(t, h)

    # -- model ----------------------------------------------------------------------
    def _invalid_parameter(self) -> str | None:
        """Why the parameters are unusable, or None."""
        values = self._parameter_values()
        for name, value in values.items():
            if not math.isfinite(value):
                return f"parameter {name} = {value} is not finite"
        for name in ("m11", "m22", "m33"):
            if values[name] <= 0:
                return f"parameter {name} = {values[name]} must be > 0 (an inertia)"
        for name in ("d11", "d22", "d33"):
            if values[name] < 0:
                return f"parameter {name} = {values[name]} must be >= 0 (a damping coefficient)"
        for name in ("tau_u_max", "tau_r_max"):
            if values[name] <= 0:
                return f"parameter {name} = {values[name]} must be > 0 (an actuator limit)"
        return None

    def _read_coefficients(self) -> Coefficients:
        # float(): a numpy scalar set in-process would make every operation of the integrator ~3x slower
        return Coefficients(*(float(getattr(self, name)) for name in Coefficients._fields))

    def _initial_outputs(self) -> None:
        """Outputs at the start time from the parameters (valid in initialisation mode, FMI 2.0 sec. 4.2.4)."""
        self._coefficients = self._read_coefficients()
        for name in STATE:
            setattr(self, name, getattr(self, f"{name}0"))
        self._update_disturbance(self.time)

    def _integrate(self, t0: float, h: float) -> None:
        tau_u = float(min(max(self.tau_u, -self.tau_u_max), self.tau_u_max))
        tau_r = float(min(max(self.tau_r, -self.tau_r_max), self.tau_r_max))
        chi = tuple(float(getattr(self, name)) for name in STATE)
        # hosts that derive h from a difference of times pass e.g. 0.4 - 0.3 = 0.10000000000000003:
        # that is one substep, not two (which would change the result at the 1e-11 level)
        n = max(1, math.ceil(h / H_MAX - 1e-9))
        for i in range(n):
            chi = gbs_step(t0 + i * h / n, h / n, chi, self._coefficients, tau_u, tau_r)
        for name, value in zip(STATE, chi):
            setattr(self, name, value)
        self._update_disturbance(t0 + h)

    def _update_disturbance(self, t: float) -> None:
        p = self._coefficients
        self.tau_du = p.dist_u_bias + p.dist_u_amp * math.sin(p.dist_u_omega * t)
        self.tau_dv = p.dist_v_bias + p.dist_v_amp * math.sin(p.dist_v_omega * t)
        self.tau_dr = p.dist_r_bias + p.dist_r_amp * math.sin(p.dist_r_omega * t)

    def _restore(self, snapshot: dict) -> None:
        super()._restore(snapshot)  # every variable, the parameters included
        if self._phase in (STEPPING, TERMINATED):
            problem = self._invalid_parameter()
            if problem:
                raise ValueError(problem)
        self._coefficients = self._read_coefficients()
