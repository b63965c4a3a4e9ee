"""USVPlant: the 3-DOF underactuated USV of eq. 1 (Wang et al. 2022) as an FMI 2.0 CS slave.

    eta_dot = J(psi) nu
    M nu_dot + C(nu) nu + D nu = tau + tau_d,   tau = [sat(tau_u), 0, sat(tau_r)]

with M = diag(m11, m22, m33), D = diag(d11, d22, d33), C(nu) as printed in the paper, and
the disturbance of the interface contract tau_d,i(t) = bias_i + amp_i sin(omega_i t).
Inputs are held over a communication step (zero-order hold) and saturated at
+-tau_u_max, +-tau_r_max. State eta = [x, y, psi] (m, m, rad; psi not wrapped),
nu = [u, v, r] (m/s, m/s, rad/s).

The variables, their limits and the integrator's constants are declared in
fmus/models/usv_plant.py (the native plants read the same declaration).

Integration. Each doStep is cut into equal substeps of at most STEP_MAX = 0.1 s; each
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
import operator
from typing import NamedTuple

from pythonfmu import Fmi2Causality, Fmi2Variability
from pythonfmu.default_experiment import DefaultExperiment

from .guard import STEPPING, TERMINATED, FmuBase
from ..models import usv_plant as declared
from ..models.usv_plant import ATOL, MAX_HALVINGS, RTOL, SEQUENCE, STATES, STEP_MAX

# Aitken-Neville weights: T[j][k+1] = T[j][k] + (T[j][k] - T[j-1][k]) / ((n_j / n_(j-k-1))^2 - 1),
# the error of the midpoint rule being a series in even powers of the substep (Gragg; HNW I, sec. II.9).
_NEVILLE = [[1.0 / ((n / SEQUENCE[j - k - 1]) ** 2 - 1.0) for k in range(j)] for j, n in enumerate(SEQUENCE)]
_OPS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}
_LIMITS = {v.name: v.limits for v in declared.VARIABLES if v.limits}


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


def eq1(p: Coefficients, tau_u: float, tau_r: float):
    """Eq. 1 with the coefficients and the held inputs bound, the one place Python writes it:
    forces(t, psi, u, v, r) -> (x_dot, y_dot, F_u, F_v, F_r), with M nu_dot = F and psi_dot = r.

    F rather than nu_dot: the midpoint stage multiplies F by its step before dividing by M,
    usv_rhs divides first (the rounding of each is as it always was). A closure over plain
    floats: the coefficients are unpacked once per extrapolation, not once per evaluation.
    Measured against eq. 1 written into the stage (the plant before): a 0.1 s step of Case I
    through fmpy 12 % slower (270 against 241 us, best of 5 runs of 60 s, one loaded machine).
    """
    m11, m22, m33, d11, d22, d33, bu, bv, br, au, av, ar, wu, wv, wr = p
    fu, fr, mdiff = tau_u + bu, tau_r + br, m11 - m22
    cos, sin = math.cos, math.sin

    def forces(t: float, psi: float, u: float, v: float, r: float) -> tuple:
        c, s = cos(psi), sin(psi)
        return (c * u - s * v,
                s * u + c * v,
                fu + au * sin(wu * t) + m22 * v * r - d11 * u,
                bv + av * sin(wv * t) - m11 * u * r - d22 * v,
                fr + ar * sin(wr * t) + mdiff * u * v - d33 * r)
    return forces


def usv_rhs(t: float, chi, p: Coefficients, tau_u: float, tau_r: float) -> tuple:
    """d chi / dt of eq. 1 (6 floats); chi = [x, y, psi, u, v, r]."""
    _, _, psi, u, v, r = chi
    x_dot, y_dot, fu, fv, fr = eq1(p, tau_u, tau_r)(t, psi, u, v, r)
    return x_dot, y_dot, r, fu / p.m11, fv / p.m22, fr / p.m33


def _midpoint(t: float, H: float, n: int, chi, f0: tuple, forces, p: Coefficients) -> tuple:
    """Gragg's modified midpoint rule over [t, t + H] with n substeps (HNW I, sec. II.9), no smoothing.

    f0 = usv_rhs at (t, chi), shared by all rows; forces: eq1(p, tau_u, tau_r).
    """
    m11, m22, m33 = p.m11, p.m22, p.m33
    h = H / n
    h2 = 2.0 * h
    x0, y0, s0, u0, v0, r0 = chi
    x1, y1, s1, u1, v1, r1 = (a + h * b for a, b in zip(chi, f0))
    for m in range(1, n):
        dx, dy, fu, fv, fr = forces(t + m * h, s1, u1, v1, r1)
        x0, y0, s0, u0, v0, r0, x1, y1, s1, u1, v1, r1 = (
            x1, y1, s1, u1, v1, r1,
            x0 + h2 * dx, y0 + h2 * dy, s0 + h2 * r1,
            u0 + h2 * fu / m11, v0 + h2 * fv / m22, r0 + h2 * fr / m33)
    return x1, y1, s1, u1, v1, r1


def limit_problem(name: str, value: float, phase: str, time: float) -> str | None:
    """Why `value` breaks a declared limit of parameter `name` in `phase` ("initialization" or
    "running", at `time`), or None: the message of the generated C validator (fmus/build/generate.py
    c_limits) of the limits fmus/models/usv_plant.py declares."""
    for limit in _LIMITS.get(name, ()):
        if limit.phase in ("always", phase) and not _OPS[limit.op](value, limit.bound):
            when = f" at t = {time:.6g} s" if phase == "running" else ""
            return f"parameter {name} = {value:g} must be {limit.op} {limit.bound:g} ({limit.why}){when}"  # C's %g
    return None


def _extrapolate(t: float, H: float, chi, p: Coefficients, tau_u: float, tau_r: float) -> list | None:
    """chi at t + H from the extrapolation table, or None if it does not converge (or overflows)."""
    try:
        f0 = usv_rhs(t, chi, p, tau_u, tau_r)
        forces = eq1(p, tau_u, tau_r)
        previous = []
        for j, n in enumerate(SEQUENCE):
            row = [_midpoint(t, H, n, chi, f0, forces, p)]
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
    description = declared.DESCRIPTION
    default_experiment = DefaultExperiment(start_time=declared.DEFAULT_EXPERIMENT["startTime"],
                                           stop_time=declared.DEFAULT_EXPERIMENT["stopTime"],
                                           step_size=declared.DEFAULT_EXPERIMENT["stepSize"])

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for var in declared.VARIABLES:  # until initialised, outputs follow the parameters
            if var.type != "Real":  # the native plant would take another type; this class only Reals
                raise TypeError(f"{var.name} is declared {var.type} in fmus/models/usv_plant.py: the Python plant "
                                "registers Real variables only; extend USVPlant.__init__")
            self._real(var.name, 0.0 if var.start is None else var.start, Fmi2Causality[var.causality],
                       var.description, var.unit, variability=Fmi2Variability[var.variability])
        self._initial_outputs()

    # -- FMI hooks (fmus/runtime/guard.py) ------------------------------------------
    def _on_setup(self, start_time):
        self._initial_outputs()

    def _on_exit_initialisation(self):
        problem = self._invalid_parameter()
        if problem:
            raise ValueError(problem)
        self._initial_outputs()

    def _check_set(self, name, value):
        """A value that is not finite is refused when it is set, as the native plant does (its FMI
        layer); during the run the tunable parameters (disturbance, saturation) must also stay in
        their limits; before it, fmi2ExitInitializationMode checks the limits all at once."""
        if not math.isfinite(value):
            return f"parameter {name} = {value} is not finite at t = {self.time:.6g} s"
        if self._phase != STEPPING:
            return None
        return limit_problem(name, value, "running", self.time)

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
    def _invalid_parameter(self, phase: str = "initialization") -> str | None:
        """Why the parameters are unusable in `phase` (the declared limits), or None."""
        values = self._parameter_values()
        for name, value in values.items():
            if not math.isfinite(value):
                return f"parameter {name} = {value} is not finite"
        for name, value in values.items():
            problem = limit_problem(name, value, phase, self.time)
            if problem:
                return problem
        return None

    def _read_coefficients(self) -> Coefficients:
        # float(): a numpy scalar set in-process would make every operation of the integrator ~3x slower
        return Coefficients(*(float(getattr(self, name)) for name in Coefficients._fields))

    def _initial_outputs(self) -> None:
        """Outputs at the start time from the parameters (valid in initialisation mode, FMI 2.0 sec. 4.2.4)."""
        self._coefficients = self._read_coefficients()
        for name in STATES:
            setattr(self, name, getattr(self, f"{name}0"))
        self._update_disturbance(self.time)

    def _integrate(self, t0: float, h: float) -> None:
        tau_u = float(min(max(self.tau_u, -self.tau_u_max), self.tau_u_max))
        tau_r = float(min(max(self.tau_r, -self.tau_r_max), self.tau_r_max))
        chi = tuple(float(getattr(self, name)) for name in STATES)
        # hosts that derive h from a difference of times pass e.g. 0.4 - 0.3 = 0.10000000000000003:
        # that is one substep, not two (which would change the result at the 1e-11 level)
        n = max(1, math.ceil(h / STEP_MAX - 1e-9))
        for i in range(n):
            chi = gbs_step(t0 + i * h / n, h / n, chi, self._coefficients, tau_u, tau_r)
        for name, value in zip(STATES, chi):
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
            problem = self._invalid_parameter("running")
            if problem:
                raise ValueError(problem)
        self._coefficients = self._read_coefficients()
