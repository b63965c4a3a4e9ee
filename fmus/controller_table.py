"""The USVController's variable table, shared by the Python FMU and the native one.

The Python controller FMU (fmus/controller_fmu.py, with the tuning values of
`controller.tracking.ControllerConfig` through `tuning_parameters()`) is the one place where
the controller's parameters, inputs and outputs are declared: names, types, units, start
values and descriptions. The native controller's model description and its C parameter
structure are generated from it at build time (`write_c`), so a parameter added on the
Python side appears in the native FMU with the same name, unit, default and description.

A parameter the native controller does not implement yet (a ControllerConfig field missing
from IMPLEMENTED_FIELDS, an FMU-level parameter missing from NATIVE_PARAMETERS) is still
declared, stored and readable; initialisation refuses it with an error naming it unless it is
left at its start value. The inputs and outputs must be exactly the native ones: an output
the C code does not compute fails the build here. Constants of the controller library that
the C code uses (LIBRARY_CONSTANTS) are read from it into the generated header, so neither
language has its own copy.

    python -m fmus.controller_table --out DIR    # writes DIR/usvc_parameters.{h,c}
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from controller import limits
from controller.tracking import AXES, ControllerConfig
from controller.vessel import VesselParams
from fmus.build import FMUS

HERE = Path(__file__).resolve().parent
LIBRARY = HERE.parent / "controller"

# ControllerConfig fields the C controller (fmus/native/models/USVController/) implements.
IMPLEMENTED_FIELDS = {
    "params", "sample_time", "Np", "Nc", "Q", "R", "kappa", "tau_min", "tau_max", "dtau_min", "dtau_max",
    "chi_err_min", "chi_err_max", "observer_gains", "k_r", "switch_distance", "use_observer",
    "use_transition", "use_terminal_cost", "speed_floor", "terminal_refresh_speed",
    "terminal_refresh_yaw_rate", "slack_weight", "osqp_eps", "osqp_scaling", "osqp_max_iter",
    "paper_printed_signs", "measurement_delay", "actuation_delay", "reference_model", "disturbance_model",
    "wave_frequency", "wave_frequency_gain", "wave_frequency_min", "wave_frequency_max", "wave_bandwidth",
    "wave_oscillator_ratio", "wave_lock_ratio",
}
# Constants of the controller library the C controller uses, as #defines of usvc_parameters.h:
# {C name: (module of controller/, name)}.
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
    "USVC_MAX_OSQP_ITERATIONS": ("tracking", "MAX_OSQP_ITERATIONS"),
    "USVC_MIN_OSQP_EPS": ("tracking", "MIN_OSQP_EPS"),
    "USVC_QP_TIME_LIMIT": ("tracking", "QP_TIME_LIMIT"),
    "USVC_MAX_WAYPOINT_FILE_BYTES": ("trajectory", "MAX_WAYPOINT_FILE_BYTES"),
    "USVC_MAX_HORIZON": ("tracking", "MAX_HORIZON"),
    "USVC_BOUND_TOL": ("mpc", "BOUND_TOL"),
    "USVC_MAX_SUBSTEP": ("predictor", "MAX_SUBSTEP"),
    "USVC_SUBSTEP_SLACK": ("predictor", "SUBSTEP_SLACK"),
    "USVC_SPLINE_DEGREE": ("trajectory", "SPLINE_DEGREE"),
}
# Constants of the Python controller FMU (fmus/controller_fmu.py) the C controller uses: {C name: name}.
FMU_CONSTANTS = {"USVC_MEASUREMENT_LIMIT": "MEASUREMENT_LIMIT", "USVC_TIME_EPS": "TIME_EPS",
                 "USVC_QP_INACCURATE": "QP_INACCURATE"}
# FMU-level parameters (not ControllerConfig fields) the native controller reads.
NATIVE_PARAMETERS = {"method", "trajectory_kind", "trajectory_speed", "trajectory_slope", "trajectory_offset",
                     "trajectory_amplitude", "trajectory_wavenumber", "trajectory_file", "method_name",
                     "trajectory_kind_name", "reference_model_name", "disturbance_model_name"}
# Inputs and outputs of the native controller, as its C code reads and writes them.
NATIVE_INPUTS = ("x", "y", "psi", "u", "v", "r")
NATIVE_OUTPUTS = ("tau_u", "tau_r", "x_ref", "y_ref", "psi_ref", "u_ref", "v_ref", "r_ref",
                  "tau_du_hat", "tau_dv_hat", "tau_dr_hat", "solver_status", "solve_time", "wave_frequency_hat",
                  "sway_weight", "sway_ratio", "wave_weight", "wave_ratio")

C_TYPES = {"Real": "double", "Integer": "int", "Boolean": "int", "String": "const char *", "Enumeration": "int"}


@dataclass(frozen=True)
class Variable:
    """One variable of the controller FMU as the Python FMU declares it."""

    name: str
    value_reference: int
    type: str  # Real | Integer | Boolean | String | Enumeration (an item's value; CHOICES)
    causality: str  # parameter | input | output
    variability: str  # fixed | continuous | discrete
    start: object  # the Python FMU's start value (None for outputs)
    unit: str | None
    description: str
    member: str  # C member of usvc_parameters (parameters) or usvc_io (inputs, outputs)
    implemented: bool


def python_fmu_class():
    """The Python USVController FMU class (fmus/controller_fmu.py), as it is inside the built FMU."""
    return _python_fmu()[0]


def choices() -> dict[str, tuple[str, dict[str, int]]]:
    """{Enumeration parameter: (its type's name, {item name: value})}: the Python FMU's CHOICES."""
    return _python_fmu()[4]


def library_constants() -> dict[str, float]:
    """{C name: value} of LIBRARY_CONSTANTS and FMU_CONSTANTS, read from the controller library and FMU."""
    return dict(_python_fmu()[3])


@functools.lru_cache(maxsize=1)
def _python_fmu():
    """(USVController class, tuning_parameters, PRESETS, {LIBRARY_CONSTANTS name: value}, CHOICES),
    imported as they are inside the built FMU.

    fmus/controller_fmu.py imports the library as its subpackage `.controller` (fmus/build.py
    copies it there); here it is staged the same way in a temporary package."""
    stage = Path(tempfile.mkdtemp(prefix="usvc_table_"))
    package = "usvc_table_stage"
    try:
        pkg = stage / package
        pkg.mkdir()
        (pkg / "__init__.py").write_text("")
        for name in FMUS["USVController"][2]:  # the files fmus/build.py packs into the FMU
            shutil.copy2(HERE / name, pkg / name)
        shutil.copytree(LIBRARY, pkg / "controller", ignore=shutil.ignore_patterns("__pycache__"))
        sys.path.insert(0, str(stage))
        try:
            module = importlib.import_module(f"{package}.controller_fmu")
            tracking = importlib.import_module(f"{package}.controller.tracking")
            constants = {c_name: getattr(importlib.import_module(f"{package}.controller.{module}"), name)
                         for c_name, (module, name) in LIBRARY_CONSTANTS.items()}
            constants.update({c_name: getattr(module, name) for c_name, name in FMU_CONSTANTS.items()})
        finally:
            sys.path.remove(str(stage))
        tuning = getattr(module, "tuning_parameters", None) or getattr(tracking, "tuning_parameters", None)
        if tuning is None:
            raise RuntimeError("neither fmus/controller_fmu.py nor controller/tracking.py defines tuning_parameters(); "
                               "fmus/controller_table.py reads the FMU's tuning parameters from it")
        return module.USVController, tuning, tracking.PRESETS, constants, module.CHOICES
    finally:
        for key in [k for k in sys.modules if k == package or k.startswith(package + ".")]:
            del sys.modules[key]
        shutil.rmtree(stage, ignore_errors=True)


def variables() -> tuple[list[Variable], dict[str, dict[str, object]], dict[str, str]]:
    """Every variable of the Python controller FMU, in value-reference order, the presets
    {method: {FMU parameter: value}} the native controller implements, and the others
    {method: the settings it does not implement} (refused by name at initialisation)."""
    cls, tuning_parameters, presets, _, enumerations = _python_fmu()
    fmu = cls(instance_name="table")
    tuning = {name: (field, index) for name, field, index, *_ in tuning_parameters()}
    out = []
    for vr, v in fmu.vars.items():
        causality, kind = v.causality.name, type(v).__name__
        kind = {"UnitReal": "Real"}.get(kind, kind)
        if causality == "parameter":
            if v.name in tuning:
                field, index = tuning[v.name]
                member = v.name if field == "params" else field if index is None else f"{field}[{index}]"
                implemented = field in IMPLEMENTED_FIELDS
            else:
                member, implemented = v.name, v.name in NATIVE_PARAMETERS
            start = getattr(fmu, v.name)
        else:
            member, implemented, start = v.name, True, None
        out.append(Variable(v.name, vr, kind, causality, v.variability.name, start, getattr(v, "unit", None),
                            v.description or "", member, implemented))
    inputs = tuple(v.name for v in out if v.causality == "input")
    outputs = tuple(v.name for v in out if v.causality == "output")
    if inputs != NATIVE_INPUTS or outputs != NATIVE_OUTPUTS:
        raise RuntimeError(f"the Python controller FMU has inputs {inputs} and outputs {outputs}; the native "
                           f"controller computes {NATIVE_INPUTS} and {NATIVE_OUTPUTS}: add the new ones to the "
                           "C controller (fmus/native/models/USVController/) and to NATIVE_INPUTS/NATIVE_OUTPUTS in "
                           "fmus/controller_table.py")
    by_field = {field: name for name, field, index, *_ in tuning_parameters() if index is None}
    types = {v.name: v.type for v in out}
    preset_values, unsupported = {}, {}
    for method, overrides in presets.items():
        missing = [f"{field} = {value!r}" for field, value in overrides.items() if field not in IMPLEMENTED_FIELDS]
        if missing:
            unsupported[method] = ", ".join(missing)
            continue
        preset_values[method] = {}
        for field, value in overrides.items():
            name = by_field.get(field)
            if name is None or isinstance(value, tuple) or isinstance(value, str) != (types[name] == "Enumeration"):
                raise RuntimeError(f"preset {method!r} sets {field} = {value!r}: the native controller's presets "
                                   "take scalar numeric, boolean or Enumeration fields only; extend "
                                   "fmus/controller_table.py")
            preset_values[method][name] = enumerations[name][1][value] if isinstance(value, str) else value
    return out, preset_values, unsupported


def _c_string(text: str | None) -> str:
    """A C string literal of `text` (NULL for None); non-ASCII bytes as octal escapes."""
    if text is None:
        return "NULL"
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= byte < 127:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _c_number(value) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def _format(message: str, *values: str) -> str:
    """A printf format of `message` (from controller/limits.py) with %s where it holds `values`."""
    for value in values:
        message = message.replace(value, "\0", 1)
    return message.replace("%", "%%").replace("\0", "%s")


def range_checks(table: list[Variable]) -> list[tuple[Variable, int, Variable | None, str]]:
    """(variable, count, first entry, printf format) of every single-field limit of the declared
    fields (controller/limits.py), in the order ControllerConfig checks them (the vessel's first):
    count 0 a scalar, else the entry of a tuple of `count` entries starting at `first entry`;
    the format takes the value's text (a tuple's text, then the entry's)."""
    fields = {f.name: f for f in dataclasses.fields(VesselParams) if f.name != "params"}
    fields.update({f.name: f for f in dataclasses.fields(ControllerConfig)})
    first = {}
    out = []
    for v in table:
        if v.causality != "parameter" or not v.implemented:
            continue
        base, _, index = v.member.partition("[")
        f = fields.get(base)
        what = f and limits.kind(f)
        if what is None:
            continue
        meta = f.metadata
        if what == "items":
            _, items = choices()[v.name]
            text = ", ".join(f"{value} ({item})" for item, value in items.items())
            out.append((v, 0, None, _format(limits.item_refusal(v.name, "\1", text), "\1")))
        elif what == "tuple":
            first.setdefault(base, v)
            n, i = len(f.default), int(index[:-1])
            message = limits.entry_refusal(base, "\1", AXES[n][i], "\2", meta)
            out.append((v, n, first[base], _format(message, "\1", "\2")))
        else:
            out.append((v, 0, None, _format(limits.refusal(v.name, "\1", meta, what == "integer"), "\1")))
    return out


def _range_source(table: list[Variable]) -> list[str]:
    """usvc_check_ranges: the rows of range_checks and the loop over them."""
    fields = {f.name: f for f in dataclasses.fields(VesselParams)}
    fields.update({f.name: f for f in dataclasses.fields(ControllerConfig)})
    rows = []
    for v, count, first, message in range_checks(table):
        meta = fields[v.member.partition("[")[0]].metadata
        low, high = meta.get("low"), meta.get("high")
        if meta.get("items") is not None:
            low, high = 1, len(meta["items"])
        flags = " | ".join([*(["USVC_LOW"] if low is not None else []), *(["USVC_LOW_OPEN"] if meta["low_open"] else []),
                            *(["USVC_HIGH"] if high is not None else []),
                            *(["USVC_HIGH_OPEN"] if meta["high_open"] else [])]) or "0"
        tuple_at = f"offsetof(usvc_parameters, {first.member})" if first else "0"
        rows.append(f"    {{offsetof(usvc_parameters, {v.member}), {tuple_at}, {count}, "
                    f"{'1' if v.type != 'Real' else '0'}, {_c_number(float(low or 0))}, "
                    f"{_c_number(float(high or 0))}, {flags},\n     {_c_string(message)}}},")
    return [
        "/* One single-field limit (controller/limits.py): the parameter at `offset` (an int if",
        " * `integer`, else a double) must be finite and within the bounds `flags` name; `message` takes",
        " * its value's text (a tuple entry's: the tuple's text at `tuple_offset`, `count` entries, first). */",
        "enum { USVC_LOW = 1, USVC_LOW_OPEN = 2, USVC_HIGH = 4, USVC_HIGH_OPEN = 8 };",
        "typedef struct {",
        "    size_t offset, tuple_offset;",
        "    int count, integer;",
        "    double low, high;",
        "    int flags;",
        "    const char *message;",
        "} usvc_range;",
        "",
        f"static const usvc_range ranges[{len(rows)}] = {{",
        *rows,
        "};",
        "",
        "static int within(double x, const usvc_range *r) {",
        "    if (!isfinite(x)) return 0;",
        "    if ((r->flags & USVC_LOW) && !((r->flags & USVC_LOW_OPEN) ? x > r->low : x >= r->low)) return 0;",
        "    return !(r->flags & USVC_HIGH) || ((r->flags & USVC_HIGH_OPEN) ? x < r->high : x <= r->high);",
        "}",
        "",
        "int usvc_check_ranges(const usvc_parameters *params, char *message, size_t size) {",
        "    const char *base = (const char *)params;",
        "    for (size_t i = 0; i < sizeof ranges / sizeof *ranges; i++) {",
        "        const usvc_range *r = &ranges[i];",
        "        char value[32], text[400];",
        "        double x = r->integer ? (double)*(const int *)(base + r->offset) : *(const double *)(base + r->offset);",
        "        if (within(x, r)) continue;",
        "        if (r->integer) snprintf(value, sizeof value, \"%d\", *(const int *)(base + r->offset));",
        "        else usvc_repr(x, value);",
        "        if (!r->count) {",
        "            snprintf(message, size, r->message, value);",
        "            return -1;",
        "        }",
        "        const double *entries = (const double *)(base + r->tuple_offset);",
        "        size_t used = (size_t)snprintf(text, sizeof text, \"(\");",
        "        for (int e = 0; e < r->count && used < sizeof text; e++) {",
        "            char number[32];",
        "            used += (size_t)snprintf(text + used, sizeof text - used, \"%s%s\", usvc_repr(entries[e], number),",
        "                                     e + 1 < r->count ? \", \" : \")\");",
        "        }",
        "        snprintf(message, size, r->message, text, value);",
        "        return -1;",
        "    }",
        "    return 0;",
        "}",
        "",
    ]


def _members(table: list[Variable], causalities: tuple[str, ...]) -> list[str]:
    """C member declarations (arrays for the per-axis tuples) of the variables of `causalities`."""
    sizes: dict[str, tuple[str, int]] = {}
    for v in table:
        if v.causality in causalities:
            base = v.member.split("[")[0]
            count = int(v.member.split("[")[1][:-1]) + 1 if "[" in v.member else 0
            old = sizes.get(base, (C_TYPES[v.type], 0))
            sizes[base] = (C_TYPES[v.type], max(old[1], count))
    lines = []
    for base, (ctype, count) in sizes.items():
        sep = "" if ctype.endswith("*") else " "
        lines.append(f"    {ctype}{sep}{base}{f'[{count}]' if count else ''};")
    return lines


def _enumerations() -> list[str]:
    """The C enum of each Enumeration parameter (USVC_<PARAMETER>_<ITEM> = value), USVC_N_<PARAMETER>
    (its largest value) and USVC_<PARAMETER>_ITEMS ("1 (proposed), 2 (method_I), ...")."""
    lines = []
    for name, (type_name, items) in choices().items():
        prefix = f"USVC_{name.upper()}"
        members = ", ".join(f"{prefix}_{item.upper()} = {value}" for item, value in items.items())
        text = ", ".join(f"{value} ({item})" for item, value in items.items())
        lines += [f"typedef enum {{ {members} }} usvc_{name}_item;  /* {type_name} */",
                  f"#define USVC_N_{name.upper()} {max(items.values())}",
                  f"#define {prefix}_ITEMS {_c_string(text)}"]
    return lines


def header(table: list[Variable], presets: dict, unsupported: dict, constants: dict) -> str:
    """usvc_parameters.h: the parameter and input/output structures and the table's declarations."""
    return "\n".join([
        "/* Generated by fmus/controller_table.py from the Python USVController FMU: do not edit.",
        " * The variables of the controller FMU (names, value references, units, start values,",
        " * descriptions) and the structures that hold them. */",
        "#ifndef USVC_PARAMETERS_H",
        "#define USVC_PARAMETERS_H",
        "",
        "#include <stddef.h>",
        "",
        "/* Every parameter; strings point to storage the caller owns. */",
        "typedef struct {",
        *_members(table, ("parameter",)),
        "} usvc_parameters;",
        "",
        "/* Inputs (the measured state) and outputs of one sample. */",
        "typedef struct {",
        *_members(table, ("input", "output")),
        "} usvc_io;",
        "",
        "typedef enum { USVC_REAL, USVC_INTEGER, USVC_BOOLEAN, USVC_STRING, USVC_ENUMERATION } usvc_type;",
        "typedef enum { USVC_PARAMETER, USVC_INPUT, USVC_OUTPUT } usvc_causality;",
        "",
        "typedef struct {",
        "    const char *name;",
        "    unsigned value_reference;",
        "    usvc_type type;",
        "    usvc_causality causality;",
        "    const char *variability;   /* fixed | continuous | discrete */",
        "    const char *unit;          /* NULL: dimensionless or not a Real */",
        "    const char *description;",
        "    double start;              /* Real, Integer, Boolean, Enumeration parameters */",
        "    const char *start_string;  /* String parameters */",
        "    size_t offset;             /* in usvc_parameters (parameters) or usvc_io */",
        "    int implemented;           /* 0: refused at initialisation unless at its start value */",
        "} usvc_variable;",
        "",
        f"#define USVC_N_VARIABLES {len(table)}",
        "extern const usvc_variable usvc_variables[USVC_N_VARIABLES];",
        "",
        "/* The items of the Enumeration parameters (CHOICES of fmus/controller_fmu.py): one enum a",
        " * parameter, and its items as text for messages. */",
        *_enumerations(),
        "",
        "/* A choice: its Enumeration parameter and its String companion <name>_name (fmus/controller_fmu.py",
        " * _item: the companion decides when given and the Enumeration is at its start value). */",
        "typedef struct {",
        "    const char *name;",
        "    size_t value_offset;       /* of the int in usvc_parameters */",
        "    size_t name_offset;        /* of the companion's string */",
        "    int start;",
        "    int n_items;               /* its items are 1 .. n_items */",
        "    const char *const *items;  /* [value - 1]: the item's name */",
        "    const char *items_text;",
        "} usvc_choice;",
        "",
        f"#define USVC_N_CHOICES {len(choices())}",
        "extern const usvc_choice usvc_choices[USVC_N_CHOICES];",
        "",
        "/* A preset of `method` (an item of usvc_method): the parameter takes `value` unless it was set",
        " * away from its start. */",
        "typedef struct {",
        "    int method;",
        "    size_t variable;           /* index in usvc_variables */",
        "    double value;",
        "} usvc_preset_entry;",
        "",
        f"#define USVC_N_PRESET_ENTRIES {max(1, sum(len(v) for v in presets.values()))}",
        "extern const usvc_preset_entry usvc_preset_entries[USVC_N_PRESET_ENTRIES];",
        "extern const size_t usvc_n_preset_entries;",
        "",
        "/* A method the Python controller offers whose preset the native controller does not implement. */",
        "typedef struct {",
        "    int method;",
        "    const char *name;          /* the method's item name */",
        "    const char *settings;      /* what it sets that is missing here */",
        "} usvc_unsupported_method;",
        "",
        f"#define USVC_N_UNSUPPORTED_METHODS {max(1, len(unsupported))}",
        "extern const usvc_unsupported_method usvc_unsupported_methods[USVC_N_UNSUPPORTED_METHODS];",
        "extern const size_t usvc_n_unsupported_methods;",
        "",
        "/* Constants of the controller library (controller/) and FMU: the same values in both languages. */",
        *(f"#define {name} {_c_number(value)}" for name, value in constants.items()),
        "",
        "/* 0 if every parameter meets its single-field limits (the metadata of ControllerConfig's",
        " * fields, controller/limits.py), else -1 with the message ControllerConfig gives. */",
        "int usvc_check_ranges(const usvc_parameters *params, char *message, size_t size);",
        "",
        "/* params <- every parameter's start value. */",
        "void usvc_parameters_default(usvc_parameters *params);",
        "",
        "/* sizeof(usvc_parameters) and USVC_N_VARIABLES, for bindings that read the table. */",
        "extern const size_t usvc_parameters_size, usvc_n_variables;",
        "",
        "#endif",
        "",
    ])


def source(table: list[Variable], presets: dict, unsupported: dict) -> str:
    """usvc_parameters.c: the table and the defaults."""
    kinds = {"Real": "USVC_REAL", "Integer": "USVC_INTEGER", "Boolean": "USVC_BOOLEAN", "String": "USVC_STRING",
             "Enumeration": "USVC_ENUMERATION"}
    methods = choices()["method"][1]
    rows = []
    for v in table:
        struct = "usvc_parameters" if v.causality == "parameter" else "usvc_io"
        start = "0.0" if v.start is None or v.type == "String" else _c_number(v.start)
        start_string = _c_string(v.start) if v.type == "String" else "NULL"
        rows.append(f"    {{{_c_string(v.name)}, {v.value_reference}u, {kinds[v.type]}, "
                    f"USVC_{v.causality.upper()}, {_c_string(v.variability)}, {_c_string(v.unit)},\n"
                    f"     {_c_string(v.description)},\n"
                    f"     {start}, {start_string}, offsetof({struct}, {v.member}), {int(v.implemented)}}},")
    defaults = []
    for v in table:
        if v.causality == "parameter":
            value = _c_string(v.start) if v.type == "String" else _c_number(v.start)
            defaults.append(f"    params->{v.member} = {value};")
    index = {v.name: i for i, v in enumerate(table)}
    entries = [f"    {{{methods[method]}, {index[name]}u, {_c_number(value)}}},"
               for method, overrides in presets.items() for name, value in overrides.items()]
    n_entries = len(entries)
    if not entries:
        entries = ["    {0, 0u, 0.0},"]
    starts = {v.name: v.start for v in table}
    choice_rows, item_arrays = [], []
    for name, (type_name, items) in choices().items():
        if sorted(items.values()) != list(range(1, len(items) + 1)):
            raise RuntimeError(f"the items of {type_name} are not 1 .. {len(items)}: usvc_choice indexes them so")
        item_arrays.append(f"static const char *const {name}_items[] = {{{', '.join(map(_c_string, items))}}};")
        choice_rows.append(f"    {{{_c_string(name)}, offsetof(usvc_parameters, {name}), "
                           f"offsetof(usvc_parameters, {name}_name), {starts[name]}, {len(items)}, {name}_items, "
                           f"USVC_{name.upper()}_ITEMS}},")
    return "\n".join([
        "/* Generated by fmus/controller_table.py from the Python USVController FMU: do not edit. */",
        "#include <math.h>",
        "#include <stdio.h>",
        "",
        '#include "repr.h"',
        '#include "usvc_parameters.h"',
        "",
        *_range_source(table),
        *item_arrays,
        "const usvc_choice usvc_choices[USVC_N_CHOICES] = {",
        *choice_rows,
        "};",
        "",
        "const usvc_variable usvc_variables[USVC_N_VARIABLES] = {",
        *rows,
        "};",
        "",
        "const usvc_preset_entry usvc_preset_entries[USVC_N_PRESET_ENTRIES] = {",
        *entries,
        "};",
        f"const size_t usvc_n_preset_entries = {n_entries};",
        "",
        "const usvc_unsupported_method usvc_unsupported_methods[USVC_N_UNSUPPORTED_METHODS] = {",
        *([f"    {{{methods[m]}, {_c_string(m)}, {_c_string(text)}}}," for m, text in unsupported.items()]
          or ["    {0, NULL, NULL},"]),
        "};",
        f"const size_t usvc_n_unsupported_methods = {len(unsupported)};",
        "const size_t usvc_parameters_size = sizeof(usvc_parameters);",
        "const size_t usvc_n_variables = USVC_N_VARIABLES;",
        "",
        "void usvc_parameters_default(usvc_parameters *params) {",
        *defaults,
        "}",
        "",
    ])


def model_glue(table: list[Variable]) -> dict[str, str]:
    """usvc_model.{h,c}: the FMU's parameter variables (the generic layer's ModelVariables, one field
    per variable, named after it) as usvc_parameters."""
    lines = [f"    p->{v.member} = v->{v.name};" for v in table if v.causality == "parameter"]
    prototype = "void usvc_parameters_from_model(const ModelVariables *v, usvc_parameters *p)"
    return {
        "usvc_model.h": "\n".join([
            "/* Generated by fmus/controller_table.py: do not edit. */", "#ifndef USVC_MODEL_H", "#define USVC_MODEL_H",
            "", '#include "model_variables.h"', '#include "usvc_parameters.h"', "",
            "/* p <- the parameters held in the FMU's variables v (p's strings point into v). */",
            f"{prototype};", "", "#endif", ""]),
        "usvc_model.c": "\n".join([
            "/* Generated by fmus/controller_table.py: do not edit. */", '#include "usvc_model.h"', "",
            f"{prototype} {{", *lines, "}", ""]),
    }


def c_files(with_model_glue: bool = False) -> dict[str, str]:
    """{file name: text} of the generated C: usvc_parameters.{h,c}, and with_model_glue usvc_model.{h,c}."""
    table, presets, unsupported = variables()
    files = {"usvc_parameters.h": header(table, presets, unsupported, library_constants()),
             "usvc_parameters.c": source(table, presets, unsupported)}
    if with_model_glue:
        files.update(model_glue(table))
    return files


def write_c(out: Path) -> list[Path]:
    """Write out/usvc_parameters.h and out/usvc_parameters.c; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in c_files().items():
        paths.append(out / name)
        paths[-1].write_text(text)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="directory for usvc_parameters.h and .c")
    args = parser.parse_args(argv)
    for path in write_c(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
