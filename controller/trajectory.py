"""Reference position trajectories (x_R(t), y_R(t)) with derivatives up to third order.

Every trajectory has `evaluate(t) -> ndarray (4, 2)`: rows are position (m), velocity
(m/s), acceleration (m/s2) and jerk (m/s3) of (x, y) at time t (s).
"""
from __future__ import annotations

import csv
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import make_interp_spline

SPLINE_DEGREE = 5  # quintic: the third derivative is continuous (C4 spline)
# A waypoint file larger than this is refused before it is read (a day of 10 Hz GPS, 1e6 rows, is ~40 MB)
MAX_WAYPOINT_FILE_BYTES = 1 << 27


@dataclass(frozen=True)
class Line:
    """The paper's line (Case I): x_R = speed t, y_R = slope x_R + offset."""

    speed: float
    slope: float
    offset: float

    def evaluate(self, t: float) -> np.ndarray:
        a, k = self.speed, self.slope
        return np.array([[a * t, k * a * t + self.offset], [a, k * a], [0.0, 0.0], [0.0, 0.0]])


@dataclass(frozen=True)
class Sine:
    """The paper's sine (Case II): x_R = speed t, y_R = amplitude sin(wavenumber x_R) + offset."""

    speed: float
    amplitude: float
    wavenumber: float
    offset: float

    def evaluate(self, t: float) -> np.ndarray:
        a, amp, w = self.speed, self.amplitude, self.wavenumber
        phase = w * a * t
        s, c = np.sin(phase), np.cos(phase)
        wa = w * a
        return np.array([
            [a * t, amp * s + self.offset],
            [a, amp * wa * c],
            [0.0, -amp * wa**2 * s],
            [0.0, -amp * wa**3 * c],
        ])


class Waypoints:
    """A quintic interpolating spline through timed waypoints (scipy `make_interp_spline`).

    Outside [t[0], t[-1]] the reference holds the end point at rest.
    """

    def __init__(self, t, x, y):
        t, x, y = (np.asarray(a, dtype=float).ravel() for a in (t, x, y))
        if not (len(t) == len(x) == len(y)):
            raise ValueError(f"waypoints: t, x, y have lengths {len(t)}, {len(x)}, {len(y)}; they must be equal")
        if len(t) < SPLINE_DEGREE + 1:
            raise ValueError(
                f"waypoints: {len(t)} rows given, a quintic spline needs at least {SPLINE_DEGREE + 1}; add waypoints"
            )
        for i in range(len(t)):
            if not np.all(np.isfinite([t[i], x[i], y[i]])):
                raise ValueError(f"waypoints row {i}: (t, x, y) = ({t[i]}, {x[i]}, {y[i]}) is not finite")
            if i > 0 and t[i] <= t[i - 1]:
                raise ValueError(
                    f"waypoints row {i}: t = {t[i]} is not after row {i - 1} (t = {t[i - 1]}); "
                    "times must be strictly increasing"
                )
        self.t_start, self.t_end = float(t[0]), float(t[-1])
        spline = make_interp_spline(t, np.column_stack([x, y]), k=SPLINE_DEGREE)
        self._splines = [spline] + [spline.derivative(n) for n in (1, 2, 3)]

    def evaluate(self, t: float) -> np.ndarray:
        if t <= self.t_start or t >= self.t_end:
            out = np.zeros((4, 2))
            out[0] = self._splines[0](min(max(t, self.t_start), self.t_end))
            return out
        return np.array([s(t) for s in self._splines])


def line(speed: float, slope: float, offset: float) -> Line:
    """x_R = speed t (m/s), y_R = slope x_R + offset (m)."""
    return Line(float(speed), float(slope), float(offset))


def sine(speed: float, amplitude: float, wavenumber: float, offset: float) -> Sine:
    """x_R = speed t (m/s), y_R = amplitude sin(wavenumber x_R) + offset (m, rad/m, m)."""
    return Sine(float(speed), float(amplitude), float(wavenumber), float(offset))


def waypoints(t, x, y) -> Waypoints:
    """Spline through the rows (t_i s, x_i m, y_i m); times strictly increasing, >= 6 rows."""
    return Waypoints(t, x, y)


def waypoints_from_csv(path) -> Waypoints:
    """Waypoints from a CSV file with header `t,x,y` and one waypoint a row (UTF-8, a byte-order mark
    allowed; quoted fields as the csv module reads them); a row of other than three numbers is refused."""
    path = Path(path)
    # opened without blocking and checked as opened: a FIFO or a device put in the file's place is
    # refused before a byte is read (reading a FIFO blocks, /dev/zero never ends); as in C
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise ValueError(f"trajectory_file = '{path}' is not a file (a folder?); give a CSV of t,x,y rows")
    if info.st_size > MAX_WAYPOINT_FILE_BYTES:
        os.close(fd)
        raise ValueError(f"{path}: the file has {info.st_size} bytes, beyond the limit of {MAX_WAYPOINT_FILE_BYTES} "
                         f"bytes ({MAX_WAYPOINT_FILE_BYTES >> 20} MiB); thin the waypoints")
    # surrogateescape: a byte that is not UTF-8 fails as a field that is not a number, as in C
    with open(fd, newline="", encoding="utf-8-sig", errors="surrogateescape") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or [n.strip() for n in reader.fieldnames] != ["t", "x", "y"]:
            raise ValueError(f"{path}: the first line is not the header: expected exactly t,x,y")  # not echoed
        rows = []
        for i, row in enumerate(reader):
            try:
                if None in row:  # more fields than the header's (DictReader keeps them under None)
                    raise ValueError
                rows.append([float(row[k]) for k in reader.fieldnames])
            except (TypeError, ValueError):
                raise ValueError(f"{path}: data row {i} does not hold three numbers t,x,y") from None
    if not rows:
        raise ValueError(f"{path}: no waypoint rows after the header")
    t, x, y = np.array(rows).T
    return Waypoints(t, x, y)
