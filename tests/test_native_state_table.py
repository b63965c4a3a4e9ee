"""The C controller's generic state routine (fmus/c/models/USVController/state_table.c) on a
table built here: sizes, the order of a save, a restore's round trip, every check at its edges,
and the name of a refused value with the path of its parts.

The table is a ctypes copy of usvc_state_field (state_table.h; the enums are read from the
header, so their order cannot drift); a copy out of step with the header fails these tests.
"""
import ctypes
import math
import re

import numpy as np
import pytest

from fmus.build import controller_core as nc

HEADER = (nc.MODEL_DIR / "state_table.h").read_text()


def enum(name: str) -> dict[str, int]:
    """{member without USVC_STATE_: value} of the typedef enum `name` in state_table.h."""
    body = re.search(r"typedef enum \{([^}]*)\} " + name + ";", HEADER).group(1)
    body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
    return {member: i for i, member in enumerate(re.findall(r"USVC_STATE_(\w+)", body))}


TYPE, CHECK = enum("usvc_state_type"), enum("usvc_state_check")
LENGTH = ctypes.CFUNCTYPE(ctypes.c_size_t, ctypes.c_void_p)
PRESENT = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)
GET = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)
SET = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_double)


class Table(ctypes.Structure):
    pass


class Field(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("offset", ctypes.c_size_t), ("count", ctypes.c_size_t),
                ("check", ctypes.c_int), ("type", ctypes.c_int), ("indirect", ctypes.c_int), ("length", LENGTH),
                ("lo", ctypes.c_double), ("hi", ctypes.c_double), ("lo_at", ctypes.c_size_t),
                ("hi_at", ctypes.c_size_t), ("table", ctypes.POINTER(Table)), ("present", PRESENT), ("get", GET),
                ("set", SET)]


Table._fields_ = [("fields", ctypes.POINTER(Field)), ("n", ctypes.c_size_t)]


class Part(ctypes.Structure):
    _fields_ = [("flag", ctypes.c_int), ("weight", ctypes.c_double)]


class Component(ctypes.Structure):
    _fields_ = [("x", ctypes.c_double * 3), ("n", ctypes.c_int), ("counts", ctypes.c_long * 2),
                ("values", ctypes.POINTER(ctypes.c_double)), ("lo", ctypes.c_double), ("hi", ctypes.c_double),
                ("bounded", ctypes.c_double), ("part", Part), ("on", ctypes.c_int), ("hidden", ctypes.c_double),
                ("half", ctypes.c_double), ("total", ctypes.c_double)]


def component(pointer) -> Component:
    return ctypes.cast(pointer, ctypes.POINTER(Component)).contents


def field(name, count=1, check="FINITE", struct=Component, **options) -> Field:
    """A line for member `name` of `struct` (a ctypes.Structure), as USVC_STATE_FIELD writes one."""
    f = Field(name=name.encode(), offset=getattr(struct, name).offset, count=count, check=CHECK[check])
    for key, value in options.items():
        setattr(f, key, TYPE[value] if key == "type" else value)
    return f


def table(*fields) -> Table:
    return Table((Field * len(fields))(*fields), len(fields))  # the Table keeps its array alive (ctypes)


def halve(c, v):
    component(c).half = v / 2.0


def add_one(c, v):
    component(c).total = v + 1.0


# referenced for the module's life, as the tables that point to them
CALLBACKS = dict(values_length=LENGTH(lambda c: component(c).n), hidden_present=PRESENT(lambda c: component(c).on),
                 half_get=GET(lambda c: 2.0 * component(c).half), half_set=SET(halve), total_set=SET(add_one))
PART = table(field("flag", check="FLAG", type="INT", struct=Part),
             field("weight", check="BOUNDED", lo=0.0, hi=1.0, struct=Part))
TABLE = table(
    field("x", 3),
    field("n", check="COUNT", type="INT"),
    field("counts", 2, check="COUNT", type="LONG"),
    field("values", 0, check="ANY", indirect=1, length=CALLBACKS["values_length"]),
    field("bounded", check="BOUNDED_BY", lo_at=Component.lo.offset, hi_at=Component.hi.offset),
    Field(name=b"part", offset=Component.part.offset, table=ctypes.pointer(PART)),
    field("hidden", check="NONNEGATIVE", present=CALLBACKS["hidden_present"]),
    field("half", check="POSITIVE", get=CALLBACKS["half_get"], set=CALLBACKS["half_set"]),
    field("total", set=CALLBACKS["total_set"]),
)
# the values of the state of `make()`, in the table's order, each with its field's name
LAYOUT = [("x", 0.5), ("x", -1.0), ("x", 2.0), ("n", 2.0), ("counts", 7.0), ("counts", 8.0), ("values", 3.25),
          ("values", math.nan), ("bounded", 1.5), ("part flag", 1.0), ("part weight", 0.25), ("hidden", 4.0),
          ("half", 6.0), ("total", 9.0)]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    lib = nc.Core(nc.ensure_shared_library(tmp_path_factory.getbasetemp().parent / "native-core")).lib
    lib.usvc_state_table_size.restype = ctypes.c_size_t
    lib.usvc_state_table_size.argtypes = [ctypes.POINTER(Table), ctypes.c_void_p]
    lib.usvc_state_table_save.argtypes = [ctypes.POINTER(Table), ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
    lib.usvc_state_table_check.argtypes = [ctypes.POINTER(Table), ctypes.c_void_p, ctypes.POINTER(ctypes.c_double),
                                           ctypes.c_char_p, ctypes.c_size_t]
    lib.usvc_state_table_restore.argtypes = [ctypes.POINTER(Table), ctypes.c_void_p, ctypes.POINTER(ctypes.c_double)]
    return lib


def make(on=1, blank=False):
    """A component whose state is LAYOUT (blank: zeros, with the same parameters n, lo, hi, on)."""
    values = (ctypes.c_double * 2)(*([0.0, 0.0] if blank else [3.25, math.nan]))
    c = Component(n=2, values=ctypes.cast(values, ctypes.POINTER(ctypes.c_double)), lo=1.0, hi=2.0, on=on)
    if not blank:
        c.x[:] = [0.5, -1.0, 2.0]
        c.counts[:] = [7, 8]
        c.bounded, c.part.flag, c.part.weight, c.hidden, c.half, c.total = 1.5, 1, 0.25, 4.0, 3.0, 9.0
    return c, values


def save(lib, c) -> list[float]:
    state = (ctypes.c_double * lib.usvc_state_table_size(TABLE, ctypes.byref(c)))()
    lib.usvc_state_table_save(TABLE, ctypes.byref(c), state)
    return list(state)


def check(lib, c, state, size=96):
    """(0 or -1, the name written)."""
    name = ctypes.create_string_buffer(b"\xff" * size, size)
    result = lib.usvc_state_table_check(TABLE, ctypes.byref(c), (ctypes.c_double * len(state))(*state), name, size)
    return result, name.value.decode()


def test_the_size_and_the_save_follow_the_table_its_lengths_and_conditions(lib):
    c, _ = make()
    saved = save(lib, c)
    np.testing.assert_array_equal(saved, [v for _, v in LAYOUT])
    off, _ = make(on=0)
    np.testing.assert_array_equal(save(lib, off), saved[:11] + saved[12:])  # a false condition: left out
    c.n = 1  # the values' length, itself a field
    np.testing.assert_array_equal(save(lib, c), saved[:3] + [1.0] + saved[4:7] + saved[8:])


def test_a_restore_puts_every_value_back_through_its_member_or_setter(lib):
    c, _ = make()
    saved = save(lib, c)
    assert check(lib, c, saved) == (0, "")
    blank, values = make(blank=True)
    lib.usvc_state_table_restore(TABLE, ctypes.byref(blank), (ctypes.c_double * len(saved))(*saved))
    assert list(blank.x) == [0.5, -1.0, 2.0] and blank.n == 2 and list(blank.counts) == [7, 8]
    assert values[0] == 3.25 and math.isnan(values[1]) and blank.bounded == 1.5
    assert (blank.part.flag, blank.part.weight, blank.hidden, blank.half) == (1, 0.25, 4.0, 3.0)
    assert blank.total == 10.0  # by its setter
    np.testing.assert_array_equal(save(lib, blank), saved[:-1] + [10.0])


INT_MAX = float(2 ** (8 * ctypes.sizeof(ctypes.c_int) - 1) - 1)
LONG_COUNT_MAX = min(2.0 ** 53, float(2 ** (8 * ctypes.sizeof(ctypes.c_long) - 1) - 1))


@pytest.mark.parametrize("index, value, admissible", [
    (0, math.inf, False), (0, math.nan, False), (0, -1e308, True),  # FINITE
    (3, INT_MAX, True), (3, INT_MAX + 1, False), (3, 1.5, False), (3, -1.0, False),  # an int's COUNT
    (4, LONG_COUNT_MAX, True), (4, LONG_COUNT_MAX * 2, False), (5, 1e300, False),  # a long's COUNT
    (6, math.nan, True), (6, -math.inf, False),  # ANY
    (8, 1.0, True), (8, 2.0, True), (8, 0.999, False), (8, 2.001, False), (8, math.nan, False),  # BOUNDED_BY lo, hi
    (9, 0.0, True), (9, 0.5, False), (9, -1.0, False),  # FLAG
    (10, 0.0, True), (10, 1.0, True), (10, 1.0 + 1e-15, False), (10, -1e-300, False),  # BOUNDED [0, 1]
    (11, 0.0, True), (11, -0.0, True), (11, -1e-300, False), (11, math.inf, False),  # NONNEGATIVE
    (12, 1e-300, True), (12, 0.0, False), (12, math.nan, False),  # POSITIVE
])
def test_every_check_at_its_edges_names_the_field_with_its_parts(lib, index, value, admissible):
    c, _ = make()
    state = save(lib, c)
    state[index] = value
    result, name = check(lib, c, state)
    assert (result, name) == ((0, "") if admissible else (-1, LAYOUT[index][0]))
    np.testing.assert_array_equal(save(lib, c), [v for _, v in LAYOUT])  # a check changes nothing


def test_a_name_longer_than_its_buffer_is_cut_and_terminated(lib):
    c, _ = make()
    state = save(lib, c)
    state[10] = 2.0  # part weight
    assert check(lib, c, state, size=7) == (-1, "part w")
    assert check(lib, c, state, size=1) == (-1, "")
