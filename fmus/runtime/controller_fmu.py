"""USVController: `TrackingController` (controller/tracking.py) as an FMI 2.0 CS slave.

This module runs only inside the built FMU, where the controller library is the
subpackage `.controller` of this package and the declaration its `.models.usv_controller`
(fmus/build/python.py copies both there under a name carrying the FMU's source hash); it never
imports the source tree.

Variables: those of the declaration (fmus/models/usv_controller.py), registered in its order:
the contract's inputs, outputs and FMU-level parameters (method, trajectory_*), and every field
of `ControllerConfig` with the library's defaults. A tuning value left at its default does not
override the `method` preset. The choices (method, trajectory_kind, reference_model,
disturbance_model) are FMI Enumerations with the items of CHOICES, each with a String companion
`<choice>_name` for hosts that apply Strings but no Enumerations (libcosim, ecos); `_item` says
which decides.

Sampling: the controller samples at t0 + k sample_time (t0 = the first doStep, at the
start time) and holds its command between samples when the communication step is
shorter; a communication step longer than sample_time is refused (the controller would
skip samples), and so is a measured value no vessel can have (|value| > 1e9, SI units).
The TrackingController starts from the measured state at the first doStep. What FMI
forbids and how a refusal is answered: fmus/runtime/guard.py.
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from . import controller as library
from .guard import FAILED, FmuBase, Refusal, check_like, item_list
from .controller import limits
from .controller import trajectory as trajectories
from .controller.tracking import ControllerConfig, TrackingController, preset
from .controller.vessel import VesselParams
from ..models import usv_controller as declaration
from ..models.usv_controller import MEASURED, MEASURED_UNITS, MEASUREMENT_LIMIT, QP_INACCURATE, TIME_EPS

VARIABLES = declaration.variables(library)
_MAX_BYTES = {v.name: v.max_bytes for v in VARIABLES if v.type == "String"}
CHOICES = declaration.choices(library)


class USVController(FmuBase):
    """Quasi-infinite-horizon MPC tracking controller (Wang et al. 2022); see the module docstring."""

    author = "usv-cosim"
    description = declaration.DESCRIPTION
    arrays_in_state = True
    default_experiment = DefaultExperiment(**declaration.DEFAULT_EXPERIMENT)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for v in VARIABLES:
            causality = Fmi2Causality[v.causality]
            if v.type == "Real":
                self._real(v.name, v.start or 0.0, causality, v.description, v.unit)
            elif v.type == "Integer":
                self._integer(v.name, v.start or 0, causality, v.description)
            elif v.type == "Boolean":
                self._boolean(v.name, v.start, v.description)
            elif v.type == "String":
                self._string(v.name, v.start, v.description)
            else:
                self._enumeration(v.name, v.declared_type, v.items, v.start, v.description)
        # {choice: its Enumeration's start value}
        self._choice_starts = {v.name: v.items[v.start] for v in VARIABLES if v.type == "Enumeration"}
        self._config = None
        self._trajectory = None
        self._controller = None
        self._init_args = None  # (initial state (6,), t0) the controller was created with
        self._started = False  # True after the first doStep
        self._t0 = None  # time of the first sample
        self._next_sample = 0  # index of the next sample

    def _item(self, name: str) -> str:
        """The item of the choice `name`: its Enumeration's, or its String companion's when that is
        given and the Enumeration is at its start value. ValueError listing the items for a value
        that is none, and naming both when both are given and disagree."""
        type_name, items = CHOICES[name]
        value, text = getattr(self, name), getattr(self, f"{name}_name")
        names = {number: item for item, number in items.items()}
        if value not in names:
            raise ValueError(f"{name} = {value} is not an item of {type_name}; use one of {item_list(items)}")
        if not text:
            return names[value]
        if text not in items:
            raise ValueError(f"{name}_name = {text!r} is not an item of {type_name}; use one of "
                             f"{', '.join(items)} (or '' to leave the choice to {name})")
        if value != self._choice_starts[name] and items[text] != value:
            raise ValueError(f"{name} = {value} ({names[value]}) and {name}_name = {text!r} disagree: give one of "
                             "them, or both the same item")
        return text

    # -- FMI hooks (fmus/runtime/guard.py) ------------------------------------------
    def _check_set(self, name: str, value) -> str | None:
        # as the native FMU: a Real parameter that is not finite, or a String longer than the
        # declaration's bytes, is refused when it is set
        if isinstance(value, float) and not math.isfinite(value):
            return "not finite; give a finite number"
        if isinstance(value, str) and len(value.encode()) > _MAX_BYTES[name]:
            return f"the value has {len(value.encode())} bytes, more than the {_MAX_BYTES[name]} this variable holds"
        return None

    def _on_exit_initialisation(self):
        # A controller is built now so that every invalid tuning value (including a kappa
        # outside eq. 21's window) fails here; the first doStep rebuilds it if the measured
        # state or the time then differ from the inputs seen now.
        measured = np.array([getattr(self, name) for name in MEASURED])
        self._config, self._trajectory = self._make_config(), self._make_trajectory()
        self._create(np.where(np.isfinite(measured) & (np.abs(measured) <= MEASUREMENT_LIMIT), measured, 0.0),
                     self.time)

    def _on_step(self, t: float, h: float) -> None:
        ts = self._config.sample_time
        if h > ts * (1 + TIME_EPS):
            raise Refusal(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s refused: communication step {h:.6g} s "
                          f"is longer than sample_time = {ts:.6g} s; set sample_time >= the communication step")
        measured = np.array([getattr(self, name) for name in MEASURED])
        if np.abs(measured).max() > MEASUREMENT_LIMIT:
            name, value = next((n, v) for n, v in zip(MEASURED, measured) if abs(v) > MEASUREMENT_LIMIT)
            raise Refusal(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s refused: input {name} = {value:g} "
                          f"{MEASURED_UNITS[name]} is beyond |{name}| <= {MEASUREMENT_LIMIT:g}, which no vessel "
                          "reaches (and beyond which eq. 1's products overflow); check the connected output")
        if not self._started:
            if not (self._init_args[1] == t and np.array_equal(self._init_args[0], measured)):
                self._create(measured, t)
            self._started = True
        if t >= self._t0 + (self._next_sample - TIME_EPS) * ts:
            self._sample(t, measured)
            self._next_sample = int(math.floor((t - self._t0) / ts + TIME_EPS)) + 1

    # -- set-up ---------------------------------------------------------------------
    def _make_config(self) -> ControllerConfig:
        """The configuration the parameters give. The checks run in the native controller's order:
        the choices, the FMU-level parameters' limits, then ControllerConfig's (VesselParams first)."""
        items = {name: self._item(name) for name in CHOICES}
        for v in VARIABLES:
            if v.causality == "parameter" and v.field is None and v.limits is not None:
                value = getattr(self, v.name)
                if not limits.within(value, v.limits, False):
                    raise ValueError(limits.refusal(v.name, repr(float(value)), v.limits, False))
        defaults = ControllerConfig()
        values = {}
        for v in VARIABLES:
            if v.field is not None:
                values.setdefault(v.field, []).append((v.index, items.get(v.name, getattr(self, v.name))))
        overrides = {}
        for field, entries in values.items():
            if field == "params":
                value = VesselParams(**{f.name: getattr(self, f.name) for f in dataclasses.fields(VesselParams)})
            elif entries[0][0] is None:
                value = entries[0][1]
            else:
                value = tuple(v for _, v in sorted(entries))
            if value != getattr(defaults, field):
                overrides[field] = value
        return preset(items["method"], **overrides)

    def _make_trajectory(self):
        kind = self._item("trajectory_kind")
        if kind == "line":
            return trajectories.line(self.trajectory_speed, self.trajectory_slope, self.trajectory_offset)
        if kind == "sine":
            return trajectories.sine(self.trajectory_speed, self.trajectory_amplitude,
                                     self.trajectory_wavenumber, self.trajectory_offset)
        path = self._waypoint_file()
        try:
            return trajectories.waypoints_from_csv(path)
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"trajectory_file = {self.trajectory_file!r} ({path}) cannot be read as a CSV of t,x,y "
                             f"rows ({exc})") from None

    def _waypoint_file(self) -> str:
        """The file trajectory_file names: an absolute path as it is; a relative one in the FMU's
        resources folder (where an exported archive puts it), else in the working directory.
        ValueError naming where it looked."""
        name = self.trajectory_file
        if not name:
            raise ValueError("trajectory_kind = 'waypoints' needs trajectory_file (a CSV of t,x,y rows)")
        places = [name] if os.path.isabs(name) else \
            [os.path.join(folder, name) for folder in (self.resources, os.getcwd()) if folder]
        for path in places:
            if os.path.isfile(path):
                return path
            if os.path.exists(path):
                raise ValueError(f"trajectory_file = {name!r} ({path}) is not a file (a folder?); give a CSV of t,x,y rows")
        raise ValueError(f"trajectory_file = {name!r} does not exist: looked for {' and '.join(places)}")

    # -- stepping -------------------------------------------------------------------
    def _create(self, measured: np.ndarray, t0: float) -> None:
        self._controller = TrackingController(self._trajectory, self._config, measured, t0)
        self._init_args = (measured.copy(), t0)
        self._t0, self._next_sample = t0, 0

    def _sample(self, t: float, measured: np.ndarray) -> None:
        out = self._controller.step(t, measured)
        values = np.concatenate([out.tau, out.reference, out.disturbance_estimate])
        if not np.isfinite(values).all():  # the outputs keep their last values; the state is lost
            self._failure = (f"the sample at t = {t:.6g} s gave non-finite outputs (tau = {out.tau.tolist()}) from "
                             f"the measured state {measured.tolist()}; restore an earlier FMU state or "
                             "instantiate anew")
            self._enter(FAILED)
            raise Refusal(f"{self.instance_name}: fmi2DoStep at t = {t:.6g} s refused: {self._failure}")
        self.tau_u, self.tau_r = out.tau.tolist()
        self.x_ref, self.y_ref, self.psi_ref, self.u_ref, self.v_ref, self.r_ref = out.reference.tolist()
        self.tau_du_hat, self.tau_dv_hat, self.tau_dr_hat = out.disturbance_estimate.tolist()
        self.solver_status = int(out.qp_status)
        self.solve_time = float(out.solve_time)
        self.wave_frequency_hat = float(out.wave_frequency)
        self.sway_weight, self.wave_weight = float(out.sway_weight), float(out.wave_weight)
        self.sway_ratio, self.wave_ratio = float(out.sway_ratio), float(out.wave_ratio)
        if out.qp_status != 0:
            used = "used the inaccurate solution" if out.qp_status == QP_INACCURATE else "applied the fallback increment"
            self.log(f"{self.instance_name}: QP at t = {t:.6g} s: {out.qp_status_text} (OSQP status "
                     f"{out.qp_status}); {used}", Fmi2Status.warning)

    # -- FMU state ------------------------------------------------------------------
    def _snapshot(self) -> dict:
        controller = None if self._controller is None else self._controller.get_state()
        return {**super()._snapshot(), "controller": controller, "init_args": self._init_args,
                "started": self._started, "t0": self._t0, "next_sample": self._next_sample}

    def _check_snapshot(self, snapshot) -> None:
        # the controller's own state depends on the parameters restored with it: `_restore` checks it
        if not isinstance(snapshot, dict) or not isinstance(snapshot.get("controller", {}), (dict, type(None))):
            raise ValueError("state.controller must be a dict or None")
        super()._check_snapshot({**snapshot, "controller": None})

    def _restore(self, snapshot: dict) -> None:
        before = (self._parameter_values(), self._init_args)
        super()._restore(snapshot)
        if snapshot["controller"] is None:  # saved before initialisation
            self._controller = self._init_args = None
        else:
            measured, t0 = snapshot["init_args"]
            same = (self._controller is not None and before[0] == self._parameter_values()
                    and before[1] is not None and before[1][1] == t0 and np.array_equal(before[1][0], measured))
            if not same:  # e.g. a state deserialised into an instance initialised differently
                self._config, self._trajectory = self._make_config(), self._make_trajectory()
                self._create(measured, t0)
            check_like(snapshot["controller"], self._controller.get_state(), "state.controller")
            self._controller.set_state(snapshot["controller"])
        self._started, self._t0, self._next_sample = snapshot["started"], snapshot["t0"], snapshot["next_sample"]
