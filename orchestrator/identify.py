"""Identify the controller's vessel model from a plant FMU alone (`usv-cosim identify`).

The controller's model is eq. 1 of the paper (controller/vessel.py):

    M nu_dot + C(nu) nu + D nu = tau,   M = diag(m11, m22, m33), D = diag(d11, d22, d33),
    C(nu) nu = [-m22 v r, m11 u r, (m22 - m11) u v],   tau = [tau_u, 0, tau_r]

plus the bounds of its command (tau_min_*, tau_max_*). The plant is driven through FMI only
(orchestrator.fmi.Instance), from rest, with the contract's disturbance parameters dist_*
set to 0 where it has them (a bias would be fitted as damping; the user's --set wins), by
the manoeuvres of `manoeuvres` (docs/identify.md):

- surge steps (tau_u = F/3, 2F/3, F, then 0; tau_r = 0): m11, d11 from the rise and coast-down;
- a 10/10 zig-zag (tau_u = F, tau_r = +-N switched when the heading passes +-10 degrees,
  IMO's zig-zag test with a yaw moment for the rudder) and a turning circle (tau_r = N
  held): m33, d33, and m22, d22 through the sway the turn induces (the sway/yaw coupling
  the diagonal model has: sway is driven only by m11 u r);
- for validation only, a 20/20 zig-zag at other amplitudes (0.7 F, 1.5 N);
- a yaw push from rest: sway/yaw coupling is present if it sways the plant (eq. 1 cannot);
- pushes from rest (SATURATION_WINDOW long) on each axis and sign: a command 10 % above the
  manoeuvres' largest must move the plant 5 % more (else they saturate: an error), and the
  limit probes (P, and a bisection below it) observe the thrust limits.

The fit is least squares (scipy.optimize.least_squares) on the recorded responses: from
every PREDICTION_SPACING of each fit record the model is simulated over PREDICTION_HORIZON with
the recorded commands, and the predicted u, v, r are compared with the recorded ones, each
channel scaled by its RMS. A horizon of seconds, not one step, weights the time constants
(what the controller's MPC predicts over) rather than the step-to-step derivative, which a
thruster lag the model lacks would bias; starting again from the measured state at that
spacing keeps an unstable mode of the model (the paper's vessel is directionally unstable)
from diverging over a whole record. The start is the equation-error fit of eq. 1 (linear
in the six parameters). Validation is a free run of the fitted model over the validation
manoeuvre's commands: NRMSE per channel (RMS of the error / RMS of the channel).

Thrust limits: a push of a larger command moves any vessel further until its actuator
saturates, and no further above: the limit is the smallest command whose push moves the
plant as far as the probe's (`observed_limits`; no model involved, so it holds for a vessel
with nonlinear damping and thruster lag as well). A limit above P / 1.1 is not observed and
not written: the controller keeps its own.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

import contract
from orchestrator import fmi
from orchestrator.errors import FMUError, ScenarioError, UsvCosimError
from orchestrator.spec import checks

# the controller's parameters identify writes, and the plant's it sets: the contract's
PARAMETERS = tuple(p.name for p in contract.CONTROLLER_MODEL_PARAMETERS)
LIMITS = tuple(p.name for p in contract.CONTROLLER_COMMAND_LIMITS)
LIMIT_OF = dict(zip(((0, -1.0), (0, 1.0), (1, -1.0), (1, 1.0)), LIMITS))  # (axis: u, r; sign) -> its limit
UNITS = {p.name: p.unit for p in contract.CONTROLLER_MODEL_PARAMETERS + contract.CONTROLLER_COMMAND_LIMITS}
DISTURBANCE = tuple(p.name for p in contract.PLANT_DISTURBANCE)
INITIAL_STATE = tuple(p.name for p in contract.PLANT_INITIAL_STATE)
PLANT_LIMITS = tuple(p.name for p in contract.PLANT_ACTUATOR_LIMITS)
INPUTS = ("tau_u", "tau_r")
OUTPUTS = ("u", "v", "r", "psi")
CHANNELS = ("u", "v", "r")

PREDICTION_HORIZON = 5.0  # s, of each simulated stretch of the fit
PREDICTION_SPACING = 1.0  # s, between the starts of the stretches
SUBSTEPS = 2  # RK4 substeps of the model per communication step
FIT_RANGE = math.log(100.0)  # the fit keeps each parameter within a factor 100 of its start
SHORTEST_TIME_CONSTANT = 2.0  # steps: the fit's m_ii / d_ii are at least this long
INCREMENT = 0.1  # the saturation check's larger command: 10 % more
SATURATION_WINDOW = 1.0  # s, from rest, of each saturation check
LIMIT_TOLERANCE = 0.002  # relative, of the limits the probes' bisection finds
PLATEAU = 1e-9  # relative: pushes above a limit move the plant as far as each other (to round-off)
RESPONSE_FLOOR = 1e-6  # m/s, rad/s: below this a manoeuvre's channel did not respond
POOR_FIT = 0.5  # validation NRMSE above which the output warns
COUPLING_FLOOR = 1e-3  # m, of sway speed per yaw rate in a yaw push from rest: above, coupling is present
DIVERGENCE = 1e3  # m/s, rad/s: above this the plant has diverged


class IdentifyError(UsvCosimError):
    """The plant did not respond, saturated or diverged during a manoeuvre, or cannot be driven."""


@dataclass(frozen=True)
class Settings:
    """The manoeuvres' amplitudes: force F (N), moment N (N.m), the limit probes' command P
    (N and N.m, above the limits to observe), the communication step (s)."""

    force: float = 5.0
    moment: float = 0.5
    probe: float = 100.0
    step: float = 0.1


@dataclass(frozen=True)
class Manoeuvre:
    """A named command law over `duration` s: law(t, psi, memory) -> (tau_u, tau_r); `memory`
    is a dict the law keeps between steps (the zig-zag's current side). `responds`: the
    channel that must move; `role`: what the record is for."""

    name: str
    duration: float
    law: Callable[[float, float, dict], tuple[float, float]]
    responds: str
    role: str = "fit"  # "fit", "validation" or "push" (a saturation check or a limit probe)


@dataclass
class Record:
    """What a manoeuvre recorded at its n + 1 communication points k h: nu (n+1, 3) = u, v, r,
    psi (n+1,), and tau (n, 2): the command held from point k to k + 1."""

    manoeuvre: Manoeuvre
    nu: np.ndarray
    psi: np.ndarray
    tau: np.ndarray


def surge_steps(force: float) -> Callable:
    """tau_u = F/3, 2F/3, F for 20 s each, then 0 for 20 s; tau_r = 0."""
    return lambda t, psi, memory: (force * (int(t // 20.0) + 1) / 3 if t < 60.0 else 0.0, 0.0)


def zigzag(force: float, moment: float, angle: float) -> Callable:
    """tau_u = F; tau_r = +N until the heading passes +angle (rad), then -N until it passes -angle, ..."""
    def law(t, psi, memory):
        side = memory.setdefault("side", 1.0)
        if side * psi >= angle:
            memory["side"] = side = -side
        return force, side * moment
    return law


def constant(force: float, moment: float) -> Callable:
    """tau_u = force, tau_r = moment throughout."""
    return lambda t, psi, memory: (force, moment)


def manoeuvres(s: Settings) -> list[Manoeuvre]:
    """The fit and validation manoeuvres at the settings' amplitudes (module docstring)."""
    F, N, P = s.force, s.moment, s.probe
    ten, twenty = math.radians(10.0), math.radians(20.0)
    return [
        Manoeuvre("surge steps", 80.0, surge_steps(F), "u"),
        Manoeuvre("zig-zag 10/10", 60.0, zigzag(F, N, ten), "r"),
        Manoeuvre("turning circle", 40.0, constant(F, N), "r"),
        Manoeuvre("zig-zag 20/20", 60.0, zigzag(0.7 * F, 1.5 * N, twenty), "r", "validation"),
    ]


# ---- the plant -------------------------------------------------------------------

@dataclass
class Plant:
    """A plant FMU, its variables' names (contract name -> the FMU's: `mapping`) and the
    parameters every manoeuvre starts with."""

    path: Path
    mapping: dict[str, str] = field(default_factory=dict)
    parameters: dict[str, object] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def name(self, contract_name: str) -> str:
        return self.mapping.get(contract_name, contract_name)


def open_plant(ref: str, mapping: Mapping[str, str] | None = None,
               overrides: Mapping[str, object] | None = None) -> Plant:
    """The plant at `ref` (a path or built-in name) checked for the inputs and outputs the
    manoeuvres use (through `mapping`: contract name = the FMU's name) and for the
    overrides' parameters; its disturbance off and its initial state at rest where it has
    the contract's parameters for them, then the overrides."""
    path = fmi.resolve_fmu(ref)
    md = fmi.model_description(path)
    mapping = dict(mapping or {})
    for key in mapping:
        if key not in INPUTS + OUTPUTS:
            raise ScenarioError(f"--mapping {key}=...: {key!r} is not a contract name identify uses; "
                                f"map one of {', '.join(INPUTS + OUTPUTS)}")
    plant = Plant(path, mapping)
    for name in INPUTS:
        fmi.lookup(md, plant.name(name), f"contract input {name}", "plant", ("input",))
    for name in OUTPUTS:
        fmi.lookup(md, plant.name(name), f"contract output {name}", "plant", ("output",))
    have = fmi.variables(md)
    at_rest = [n for n in DISTURBANCE + INITIAL_STATE if n in have and have[n].causality == "parameter"]
    plant.parameters.update(dict.fromkeys(at_rest, 0.0))
    for key, value in (overrides or {}).items():
        name = key.removeprefix("plant.")
        var = fmi.lookup(md, name, f"--set {key}", "plant", ("parameter",))
        plant.parameters[name] = fmi.of_type(fmi.value_kind(var), value, f"--set {key}")
    off = [n for n in DISTURBANCE if plant.parameters.get(n) == 0.0]
    live = [n for n in DISTURBANCE if plant.parameters.get(n, 0.0) != 0.0]
    if off:
        plant.notes.append(f"disturbance off: {', '.join(off)} = 0 (a bias would be fitted as damping)")
    if live:
        plant.notes.append(f"disturbance on by --set ({', '.join(live)}): it biases the fit")
    return plant


def known_values(plant: Plant) -> dict[str, float]:
    """The plant's own values of the controller's parameters, where it has parameters of the
    same names (Table 1's m11 .. d33, and tau_u_max, tau_r_max as symmetric limits)."""
    have = fmi.variables(fmi.model_description(plant.path))

    def value(name):
        if name in plant.parameters:
            return float(plant.parameters[name])
        start = have[name].start if name in have else None
        return float(start) if start is not None else None

    known = {n: value(n) for n in PARAMETERS if n in have}
    for axis, name in enumerate(PLANT_LIMITS):
        limit = value(name) if name in have else None
        if limit is not None:
            known[LIMIT_OF[axis, 1.0]], known[LIMIT_OF[axis, -1.0]] = limit, -limit
    return {k: v for k, v in known.items() if v is not None}


def run_manoeuvre(plant: Plant, m: Manoeuvre, step: float) -> Record:
    """Drive the plant through manoeuvre m from rest; IdentifyError if it fails, diverges or
    does not respond."""
    n = int(round(m.duration / step))
    instance = fmi.Instance(plant.path, "plant")
    nu, psi, tau = np.zeros((n + 1, 3)), np.zeros(n + 1), np.zeros((n, 2))
    outputs = [plant.name(o) for o in OUTPUTS]
    memory: dict = {}
    t = 0.0
    try:
        with instance.calls(0.0, f"the {m.name} manoeuvre's start"):
            instance.initialize(0.0, **plant.parameters)
        inputs = instance.batch([plant.name(i) for i in INPUTS])
        for k in range(n + 1):
            t = k * step
            with instance.calls(t):
                values = instance.get(*outputs)
            nu[k], psi[k] = values[:3], values[3]
            if not all(math.isfinite(x) and abs(x) < DIVERGENCE for x in values[:3]):
                raise IdentifyError(f"the plant diverged during the {m.name} manoeuvre: at t = {t:.4g} s "
                                    f"u, v, r = {values[:3]} (the limit is {DIVERGENCE:g} m/s, rad/s); check its "
                                    "parameters, or lower --force/--moment/--probe")
            if k == n:
                break
            tau[k] = m.law(t, psi[k], memory)
            with instance.calls(t):
                inputs.set(list(tau[k]))
                instance.do_step(t, step)
    except FMUError as exc:
        raise IdentifyError(f"the plant failed during the {m.name} manoeuvre at t = {t:.4g} s: {exc}") from None
    finally:
        instance.free()
    channel = CHANNELS.index(m.responds)
    if np.max(np.abs(nu[:, channel])) < RESPONSE_FLOOR:
        raise IdentifyError(f"the plant did not respond to the {m.name} manoeuvre: {plant.name(m.responds)} "
                            f"stayed within {RESPONSE_FLOOR:g} of 0 under |tau| up to {np.max(np.abs(tau)):g}: "
                            "check that its inputs are the contract's tau_u, tau_r (--mapping tau_u=THEIRS) "
                            "and raise --force/--moment")
    return Record(m, nu, psi, tau)


# ---- the model and the fit -------------------------------------------------------

def model_rates(u, v, r, tau_u, tau_r, p) -> tuple:
    """(u_dot, v_dot, r_dot) of eq. 1 (arrays that broadcast) for the parameters p =
    (m11 .. d33), six numbers or six arrays."""
    m11, m22, m33, d11, d22, d33 = p
    return ((tau_u + m22 * v * r - d11 * u) / m11,
            (-m11 * u * r - d22 * v) / m22,
            (tau_r + (m11 - m22) * u * v - d33 * r) / m33)


def simulate(nu0: np.ndarray, taus: np.ndarray, p, step: float) -> np.ndarray:
    """nu over len(taus) steps from nu0 (..., 3) with taus (steps, ..., 2) held per step (RK4,
    SUBSTEPS a step; p as for model_rates, broadcasting with nu0[..., 0]): (steps + 1, ..., 3).

    Written out rather than scipy's solve_ivp: the fit simulates every stretch for every
    parameter vector of the least-squares Jacobian at once, as numpy arrays; solve_ivp would
    integrate them one by one. tests/test_identify.py checks it against solve_ivp."""
    h = step / SUBSTEPS
    shape = np.broadcast_shapes(np.shape(nu0)[:-1], np.shape(p[0]))
    nu = [np.broadcast_to(nu0[..., i], shape) for i in range(3)]
    out = [np.stack(nu, axis=-1)]
    for tau_u, tau_r in zip(taus[..., 0], taus[..., 1]):
        for _ in range(SUBSTEPS):
            k1 = model_rates(*nu, tau_u, tau_r, p)
            k2 = model_rates(*(a + 0.5 * h * k for a, k in zip(nu, k1)), tau_u, tau_r, p)
            k3 = model_rates(*(a + 0.5 * h * k for a, k in zip(nu, k2)), tau_u, tau_r, p)
            k4 = model_rates(*(a + h * k for a, k in zip(nu, k3)), tau_u, tau_r, p)
            nu = [a + h / 6.0 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(nu, k1, k2, k3, k4)]
        out.append(np.stack(nu, axis=-1))
    return np.stack(out)


def _stretches(records: list[Record], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(nu0 (S, 3), taus (H, S, 2), measured (H + 1, S, 3)) of the fit's simulated stretches."""
    horizon, spacing = int(round(PREDICTION_HORIZON / step)), max(1, int(round(PREDICTION_SPACING / step)))
    starts = [(rec, k) for rec in records for k in range(0, len(rec.tau) - horizon + 1, spacing)]
    nu0 = np.array([rec.nu[k] for rec, k in starts])
    taus = np.stack([rec.tau[k:k + horizon] for rec, k in starts], axis=1)
    measured = np.stack([rec.nu[k:k + horizon + 1] for rec, k in starts], axis=1)
    return nu0, taus, measured


def equation_error_fit(records: list[Record], step: float) -> np.ndarray:
    """The six parameters by linear least squares on eq. 1 integrated over each step
    (trapezoid rule for the velocity terms); each equation's rows scaled by its command's
    RMS (the sway rows by the surge command's)."""
    rows, rhs = [], []
    for rec in records:
        nu, tau = rec.nu, rec.tau
        d = np.diff(nu, axis=0) / step
        mean = 0.5 * (nu[1:] + nu[:-1])
        u, v, r = mean.T
        uv = 0.5 * (nu[1:, 0] * nu[1:, 1] + nu[:-1, 0] * nu[:-1, 1])
        ur = 0.5 * (nu[1:, 0] * nu[1:, 2] + nu[:-1, 0] * nu[:-1, 2])
        vr = 0.5 * (nu[1:, 1] * nu[1:, 2] + nu[:-1, 1] * nu[:-1, 2])
        zero = np.zeros_like(u)
        #            m11        m22        m33    d11   d22   d33
        rows += [np.stack([d[:, 0], -vr, zero, u, zero, zero], 1),
                 np.stack([ur, d[:, 1], zero, zero, v, zero], 1),
                 np.stack([-uv, uv, d[:, 2], zero, zero, r], 1)]
        rhs += [tau[:, 0], zero, tau[:, 1]]
    scale_u = math.sqrt(np.mean(np.concatenate(rhs[0::3]) ** 2)) or 1.0
    scale_r = math.sqrt(np.mean(np.concatenate(rhs[2::3]) ** 2)) or 1.0
    scales = [scale_u, scale_u, scale_r] * len(records)
    A = np.concatenate([a / s for a, s in zip(rows, scales)])
    b = np.concatenate([y / s for y, s in zip(rhs, scales)])
    p = np.linalg.lstsq(A, b, rcond=None)[0]
    return np.maximum(p, 1e-3 * np.max(np.abs(p)))  # a start for the log-parameters of the fit


def prediction_fit(records: list[Record], step: float, start: np.ndarray) -> np.ndarray:
    """The six parameters by least squares on the simulated stretches (module docstring),
    from `start`. They are fitted as the logarithms of the time constants m_ii / d_ii and of
    the dampings d_ii (so all stay positive), each within FIT_RANGE of its start and the
    time constants no shorter than SHORTEST_TIME_CONSTANT steps: a faster mode is not
    resolved by the samples (nor by the controller, which predicts at them). The Jacobian
    is a forward difference, its seven parameter sets simulated in one batch."""
    nu0, taus, measured = _stretches(records, step)
    scale = np.sqrt(np.mean(measured ** 2, axis=(0, 1)))
    scale = np.where(scale > 0, scale, 1.0)

    def parameters(q: np.ndarray) -> np.ndarray:
        """m11 .. d33 (6, ...) of the fitted q = log(m_ii / d_ii), log(d_ii) (6, ...)."""
        return np.concatenate([np.exp(q[:3] + q[3:]), np.exp(q[3:])])

    def residuals(q: np.ndarray) -> np.ndarray:
        """(sets, residuals) for q (6, sets); a diverged prediction costs DIVERGENCE."""
        with np.errstate(over="ignore", invalid="ignore"):
            predicted = simulate(nu0, taus, parameters(q)[:, :, None], step)
            error = (predicted[1:] - measured[1:, None]) / scale
        error = np.clip(np.nan_to_num(error, nan=DIVERGENCE), -DIVERGENCE, DIVERGENCE)
        return np.moveaxis(error, 1, 0).reshape(q.shape[1], -1)

    delta = 1e-7

    def jacobian(q: np.ndarray) -> np.ndarray:
        sets = residuals(np.column_stack([q, q[:, None] + delta * np.eye(len(q))]))
        return ((sets[1:] - sets[0]) / delta).T

    shortest = np.log(SHORTEST_TIME_CONSTANT * step)
    q0 = np.log(np.concatenate([start[:3] / start[3:], start[3:]]))
    q0[:3] = np.maximum(q0[:3], shortest)
    low, high = q0 - FIT_RANGE, q0 + FIT_RANGE
    low[:3] = np.maximum(low[:3], shortest)
    result = least_squares(lambda q: residuals(q[:, None])[0], q0, jac=jacobian, bounds=(low, high),
                           xtol=1e-10, ftol=1e-10)
    return parameters(result.x)


def nrmse(record: Record, p: np.ndarray, step: float) -> dict[str, float]:
    """{channel: RMS(error) / RMS(channel)} of a free run of the model over the record's
    commands (inf where the model diverges, nan for a channel that stays 0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        predicted = simulate(record.nu[0], record.tau, p, step)
        out = {}
        for i, name in enumerate(CHANNELS):
            size = math.sqrt(np.mean(record.nu[:, i] ** 2))
            error = math.sqrt(np.mean((predicted[:, i] - record.nu[:, i]) ** 2))
            out[name] = (error if math.isfinite(error) else math.inf) / size if size > 0 else math.nan
    return out


def push_record(plant: Plant, axis: int, command: float, step: float) -> Record:
    """The record of a push from rest: SATURATION_WINDOW s of `command` on the surge (axis 0)
    or the yaw axis (1), nothing on the other."""
    channel, what = (("u", "surge force"), ("r", "yaw moment"))[axis]
    tau = (command, 0.0) if axis == 0 else (0.0, command)
    return run_manoeuvre(plant, Manoeuvre(f"push ({what} {command:g})", SATURATION_WINDOW, constant(*tau),
                                          channel, "push"), step)


def push(plant: Plant, axis: int, command: float, step: float) -> float:
    """How far a push from rest moves the plant in its direction: the surge speed (axis 0) or
    the yaw rate (axis 1) at its end, times the command's sign."""
    return math.copysign(1.0, command) * float(push_record(plant, axis, command, step).nu[-1, 2 * axis])


def sway_yaw_coupling(plant: Plant, moment: float, step: float) -> float:
    """max |v| / max |r| (m) of a yaw push from rest: 0 for eq. 1, whose sway only m11 u r
    drives; a vessel with off-diagonal sway-yaw inertia or damping sways."""
    record = push_record(plant, 1, moment, step)
    return float(np.max(np.abs(record.nu[:, 1])) / np.max(np.abs(record.nu[:, 2])))


def check_unsaturated(plant: Plant, records: list[Record], step: float) -> dict[tuple[int, float], float]:
    """IdentifyError naming the manoeuvres if the plant saturates at the largest command they
    give on an axis (each sign): from rest, a command INCREMENT larger must move the plant
    more (by more than half the increment: a vessel's response to a short push grows with
    it until an actuator saturates). Returns {(axis, sign): that largest command}."""
    amplitudes = {}
    for axis, (what, option) in enumerate((("surge force", "--force"), ("yaw moment", "--moment"))):
        for sign in (1.0, -1.0):
            peaks = {rec.manoeuvre.name: float(np.max(sign * rec.tau[:, axis])) for rec in records}
            command = max(peaks.values())
            if command <= 0:
                continue
            moved = [push(plant, axis, sign * c, step) for c in (command, (1.0 + INCREMENT) * command)]
            if moved[1] < (1.0 + 0.5 * INCREMENT) * moved[0]:
                names = ", ".join(n for n, peak in peaks.items() if peak >= command * (1.0 - 1e-9))
                raise IdentifyError(
                    f"the plant saturates during the {names} manoeuvre: at its {what} of {sign * command:g}, "
                    f"{100 * INCREMENT:g} % more moves it {moved[1] / moved[0]:.3f} times as far in "
                    f"{SATURATION_WINDOW:g} s (not {1 + INCREMENT:g}): lower {option}")
            amplitudes[axis, sign] = command
    return amplitudes


def observed_limits(plant: Plant, amplitudes: Mapping[tuple[int, float], float], probe: float,
                    step: float) -> dict[str, float]:
    """The limits of LIMITS the plant shows below the probe's command: on each axis and sign,
    the smallest command whose push moves the plant as far as a push of `probe` does (above
    a limit a larger command changes nothing: PLATEAU), by bisection from the manoeuvres'
    unsaturated amplitude (0 for a sign they do not command) to LIMIT_TOLERANCE. No model is
    involved: the limit is the plant's, whatever its damping or thruster lag. A limit is
    observed where 1/(1 + INCREMENT) of the probe moves the plant as far as the probe."""
    limits = {}
    for axis, sign in ((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)):
        low = amplitudes.get((axis, sign), 0.0)
        far = push(plant, axis, sign * probe, step)
        high = probe / (1.0 + INCREMENT)
        if push(plant, axis, sign * high, step) < far * (1.0 - PLATEAU) or high <= low:
            continue
        while high - low > LIMIT_TOLERANCE * high:
            middle = 0.5 * (low + high)
            if push(plant, axis, sign * middle, step) < far * (1.0 - PLATEAU):
                low = middle
            else:
                high = middle
        limits[LIMIT_OF[axis, sign]] = sign * 0.5 * (low + high)
    return limits


@dataclass
class Identified:
    """The fitted model (PARAMETERS), the observed limits (of LIMITS), the validation's NRMSE
    per channel, the plant's own values where known, the records and the notes."""

    parameters: dict[str, float]
    limits: dict[str, float]
    validation: str
    nrmse: dict[str, float]
    known: dict[str, float]
    records: list[Record]
    notes: list[str]

    @property
    def controller(self) -> dict[str, float]:
        """The controller's parameters, {name: value} (without the `controller.` prefix)."""
        return {**self.parameters, **self.limits}


def identify(plant: Plant, settings: Settings = Settings()) -> Identified:
    """Run the manoeuvres on the plant, fit the model, observe the limits, validate."""
    for name in ("force", "moment", "probe", "step"):
        checks.positive(getattr(settings, name), f"--{name}", "a positive number")
    records = [run_manoeuvre(plant, m, settings.step) for m in manoeuvres(settings)]
    amplitudes = check_unsaturated(plant, records, settings.step)
    fit = [r for r in records if r.manoeuvre.role == "fit"]
    p = prediction_fit(fit, settings.step, equation_error_fit(fit, settings.step))
    limits = observed_limits(plant, amplitudes, settings.probe, settings.step)
    validation = next(r for r in records if r.manoeuvre.role == "validation")
    fits = nrmse(validation, p, settings.step)
    notes = [*plant.notes, *fit_notes(plant, settings, validation.manoeuvre.name, fits, limits)]
    return Identified(dict(zip(PARAMETERS, map(float, p))), limits, validation.manoeuvre.name,
                      fits, known_values(plant), records, notes)


def fit_notes(plant: Plant, settings: Settings, validation: str, fits: Mapping[str, float],
              limits: Mapping[str, float]) -> list[str]:
    """What the user should know of the fit: a poor validation, sway/yaw coupling the model
    lacks (a yaw push from rest), limits not observed."""
    notes = []
    if any(e > POOR_FIT for e in fits.values() if not math.isnan(e)):
        notes.append(f"the fitted model misses the {validation} manoeuvre by more than {100 * POOR_FIT:g} % NRMSE: "
                     "the plant is not eq. 1 there; compare runs with this model and the controller's own before "
                     "using it, or use manoeuvres nearer the mission (--force, --moment)")
    lever = sway_yaw_coupling(plant, settings.moment, settings.step)
    if lever > COUPLING_FLOOR:
        notes.append(f"sway/yaw coupling present: a yaw push from rest sways the plant by {lever:.3g} m/s per rad/s "
                     "of yaw rate, which eq. 1 cannot (its sway is driven by m11 u r only): the fit is the "
                     "diagonal model nearest to the responses, the validation says how near")
    unseen = [f"{n} (probe {settings.probe:g})" for n in LIMITS if n not in limits]
    if unseen:
        notes.append(f"no limit observed for {', '.join(unseen)}: not written (the controller keeps its own)")
    return notes


# ---- reporting -------------------------------------------------------------------

def report(result: Identified) -> str:
    """The manoeuvres' ranges, the fitted values against the plant's own where known, and
    the validation's fit."""
    lines = []
    for rec in result.records:
        if rec.manoeuvre.role != "push":
            peak = np.max(np.abs(rec.nu), axis=0)
            lines.append(f"{rec.manoeuvre.name + ' (' + rec.manoeuvre.role + ')':28s} max |u| {peak[0]:.3g} m/s, "
                         f"|v| {peak[1]:.3g} m/s, |r| {peak[2]:.3g} rad/s")
    lines.append(f"{'parameter':10s} {'fitted':>12s} {'plant':>12s} {'error':>8s}")
    for name, value in result.controller.items():
        own = result.known.get(name)
        error = f"{100 * (value - own) / abs(own):+7.2f}%" if own else ""
        unit = UNITS[name]
        lines.append(f"{name:10s} {value:12.5g} {'' if own is None else f'{own:12.5g}':>12s} {error:>8s}  {unit}")
    fits = ", ".join(f"{c} {100 * e:.2f}%" for c, e in result.nrmse.items())
    lines.append(f"validation ({result.validation}, not used for the fit): NRMSE {fits}")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def set_arguments(result: Identified) -> str:
    """The --set arguments that give the controller the identified model."""
    return " ".join(f"--set controller.{k}={v:.6g}" for k, v in result.controller.items())


def variant_toml(result: Identified, source: str) -> str:
    """The TOML of a variant table [variants.identified] (paste it into a scenario)."""
    fits = ", ".join(f"{c} {100 * e:.2f} %" for c, e in result.nrmse.items())
    lines = [f"# the controller's model of {source}, identified by `usv-cosim identify` (docs/identify.md);",
             f"# validation on the {result.validation} manoeuvre (not fitted): NRMSE {fits}",
             "[variants.identified]", 'controller.method = "proposed"']
    lines += [f"controller.{k} = {v:.6g}" for k, v in result.controller.items()]
    return "\n".join(lines) + "\n"
