"""USVController: `TrackingController` (controller/tracking.py) as an FMI 2.0 CS slave.

This module runs only inside the built FMU, where the controller library is the
subpackage `.controller` of this package (fmus/build.py copies it there under a
name carrying the FMU's source hash); it never imports the source tree.

Parameters: the contract's (method, trajectory_*, sample_time) and every field of
`ControllerConfig`, with the library's defaults: scalars keep the field name, the
VesselParams give m11 .. d33, and per-axis tuples give one parameter an entry, named
`<field>_<axis>` with axes x y psi u v r (6 entries), u v r (3) or u r (2, i.e. tau_u,
tau_r). Descriptions and units are the fields' metadata. A tuning value left at its default
does not override the `method` preset. The choices (method, trajectory_kind, reference_model,
disturbance_model) are FMI Enumerations with the items of CHOICES, each with a String companion
`<choice>_name` for hosts that apply Strings but no Enumerations (libcosim, ecos); `_item` says
which decides.

Sampling: the controller samples at t0 + k sample_time (t0 = the first doStep, at the
start time) and holds its command between samples when the communication step is
shorter; a communication step longer than sample_time is refused (the controller would
skip samples), and so is a measured value no vessel can have (|value| > 1e9, SI units).
The TrackingController starts from the measured state at the first doStep. What FMI
forbids and how a refusal is answered: fmus/_fmi.py.
"""
from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
from pythonfmu import Fmi2Causality
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from ._fmi import FAILED, FmuBase, Refusal, check_like, item_list
from .controller import trajectory as trajectories
from .controller.sway_reference import REFERENCE_MODELS
from .controller.tracking import DISTURBANCE_MODELS, PRESETS, ControllerConfig, TrackingController, preset
from .controller.vessel import VesselParams

MEASURED = ("x", "y", "psi", "u", "v", "r")
MEASURED_UNITS = {"x": "m", "y": "m", "psi": "rad", "u": "m/s", "v": "m/s", "r": "rad/s"}
AXES = {6: MEASURED, 3: ("u", "v", "r"), 2: ("u", "r")}
TRAJECTORY_KINDS = ("line", "sine", "waypoints")
# trajectory_file's start value: the name an exported archive gives the waypoint file it packs into
# the FMU's resources (so an engine that drops String values still finds it)
WAYPOINT_FILE = "waypoints.csv"
# The choices, FMI Enumerations: {parameter: (its type's name, {item name: value})}, the one table
# of the names and values (the native controller's C enums are generated from it). A value is
# the item's position + 1 in the library's tuple: new items go at the end, so that a value
# names the same item in every build.
CHOICES = {name: (type_name, {item: i + 1 for i, item in enumerate(items)}) for name, type_name, items in (
    ("method", "Method", tuple(PRESETS)),
    ("trajectory_kind", "TrajectoryKind", TRAJECTORY_KINDS),
    ("reference_model", "ReferenceModel", REFERENCE_MODELS),
    ("disturbance_model", "DisturbanceModel", DISTURBANCE_MODELS))}
QP_INACCURATE = 2  # OSQP "solved inaccurate": the library uses the solution
TIME_EPS = 1e-9  # relative tolerance on sample instants (communication points carry round-off)
# |measured value| (m, rad, m/s, rad/s) beyond which an input cannot be a vessel's: UTM coordinates
# stay below 1e7 m, and at 1e9 the products of eq. 1 and the QP's weighted errors stay finite.
MEASUREMENT_LIMIT = 1e9


def tuning_parameters() -> list[tuple[str, str, int | None, object, str, str | None]]:
    """(FMU name, config field, tuple index or None, default, description, unit) of every tuning value.

    Description and unit come from the metadata of the ControllerConfig (and VesselParams) fields;
    a field without a description fails the build.
    """
    defaults = ControllerConfig()
    out = []
    for f in dataclasses.fields(ControllerConfig):
        value = getattr(defaults, f.name)
        if isinstance(value, VesselParams):
            for vf in dataclasses.fields(VesselParams):
                out.append((vf.name, f.name, None, getattr(value, vf.name),
                            f"controller model: {vf.metadata['description']} {vf.name} (Table 1)",
                            vf.metadata["unit"]))
            continue
        if not f.metadata.get("description"):
            raise KeyError(f"ControllerConfig.{f.name} has no description: give the field "
                           "metadata=declare(description, unit, ...) in controller/tracking.py")
        text, unit = f.metadata["description"], f.metadata["unit"]
        if isinstance(value, tuple):
            units = unit if isinstance(unit, tuple) else (unit,) * len(value)
            for i, axis in enumerate(AXES[len(value)]):
                out.append((f"{f.name}_{axis}", f.name, i, value[i], f"{text}, {axis} entry", units[i]))
        else:
            out.append((f.name, f.name, None, value, text, unit))
    return out


class USVController(FmuBase):
    """Quasi-infinite-horizon MPC tracking controller (Wang et al. 2022); see the module docstring."""

    author = "usv-cosim"
    description = "USV trajectory-tracking controller: flatness, transition process, NDO, quasi-infinite-horizon MPC"
    arrays_in_state = True
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.1)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        IN, OUT = Fmi2Causality.input, Fmi2Causality.output
        for name in MEASURED:
            self._real(name, 0.0, IN, f"measured {name} (plant output {name})", MEASURED_UNITS[name])
        self._real("tau_u", 0.0, OUT, "surge force command, held until the next sample", "N")
        self._real("tau_r", 0.0, OUT, "yaw moment command, held until the next sample", "N.m")
        for name in MEASURED:
            self._real(f"{name}_ref", 0.0, OUT, f"reference {name} tracked at this sample (after the "
                       "transition process)", MEASURED_UNITS[name])
        for axis, unit in (("u", "N"), ("v", "N"), ("r", "N.m")):
            self._real(f"tau_d{axis}_hat", 0.0, OUT, f"observer estimate of the {axis} disturbance", unit)
        self._integer("solver_status", 0, OUT, "QP status of the last sample: 0 solved, 2 solved inaccurate "
                      "(solution used), any other value the OSQP failure status (fallback increment applied)")
        self._real("solve_time", 0.0, OUT, "wall time of the last QP solve", "s")
        self._real("wave_frequency_hat", 0.0, OUT, "wave frequency of the disturbance model after the last "
                   "sample (disturbance_model = wave; 0 otherwise)", "rad/s")
        for part, what in (("sway", "the sway-consistent reference"), ("wave", "the wave disturbance model")):
            self._real(f"{part}_weight", 0.0, OUT, f"share of {what} after its consistency monitor (1: its model, "
                       "0: the paper's method; 0 when not configured; controller/monitor.py)")
            self._real(f"{part}_ratio", 0.0, OUT, f"consistency monitor of {what}: its prediction residual over the "
                       "paper's method's, low-passed (above 0.9, 1 for the wave model, it turns off, below 0.4 on again; 0 "
                       "before it starts)")

        P = Fmi2Causality.parameter
        self._choice_starts = {}  # {choice: its Enumeration's start value}
        self._choice("method", "proposed", "proposed | method_I (no observer compensation) | method_II "
                     "(no transition process) | method_III (no terminal cost) | best (beyond the paper: "
                     "sway-consistent reference and wave disturbance model)")
        self._choice("trajectory_kind", "line", "line: x_R = speed t, y_R = slope x_R + offset; sine: x_R = "
                     "speed t, y_R = amplitude sin(wavenumber x_R) + offset; waypoints: trajectory_file")
        self._real("trajectory_speed", 0.6, P, "reference speed along x (line, sine)", "m/s")
        self._real("trajectory_slope", 0.3, P, "slope of the line", None)
        self._real("trajectory_offset", 4.0, P, "y offset (line, sine)", "m")
        self._real("trajectory_amplitude", 10.0, P, "sine amplitude", "m")
        self._real("trajectory_wavenumber", 0.1, P, "sine wavenumber", "rad/m")
        self._string("trajectory_file", WAYPOINT_FILE, "CSV with header t,x,y (s, m, m), one waypoint a row, >= 6 "
                     "rows (trajectory_kind = waypoints): an absolute path, or relative to the FMU's resources "
                     "folder, else to the host's working directory")
        self._tuning = tuning_parameters()
        for name, _, _, value, text, unit in self._tuning:
            if name in CHOICES:
                self._choice(name, value, text)
            elif isinstance(value, bool):
                self._boolean(name, value, text)
            elif isinstance(value, int):
                self._integer(name, value, P, text)
            elif isinstance(value, str):
                self._string(name, value, text)
            else:
                self._real(name, value, P, text, unit)
        self._config = None
        self._trajectory = None
        self._controller = None
        self._init_args = None  # (initial state (6,), t0) the controller was created with
        self._started = False  # True after the first doStep
        self._t0 = None  # time of the first sample
        self._next_sample = 0  # index of the next sample

    def _choice(self, name: str, value: str, description: str) -> None:
        """Register the Enumeration parameter `name` of CHOICES, starting at the item `value`, and
        its String companion `<name>_name` (libcosim and ecos apply no Enumeration: docs/ssp.md)."""
        type_name, items = CHOICES[name]
        self._enumeration(name, type_name, items, value, description)
        self._string(f"{name}_name", "", f"{name} by its item's name, for hosts that apply Strings but no "
                     f"Enumerations: '' (not given) or an item of {type_name}; with {name} at its start value it "
                     f"decides, else it must name the item {name} has")
        self._choice_starts[name] = items[value]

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

    # -- FMI hooks (fmus/_fmi.py) ---------------------------------------------------
    def _on_exit_initialisation(self):
        # A controller is built now so that every invalid tuning value (including a kappa
        # outside eq. 21's window) fails here; the first doStep rebuilds it if the measured
        # state or the time then differ from the inputs seen now.
        measured = np.array([getattr(self, name) for name in MEASURED])
        self._config = self._make_config()
        self._trajectory = self._make_trajectory()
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
        method = self._item("method")
        defaults = ControllerConfig()
        values = {}
        for name, field, index, default, _, _ in self._tuning:
            values.setdefault(field, []).append((index, self._item(name) if name in CHOICES else getattr(self, name)))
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
        return preset(method, **overrides)

    def _make_trajectory(self):
        kind = self._item("trajectory_kind")
        for name in ("trajectory_speed", "trajectory_slope", "trajectory_offset", "trajectory_amplitude",
                     "trajectory_wavenumber"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} = {getattr(self, name)} is not finite")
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
