"""Write the mission library's waypoint files (t,x,y CSV; controller `trajectory_kind = "waypoints"`).

    python scenarios/missions/generate.py      # rewrites scenarios/missions/*.csv

Each mission is a path of straight legs and circular arcs (or a closed curve) travelled at a
speed profile, sampled every SAMPLE_TIME s; the controller lays a quintic spline through the
rows (controller/trajectory.py). Lengths are in ship lengths L = 1.255 m (CyberShip II, whose
diagonal simplification is the paper's Table 1); every path starts at (0, 0) heading along +x
(the vessel starts at rest at (-1, 0): the transition process of eq. 7-9 takes it there) and
lasts DURATION s, a little beyond the scenario's stop_time.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

SHIP_LENGTH = 1.255  # m, CyberShip II
SPEED = 0.5  # m/s, the cruise speed of every mission but the speed change and station keeping
LOITER_SPEED = 0.25  # m/s, station keeping
SAMPLE_TIME = 1.0  # s between waypoints
DURATION = 160.0  # s of every mission (the scenario stops at 150 s)
HERE = Path(__file__).resolve().parent


def legs_and_arcs(segments, s):
    """(x, y) at arc lengths s (m) along a path from (0, 0) heading +x; segments: ("line", length)
    or ("arc", radius, angle) with angle > 0 turning left (rad); the last segment extends."""
    x = y = heading = 0.0
    starts, total = [], 0.0
    for seg in segments:
        starts.append((total, x, y, heading, seg))
        if seg[0] == "line":
            length = seg[1]
            x, y = x + length * math.cos(heading), y + length * math.sin(heading)
        else:
            radius, angle = seg[1], seg[2]
            length = radius * abs(angle)
            side = math.copysign(1.0, angle)
            cx, cy = x - side * radius * math.sin(heading), y + side * radius * math.cos(heading)
            heading += angle
            x, y = cx + side * radius * math.sin(heading), cy - side * radius * math.cos(heading)
        total += length
    out = np.empty((len(s), 2))
    for i, si in enumerate(s):
        s0, x0, y0, h0, seg = next(item for item in reversed(starts) if item[0] <= si)
        d = si - s0
        if seg[0] == "line":
            out[i] = x0 + d * math.cos(h0), y0 + d * math.sin(h0)
        else:
            radius, side = seg[1], math.copysign(1.0, seg[2])
            cx, cy = x0 - side * radius * math.sin(h0), y0 + side * radius * math.cos(h0)
            h = h0 + side * d / radius
            out[i] = cx + side * radius * math.sin(h), cy - side * radius * math.cos(h)
    return out


def lawnmower(t):
    """Survey lines 12 m long joined by U-turns of radius 1.6, 3.2 and 4.8 L, alternately left and right."""
    segments = [("line", 12.0)]
    for k, radius in enumerate((1.6, 3.2, 4.8, 1.6)):
        segments += [("arc", radius * SHIP_LENGTH, math.pi * (1 if k % 2 == 0 else -1)), ("line", 12.0)]
    return legs_and_arcs(segments, SPEED * t)


def circle(radius_lengths):
    """A circle of the given radius (ship lengths), entered along +x and turning left."""
    radius = radius_lengths * SHIP_LENGTH
    return lambda t: legs_and_arcs([("line", 3.0), ("arc", radius, 20 * math.pi)], SPEED * t)


def figure_eight(t):
    """Two lobes of radius 4 L (a Gerono lemniscate scaled by arc length is not needed: two circles)."""
    radius = 4.0 * SHIP_LENGTH
    return legs_and_arcs([("line", 3.0), ("arc", radius, 2 * math.pi), ("arc", radius, -2 * math.pi),
                          ("arc", radius, 2 * math.pi), ("arc", radius, -2 * math.pi)], SPEED * t)


def speed_change(t):
    """A straight line at 30 deg; the speed 0.3 m/s, raised to 0.8 m/s over 60-80 s, lowered to 0.4 m/s
    over 110-125 s (cosine ramps: the acceleration is continuous)."""
    def ramp(t, t0, t1):
        return np.where(t <= t0, 0.0, np.where(t >= t1, 1.0, 0.5 - 0.5 * np.cos(math.pi * (t - t0) / (t1 - t0))))
    speed = 0.3 + 0.5 * ramp(t, 60.0, 80.0) - 0.4 * ramp(t, 110.0, 125.0)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    heading = math.radians(30.0)
    return np.column_stack([s * math.cos(heading), s * math.sin(heading)])


def station_keeping(t):
    """Keep station at (0, 2 L): an underactuated vessel cannot hold a point against the paper's
    disturbance, a force fixed in the body frame with a lateral part (the sway bias, 1 N, would need a
    sway thrust), so it loiters: a circle of radius 2 L around the station at 0.25 m/s."""
    radius = 2.0 * SHIP_LENGTH
    return legs_and_arcs([("arc", radius, 20 * math.pi)], LOITER_SPEED * t)


def case1(t):
    """The paper's Case I: x_R = 0.6 t, y_R = 0.3 x_R + 4."""
    return np.column_stack([0.6 * t, 0.18 * t + 4.0])


def case2(t):
    """The paper's Case II: x_R = 0.5 t, y_R = 10 sin(0.1 x_R) + 2."""
    return np.column_stack([0.5 * t, 10.0 * np.sin(0.05 * t) + 2.0])


MISSIONS = {
    "lawnmower": lawnmower,
    "circle_3L": circle(3.0),
    "circle_8L": circle(8.0),
    "circle_15L": circle(15.0),
    "figure_eight": figure_eight,
    "speed_change": speed_change,
    "station_keeping": station_keeping,
    "paper_line": case1,
    "paper_sine": case2,
}


def write(name: str, folder: Path = HERE) -> Path:
    """Write mission `name` as folder/<name>.csv; return the path."""
    t = np.arange(0.0, DURATION + SAMPLE_TIME / 2, SAMPLE_TIME)
    xy = MISSIONS[name](t)
    path = folder / f"{name}.csv"
    with path.open("w") as fh:
        fh.write("t,x,y\n")
        for ti, (x, y) in zip(t, xy):
            fh.write(f"{ti:g},{x:.6f},{y:.6f}\n")
    return path


if __name__ == "__main__":
    for mission in MISSIONS:
        print(write(mission))
