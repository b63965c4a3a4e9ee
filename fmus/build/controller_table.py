"""The USVController's generated C, from its declaration (fmus/models/usv_controller.py).

The declaration holds every variable of the controller FMUs (names, types, units, start
values, descriptions, limits), the choices, the presets and the constants both languages use.
From it and the controller library's metadata (controller/limits.py) this module writes the
native controller's C: the parameter and input/output structures, the variable table, the
enums, the presets, the constants, and the validator of the single-field limits
(`usvc_check_ranges`, with the messages ControllerConfig gives). The native model description
is generated from the declaration too (fmus/build/native_models/usvcontroller.py), and so is the
docs' parameter table (fmus/build/parameter_tables.py).

    python -m fmus.build.controller_table --out DIR    # writes DIR/usvc_parameters.{h,c}, DIR/usvc_settings.{h,c}
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import controller
from controller import limits
from controller.tracking import AXES, PRESETS
from fmus.build import controller_settings
from fmus.models import usv_controller as declaration
from fmus.models.usv_controller import Variable

C_TYPES = {"Real": "double", "Integer": "int", "Boolean": "int", "String": "const char *", "Enumeration": "int"}


def variables() -> list[Variable]:
    """Every variable of the controller FMU, in value-reference order (the declaration's)."""
    return declaration.variables(controller)


def choices() -> dict[str, tuple[str, dict[str, int]]]:
    """{Enumeration parameter: (its type's name, {item name: value})}: the declaration's CHOICES."""
    return declaration.choices(controller)


def library_constants() -> dict[str, float]:
    """{C name: value} of the declaration's LIBRARY_CONSTANTS and FMU_CONSTANTS."""
    return declaration.constants(controller)


def c_start(v: Variable):
    """The start value as the C table holds it: an Enumeration's item value, None for outputs."""
    return v.items[v.start] if v.type == "Enumeration" else v.start


def presets(table: list[Variable]) -> dict[str, dict[str, object]]:
    """{method: {FMU parameter: value}} of the library's PRESETS (an Enumeration's by item value)."""
    by_field = {v.field: v for v in table if v.field is not None and v.index is None}
    out = {}
    for method, overrides in PRESETS.items():
        out[method] = {}
        for field, value in overrides.items():
            v = by_field.get(field)
            if v is None or isinstance(value, tuple) or isinstance(value, str) != (v.type == "Enumeration"):
                raise RuntimeError(f"preset {method!r} sets {field} = {value!r}: the native controller's presets "
                                   "take scalar numeric, boolean or Enumeration fields only; extend "
                                   "fmus/build/controller_table.py")
            out[method][v.name] = v.items[value] if isinstance(value, str) else value
    return out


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


def range_checks(table: list[Variable]) -> list[tuple[Variable, Variable | None, str]]:
    """(variable, first entry, printf format) of every declared single-field limit, in the order
    the Python FMU checks them (the FMU-level parameters, then ControllerConfig's fields, the
    vessel's first): `first entry` the tuple's first variable for a tuple's entry (else None);
    the format takes the value's text (a tuple's text, then the entry's)."""
    first: dict[str, Variable] = {}
    out = []
    for v in table:
        if v.limits is None:
            continue
        if v.type == "Enumeration":
            text = ", ".join(f"{value} ({item})" for item, value in v.items.items())
            out.append((v, None, _format(limits.item_refusal(v.name, "\\1", text), "\\1")))
        elif v.index is not None:
            n = sum(1 for w in table if w.field == v.field)
            first.setdefault(v.field, v)
            message = limits.entry_refusal(v.field, "\\1", AXES[n][v.index], "\\2", v.limits)
            out.append((v, first[v.field], _format(message, "\\1", "\\2")))
        else:
            out.append((v, None, _format(limits.refusal(v.name, "\\1", v.limits, v.integer), "\\1")))
    return out


def _range_source(table: list[Variable]) -> list[str]:
    """usvc_check_ranges: the rows of range_checks and the loop over them."""
    rows = []
    for v, first, message in range_checks(table):
        meta = v.limits
        low, high = meta["low"], meta["high"]
        if v.type == "Enumeration":
            low, high = 1, len(v.items)
        flags = " | ".join([*(["USVC_LOW"] if low is not None else []), *(["USVC_LOW_OPEN"] if meta["low_open"] else []),
                            *(["USVC_HIGH"] if high is not None else []),
                            *(["USVC_HIGH_OPEN"] if meta["high_open"] else [])]) or "0"
        count = sum(1 for w in table if w.field == v.field) if first else 0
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


def header(table: list[Variable], presets: dict, constants: dict) -> str:
    """usvc_parameters.h: the parameter and input/output structures and the table's declarations."""
    return "\n".join([
        "/* Generated by fmus/build/controller_table.py from fmus/models/usv_controller.py: do not edit.",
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
        "} usvc_variable;",
        "",
        f"#define USVC_N_VARIABLES {len(table)}",
        "extern const usvc_variable usvc_variables[USVC_N_VARIABLES];",
        "",
        "/* The items of the Enumeration parameters (CHOICES of fmus/models/usv_controller.py): one enum a",
        " * parameter, and its items as text for messages. */",
        *_enumerations(),
        "",
        "/* A choice: its Enumeration parameter and its String companion <name>_name (fmus/runtime/controller_fmu.py",
        " * _item: the companion decides when given and the Enumeration is at its start value). */",
        "typedef struct {",
        "    const char *name;",
        "    size_t value_offset;       /* of the int in usvc_parameters */",
        "    size_t name_offset;        /* of the companion's string */",
        "    int start;",
        "    int n_items;               /* its items are 1 .. n_items */",
        "    const char *const *items;  /* [value - 1]: the item's name */",
        "    const char *items_text;",
        "    const char *type_name;     /* its Enumeration type's */",
        "    const char *names_text;    /* its items' names: \"proposed, method_I, ...\" */",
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


def source(table: list[Variable], presets: dict) -> str:
    """usvc_parameters.c: the table and the defaults."""
    kinds = {"Real": "USVC_REAL", "Integer": "USVC_INTEGER", "Boolean": "USVC_BOOLEAN", "String": "USVC_STRING",
             "Enumeration": "USVC_ENUMERATION"}
    methods = choices()["method"][1]
    rows = []
    for vr, v in enumerate(table):
        struct = "usvc_parameters" if v.causality == "parameter" else "usvc_io"
        start = "0.0" if v.start is None or v.type == "String" else _c_number(c_start(v))
        start_string = _c_string(v.start) if v.type == "String" else "NULL"
        rows.append(f"    {{{_c_string(v.name)}, {vr}u, {kinds[v.type]}, "
                    f"USVC_{v.causality.upper()}, {_c_string(v.variability)}, {_c_string(v.unit)},\n"
                    f"     {_c_string(v.description)},\n"
                    f"     {start}, {start_string}, offsetof({struct}, {v.member})}},")
    defaults = []
    for v in table:
        if v.causality == "parameter":
            value = _c_string(v.start) if v.type == "String" else _c_number(c_start(v))
            defaults.append(f"    params->{v.member} = {value};")
    index = {v.name: i for i, v in enumerate(table)}
    entries = [f"    {{{methods[method]}, {index[name]}u, {_c_number(value)}}},"
               for method, overrides in presets.items() for name, value in overrides.items()]
    n_entries = len(entries)
    if not entries:
        entries = ["    {0, 0u, 0.0},"]
    starts = {v.name: c_start(v) for v in table}
    choice_rows, item_arrays = [], []
    for name, (type_name, items) in choices().items():
        if sorted(items.values()) != list(range(1, len(items) + 1)):
            raise RuntimeError(f"the items of {type_name} are not 1 .. {len(items)}: usvc_choice indexes them so")
        item_arrays.append(f"static const char *const {name}_items[] = {{{', '.join(map(_c_string, items))}}};")
        choice_rows.append(f"    {{{_c_string(name)}, offsetof(usvc_parameters, {name}), "
                           f"offsetof(usvc_parameters, {name}_name), {starts[name]}, {len(items)}, {name}_items, "
                           f"USVC_{name.upper()}_ITEMS, {_c_string(type_name)}, {_c_string(', '.join(items))}}},")
    return "\n".join([
        "/* Generated by fmus/build/controller_table.py from fmus/models/usv_controller.py: do not edit. */",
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
            "/* Generated by fmus/build/controller_table.py: do not edit. */", "#ifndef USVC_MODEL_H", "#define USVC_MODEL_H",
            "", '#include "model_variables.h"', '#include "usvc_parameters.h"', "",
            "/* p <- the parameters held in the FMU's variables v (p's strings point into v). */",
            f"{prototype};", "", "#endif", ""]),
        "usvc_model.c": "\n".join([
            "/* Generated by fmus/build/controller_table.py: do not edit. */", '#include "usvc_model.h"', "",
            f"{prototype} {{", *lines, "}", ""]),
    }


def c_files(with_model_glue: bool = False) -> dict[str, str]:
    """{file name: text} of the generated C: usvc_parameters.{h,c}, and with_model_glue usvc_model.{h,c}."""
    table = variables()
    files = {"usvc_parameters.h": header(table, presets(table), library_constants()),
             "usvc_parameters.c": source(table, presets(table)), **controller_settings.c_files(table)}
    if with_model_glue:
        files.update(model_glue(table))
    return files


def write_c(out: Path) -> list[Path]:
    """Write out/usvc_parameters.{h,c} and out/usvc_settings.{h,c}; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, text in c_files().items():
        paths.append(out / name)
        paths[-1].write_text(text)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="directory for usvc_parameters.{h,c} and usvc_settings.{h,c}")
    args = parser.parse_args(argv)
    for path in write_c(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
