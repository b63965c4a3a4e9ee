"""The waypoint file as both controllers read it: controller/trajectory.py (Python's csv module) and
the native reader (fmus/c/models/USVController/spline.c) accept the same files, find the same
waypoints in them, and refuse the same ones with the same message: quoted fields, a byte-order
mark, blanks, CRLF, extra or missing fields, bytes that are not UTF-8."""
from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np
import pytest
from fmu_support import isolated

from controller import trajectory as tr
from fmus.build import controller_core as nc

BUILD = Path(__file__).resolve().parents[1] / "build" / "fmus"

ROWS = [(float(i), 0.5 * i, 3.0 * np.sin(0.3 * i)) for i in range(8)]


def rows(fmt: str = "{},{},{}", eol: str = "\n") -> str:
    return "".join(fmt.format(*row) + eol for row in ROWS)


FILES = {  # name: (bytes of the file, accepted)
    "plain": ("t,x,y\n" + rows(), True),
    "quoted numbers": ('"t","x","y"\n' + rows('"{}","{}","{}"'), True),
    "quoted, text after the quote": ("t,x,y\n" + rows('"{}" ,{},{}'), True),
    "doubled quote": ("t,x,y\n" + rows('"{}""",{},{}'), False),
    "quoted comma": ("t,x,y\n" + rows('"{},{}",{}'), False),
    "blank before a quote": ("t,x,y\n" + rows(' "{}",{},{}'), False),
    "quote inside a field": ("t,x,y\n" + rows('{}"",{},{}'), False),
    "byte-order mark": ("\ufefft,x,y\n" + rows(), True),
    "CRLF and blanks": ("t , x ,y\r\n" + rows("{} ,\t{}, {}", "\r\n") + "\r\n", True),
    "extra field": ("t,x,y\n" + rows("{},{},{},0"), False),
    "extra header field": ("t,x,y,z\n" + rows(), False),
    "missing field": ("t,x,y\n" + rows("{},{}"), False),
    "empty field": ("t,x,y\n" + rows("{},,{}"), False),
    "latin-1 byte": ("t,x,y\n" + rows() + "8,\xe9,0\n", False),
    "quoted header only": ('"t,x,y"\n' + rows(), False),
}


def _native(core, path):
    """(message, evaluate) of the native reader on `path`: ('', t -> (4, 2)) if it accepts it."""
    class Spline(ctypes.Structure):
        _fields_ = [("n", ctypes.c_int), ("knots", ctypes.c_void_p), ("coef", ctypes.c_void_p * 4),
                    ("t_start", ctypes.c_double), ("t_end", ctypes.c_double)]

    spline, message = Spline(), ctypes.create_string_buffer(512)
    if core.lib.usvc_spline_from_csv(ctypes.byref(spline), str(path).encode(), message, 512) != 0:
        return message.value.decode(), None
    samples = []
    for t in np.linspace(-1.0, 8.0, 37):
        out = (ctypes.c_double * 8)()
        core.lib.usvc_spline_evaluate(ctypes.byref(spline), ctypes.c_double(t), out)
        samples.append(np.array(out[:]).reshape(4, 2))
    core.lib.usvc_spline_free(ctypes.byref(spline))
    return "", np.array(samples)


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    return nc.Core(nc.ensure_shared_library(tmp_path_factory.getbasetemp().parent / "native-core"))


@pytest.mark.parametrize("name", FILES)
def test_both_readers_accept_and_refuse_the_same_waypoint_files(core, tmp_path, name):
    text, accepted = FILES[name]
    path = tmp_path / "route.csv"
    path.write_bytes(text.encode("latin-1" if name == "latin-1 byte" else "utf-8"))
    native_message, native = _native(core, path)
    try:
        python = tr.waypoints_from_csv(path)
        python_message = ""
    except ValueError as exc:
        python, python_message = None, str(exc)
    assert native_message == python_message
    assert (python_message == "") == accepted, python_message
    if accepted:
        expected = np.array([python.evaluate(t) for t in np.linspace(-1.0, 8.0, 37)])
        np.testing.assert_allclose(native, expected, rtol=0, atol=1e-9)
        plain = tr.waypoints_from_csv(_write(tmp_path / "plain.csv", FILES["plain"][0]))
        np.testing.assert_array_equal(expected, [plain.evaluate(t) for t in np.linspace(-1.0, 8.0, 37)])


def _write(path, text):
    path.write_text(text)
    return path


def _refusal_of_a_fifo(fmu: str, folder: str) -> list[str]:
    """The messages with which the controller FMU `fmu` refuses a FIFO (no writer) as trajectory_file
    (the native FMU at initialisation, the Python one at its first step, where it reads the file)."""
    from fmpy.fmi1 import FMICallException

    from orchestrator.fmi import Instance
    os.chdir(folder)
    c = Instance(fmu, "fifo")
    try:
        with pytest.raises(FMICallException):
            c.initialize(trajectory_kind="waypoints", trajectory_file="route.csv")
            c.step(0.0, 0.1)
        return [text for _, text in c.messages]
    finally:
        c.close()


@pytest.mark.parametrize("kind", ["python", "native"])
def test_a_fifo_named_as_waypoint_file_is_refused_by_both_controller_fmus_without_blocking(tmp_path, kind):
    """Opening a FIFO that has no writer blocks for ever: both FMUs find the name (relative: in the
    working directory), then refuse what they opened without reading from it."""
    from fmus.build.python import ensure_built as ensure_python_built
    from fmus.build.native import ensure_built
    fmu = (ensure_python_built(BUILD, ["USVController"])["USVController"] if kind == "python"
           else ensure_built(BUILD / "native", ["USVController"], versions=(2,))["USVController", 2])
    os.mkfifo(tmp_path / "route.csv")
    messages = isolated(_refusal_of_a_fifo, str(fmu), str(tmp_path), hang=60.0)
    assert any("route.csv" in m and "is not a file (a folder?); give a CSV of t,x,y rows" in m for m in messages), messages


def _reader_refusals(core, paths) -> list[tuple[str, str]]:
    """(Python's message, C's message) of the two readers on each path."""
    out = []
    for path in paths:
        with pytest.raises(ValueError) as python:
            tr.waypoints_from_csv(path)
        out.append((str(python.value), _native(core, path)[0]))
    return out


def test_both_readers_refuse_what_is_not_a_regular_file_without_reading_it(core, tmp_path):
    """The readers open without blocking and check what they opened (a FIFO put in the file's place
    after a check is refused too): a FIFO without writer, a device that never ends, a folder."""
    os.mkfifo(tmp_path / "route.csv")
    paths = [str(tmp_path / "route.csv"), "/dev/zero", str(tmp_path)]
    for path, (python, native) in zip(paths, isolated(_reader_refusals, core, paths, hang=60.0)):
        assert python == native == f"trajectory_file = '{path}' is not a file (a folder?); give a CSV of t,x,y rows"


@pytest.mark.parametrize("kind", ["python", "native"])
def test_both_controller_fmus_hold_a_trajectory_file_of_4095_bytes_and_refuse_a_longer_one_when_set(kind):
    """The declaration's bytes of a String (fmus/models/usv_controller.py): the native FMU's instance
    holds them, and the Python FMU refuses the same longer value at the same call."""
    from fmpy.fmi1 import FMICallException

    from fmus.build.native import ensure_built
    from fmus.build.python import ensure_built as ensure_python_built
    from orchestrator.fmi import Instance
    fmu = (ensure_python_built(BUILD, ["USVController"])["USVController"] if kind == "python"
           else ensure_built(BUILD / "native", ["USVController"], versions=(2,))["USVController", 2])
    c = Instance(str(fmu), "long")
    try:
        c.slave.setupExperiment(startTime=0.0)
        c.slave.enterInitializationMode()
        c.set(trajectory_file="a" * 4095)
        assert c.get("trajectory_file") == ["a" * 4095]
        try:
            c.set(trajectory_file="b" * 4096)
        except FMICallException:
            pass  # the native FMU answers Error; the Python one (pythonfmu 0.7) OK, with the error logged
        assert any("the value has 4096 bytes, more than the 4095 this variable holds" in m for _, m in c.messages)
        assert c.get("trajectory_file") == ["a" * 4095]
    finally:
        c.close()
