"""The USVController's declaration: every variable of the controller FMUs, its choices, presets
and the constants both languages use.

From it come the Python FMU's registration (fmus/runtime/controller_fmu.py loops over `variables`),
the native FMU's model description and its generated C (fmus/build/controller_table.py: the
parameter struct, the variable table, the enums, the constants and the validator of ranges
and enums), and the docs' parameter table (`python -m fmus.build.parameter_tables`).

The tuning parameters are the fields of the library's ControllerConfig and VesselParams, with
their metadata (description, unit, limits: controller/limits.py), nothing re-typed here: a
scalar keeps the field's name, a per-axis tuple gives one parameter an entry, named
`<field>_<axis>` (the axes of `tracking.AXES`). Each choice (an Enumeration, `choices()`) has a
String companion `<choice>_name` right after it.

The module is imported both from the source tree (`fmus.models.usv_controller`) and inside the
built Python FMU (`<package>.models.usv_controller`, fmus/build/python.py packs it), where the
library is the FMU's subpackage `.controller`, not the source tree's `controller`. So it
imports no library module: the functions take the library's package (`controller`, or the
FMU's copy) as their argument `library`.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from types import ModuleType

NAME = "USVController"
DESCRIPTION = "USV trajectory-tracking controller: flatness, transition process, NDO, quasi-infinite-horizon MPC"
DEFAULT_EXPERIMENT = {"start_time": 0.0, "stop_time": 100.0, "step_size": 0.1}

MEASURED = ("x", "y", "psi", "u", "v", "r")
MEASURED_UNITS = {"x": "m", "y": "m", "psi": "rad", "u": "m/s", "v": "m/s", "r": "rad/s"}
TRAJECTORY_KINDS = ("line", "sine", "waypoints")
# trajectory_file's start value: the name an exported archive gives the waypoint file it packs into
# the FMU's resources (so an engine that drops String values still finds it)
WAYPOINT_FILE = "waypoints.csv"
# bytes a String parameter holds (the native FMU's instance holds them; both FMUs refuse a longer value
# when it is set): a path may be long, a choice's companion names an item
STRING_BYTES, LONG_STRING_BYTES = 255, {"trajectory_file": 4095}
QP_INACCURATE = 2  # OSQP "solved inaccurate": the library uses the solution
TIME_EPS = 1e-9  # relative tolerance on sample instants (communication points carry round-off)
# |measured value| (m, rad, m/s, rad/s) beyond which an input cannot be a vessel's: UTM coordinates
# stay below 1e7 m, and at 1e9 the products of eq. 1 and the QP's weighted errors stay finite.
MEASUREMENT_LIMIT = 1e9

# Constants of the FMUs the C controller uses, as #defines of usvc_parameters.h: {C name: value}.
FMU_CONSTANTS = {"USVC_MEASUREMENT_LIMIT": MEASUREMENT_LIMIT, "USVC_TIME_EPS": TIME_EPS,
                 "USVC_QP_INACCURATE": QP_INACCURATE}
# Constants of the controller library the C controller uses: {C name: (module of the library, name)}.
LIBRARY_CONSTANTS = {
    "USVC_WAVE_START_TIME_CONSTANTS": ("wave_observer", "START_TIME_CONSTANTS"),
    "USVC_WAVE_LOCK_TIME_CONSTANTS": ("wave_observer", "LOCK_TIME_CONSTANTS"),
    "USVC_HOLD_SPEED": ("flatness", "HOLD_SPEED"),
    "USVC_BETA_MAX": ("sway_reference", "BETA_MAX"),
    "USVC_ESTIMATE_RATE_SCALE": ("sway_reference", "ESTIMATE_RATE_SCALE"),
    "USVC_RATE_MEMORY": ("sway_reference", "RATE_MEMORY"),
    "USVC_RATE_SMOOTHING": ("sway_reference", "RATE_SMOOTHING"),
    "USVC_TREND_RATE_SCALE": ("predictor", "TREND_RATE_SCALE"),
    "USVC_TREND_MEMORY": ("predictor", "TREND_MEMORY"),
    "USVC_MONITOR_MEMORY": ("monitor", "MEMORY"),
    "USVC_MONITOR_OFF_RATIO": ("monitor", "OFF_RATIO"),
    "USVC_WAVE_MONITOR_OFF_RATIO": ("monitor", "WAVE_OFF_RATIO"),
    "USVC_MONITOR_ON_RATIO": ("monitor", "ON_RATIO"),
    "USVC_MONITOR_BLEND_TIME": ("monitor", "BLEND_TIME"),
    "USVC_MONITOR_RESIDUAL_SMOOTHING": ("monitor", "RESIDUAL_SMOOTHING"),
    "USVC_SWAY_MONITOR_FLOOR": ("monitor", "SWAY_FLOOR"),
    "USVC_WAVE_MONITOR_FLOOR": ("monitor", "WAVE_FLOOR"),
    "USVC_WAVE_MONITOR_WARM_UP": ("monitor", "WAVE_WARM_UP"),
    "USVC_MAX_DELAY_SAMPLES": ("tracking", "MAX_DELAY_SAMPLES"),
    "USVC_MAX_WEIGHT_RATIO": ("tracking", "MAX_WEIGHT_RATIO"),
    "USVC_MAX_REFERENCE_SPEED": ("tracking", "MAX_REFERENCE_SPEED"),
    "USVC_QP_TIME_LIMIT": ("mpc", "QP_TIME_LIMIT"),
    "USVC_MAX_WAYPOINT_FILE_BYTES": ("trajectory", "MAX_WAYPOINT_FILE_BYTES"),
    "USVC_BOUND_TOL": ("mpc", "BOUND_TOL"),
    "USVC_MAX_SUBSTEP": ("predictor", "MAX_SUBSTEP"),
    "USVC_SUBSTEP_SLACK": ("predictor", "SUBSTEP_SLACK"),
    "USVC_SPLINE_DEGREE": ("trajectory", "SPLINE_DEGREE"),
}

# The inputs and outputs: (name, type, unit, description).
INPUTS = tuple((name, "Real", MEASURED_UNITS[name], f"measured {name} (plant output {name})") for name in MEASURED)
OUTPUTS = (
    ("tau_u", "Real", "N", "surge force command, held until the next sample"),
    ("tau_r", "Real", "N.m", "yaw moment command, held until the next sample"),
    *((f"{name}_ref", "Real", MEASURED_UNITS[name], f"reference {name} tracked at this sample (after the "
       "transition process)") for name in MEASURED),
    *((f"tau_d{axis}_hat", "Real", unit, f"observer estimate of the {axis} disturbance")
      for axis, unit in (("u", "N"), ("v", "N"), ("r", "N.m"))),
    ("solver_status", "Integer", None, "QP status of the last sample: 0 solved, 2 solved inaccurate (solution used), "
     "any other value the OSQP failure status (fallback increment applied)"),
    ("solve_time", "Real", "s", "wall time of the last QP solve"),
    ("wave_frequency_hat", "Real", "rad/s", "wave frequency of the disturbance model after the last sample "
     "(disturbance_model = wave; 0 otherwise)"),
    *(row for part, what in (("sway", "the sway-consistent reference"), ("wave", "the wave disturbance model"))
      for row in (
          (f"{part}_weight", "Real", None, f"share of {what} after its consistency monitor (1: its model, 0: the "
           "paper's method; 0 when not configured; controller/monitor.py)"),
          (f"{part}_ratio", "Real", None, f"consistency monitor of {what}: its prediction residual over the paper's "
           "method's, low-passed (above 0.9, 1 for the wave model, it turns off, below 0.4 on again; 0 before it "
           "starts)"))),
)
# The FMU-level parameters (not ControllerConfig fields): (name, type, start, unit, description).
FMU_PARAMETERS = (
    ("method", "Enumeration", "proposed", None, "proposed | method_I (no observer compensation) | method_II (no "
     "transition process) | method_III (no terminal cost) | best (beyond the paper: sway-consistent reference and "
     "wave disturbance model)"),
    ("trajectory_kind", "Enumeration", "line", None, "line: x_R = speed t, y_R = slope x_R + offset; sine: x_R = "
     "speed t, y_R = amplitude sin(wavenumber x_R) + offset; waypoints: trajectory_file"),
    ("trajectory_speed", "Real", 0.6, "m/s", "reference speed along x (line, sine)"),
    ("trajectory_slope", "Real", 0.3, None, "slope of the line"),
    ("trajectory_offset", "Real", 4.0, "m", "y offset (line, sine)"),
    ("trajectory_amplitude", "Real", 10.0, "m", "sine amplitude"),
    ("trajectory_wavenumber", "Real", 0.1, "rad/m", "sine wavenumber"),
    ("trajectory_file", "String", WAYPOINT_FILE, None, "CSV with header t,x,y (s, m, m), one waypoint a row, >= 6 "
     "rows (trajectory_kind = waypoints): an absolute path, or relative to the FMU's resources folder, else to the "
     "host's working directory"),
)


@dataclass(frozen=True)
class Variable:
    """One variable of the controller FMU, in value-reference order.

    type: Real | Integer | Boolean | String | Enumeration (its start is an item's name; `items`
    {item: value}, `declared_type` the type's name). field/index: the ControllerConfig field
    ("params" for the VesselParams) and tuple entry it sets, or None. limits: the field's
    metadata (controller/limits.py) for a number or a choice the validators check, else None.
    """

    name: str
    type: str
    causality: str  # parameter | input | output
    start: object  # None for inputs and outputs (an input starts at 0.0)
    unit: str | None
    description: str
    field: str | None = None
    index: int | None = None
    integer: bool = False
    limits: dict | None = None
    declared_type: str | None = None
    items: dict | None = None

    @property
    def variability(self) -> str:
        """fixed (parameters), discrete (Integer outputs), continuous (the rest)."""
        if self.causality == "parameter":
            return "fixed"
        return "discrete" if self.type == "Integer" else "continuous"

    @property
    def max_bytes(self) -> int | None:
        """The longest value (bytes, UTF-8) a String parameter holds; None for other types."""
        return LONG_STRING_BYTES.get(self.name, STRING_BYTES) if self.type == "String" else None

    @property
    def member(self) -> str:
        """The C member of usvc_parameters (parameters) or usvc_io (inputs, outputs)."""
        return self.name if self.index is None else f"{self.field}[{self.index}]"


def choices(library: ModuleType) -> dict[str, tuple[str, dict[str, int]]]:
    """The choices, FMI Enumerations: {parameter: (its type's name, {item name: value})}. A value is
    the item's position + 1 in the library's tuple: new items go at the end, so that a value names
    the same item in every build."""
    tracking = _module(library, "tracking")
    return {name: (type_name, {item: i + 1 for i, item in enumerate(items)}) for name, type_name, items in (
        ("method", "Method", tuple(tracking.PRESETS)),
        ("trajectory_kind", "TrajectoryKind", TRAJECTORY_KINDS),
        ("reference_model", "ReferenceModel", _module(library, "sway_reference").REFERENCE_MODELS),
        ("disturbance_model", "DisturbanceModel", tracking.DISTURBANCE_MODELS))}


def constants(library: ModuleType) -> dict[str, float]:
    """{C name: value} of LIBRARY_CONSTANTS (read from the library) and FMU_CONSTANTS."""
    out = {c_name: getattr(_module(library, module), name) for c_name, (module, name) in LIBRARY_CONSTANTS.items()}
    return {**out, **FMU_CONSTANTS}


def variables(library: ModuleType) -> list[Variable]:
    """Every variable of the controller FMU in value-reference order: the inputs, the outputs, the
    FMU-level parameters, then the tuning parameters of ControllerConfig's fields (each choice
    followed by its String companion). A field without a description raises KeyError."""
    tracking, limits = _module(library, "tracking"), _module(library, "limits")
    enumerations = choices(library)
    finite = limits.declare("")  # the FMU-level Reals: finite, no bounds
    out = [Variable(name, kind, "input", None, unit, text) for name, kind, unit, text in INPUTS]
    out += [Variable(name, kind, "output", None, unit, text) for name, kind, unit, text in OUTPUTS]
    for name, kind, start, unit, text in FMU_PARAMETERS:
        out += _parameter(name, kind, start, unit, text, enumerations, limits=finite if kind == "Real" else None)
    defaults = tracking.ControllerConfig()
    for f in dataclasses.fields(tracking.ControllerConfig):
        value = getattr(defaults, f.name)
        if f.name == "params":
            for vf in dataclasses.fields(value):
                out += _parameter(vf.name, "Real", getattr(value, vf.name), vf.metadata["unit"],
                                  f"controller model: {vf.metadata['description']} {vf.name} (Table 1)", enumerations,
                                  field="params", limits=vf.metadata)
            continue
        if not f.metadata.get("description"):
            raise KeyError(f"ControllerConfig.{f.name} has no description: give the field "
                           "metadata=declare(description, unit, ...) in controller/tracking.py")
        text, unit, kind = f.metadata["description"], f.metadata["unit"], limits.kind(f)
        if kind == "tuple":
            units = unit if isinstance(unit, tuple) else (unit,) * len(value)
            for i, axis in enumerate(tracking.AXES[len(value)]):
                out += _parameter(f"{f.name}_{axis}", "Real", value[i], units[i], f"{text}, {axis} entry", enumerations,
                                  field=f.name, index=i, limits=f.metadata)
        else:
            type_name = ("Enumeration" if f.name in enumerations else "Boolean" if isinstance(value, bool)
                         else "Integer" if isinstance(value, int) else "String" if isinstance(value, str) else "Real")
            out += _parameter(f.name, type_name, value, unit, text, enumerations, field=f.name,
                              limits=f.metadata if kind else None)
    return out


def _parameter(name, kind, start, unit, text, enumerations, field=None, index=None, limits=None) -> list[Variable]:
    """The parameter `name`, and for a choice its String companion `<name>_name`."""
    if kind != "Enumeration":
        return [Variable(name, kind, "parameter", start, unit if kind == "Real" else None, text, field, index,
                         kind == "Integer", limits)]
    type_name, items = enumerations[name]
    return [Variable(name, kind, "parameter", start, None, text, field, index, False, limits, type_name, items),
            Variable(f"{name}_name", "String", "parameter", "", None,
                     f"{name} by its item's name, for hosts that apply Strings but no Enumerations: '' (not given) or "
                     f"an item of {type_name}; with {name} at its start value it decides, else it must name the item "
                     f"{name} has")]


def _module(library: ModuleType, name: str) -> ModuleType:
    """The library's module `name` (controller.tracking, or the FMU's copy of it)."""
    return importlib.import_module(f"{library.__name__}.{name}")
