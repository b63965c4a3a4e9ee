"""Reference trajectories with derivatives up to third order."""
import numpy as np
import pytest

from controller import trajectory as tr


def _fd_check(traj, t, h=1e-4, rtol=1e-6):
    """Each derivative row agrees with a central difference of the row above."""
    d = traj.evaluate(t)
    for n in range(3):
        fd = (traj.evaluate(t + h)[n] - traj.evaluate(t - h)[n]) / (2 * h)
        np.testing.assert_allclose(d[n + 1], fd, rtol=rtol, atol=rtol * max(1.0, np.abs(d[n + 1]).max()))


def test_line_is_the_papers_case_1():
    traj = tr.line(0.6, 0.3, 4.0)
    d = traj.evaluate(10.0)
    np.testing.assert_allclose(d[0], [6.0, 0.3 * 6.0 + 4.0])
    _fd_check(traj, 10.0)


def test_sine_is_the_papers_case_2():
    traj = tr.sine(0.5, 10.0, 0.1, 2.0)
    d = traj.evaluate(37.0)
    np.testing.assert_allclose(d[0], [18.5, 10 * np.sin(0.1 * 18.5) + 2.0])
    assert d.shape == (4, 2)
    for t in (0.0, 13.0, 37.0, 120.0):
        _fd_check(traj, t)


def test_waypoint_spline_interpolates_and_has_continuous_jerk():
    t = np.linspace(0, 20, 9)
    x, y = 0.5 * t, 3 * np.sin(0.2 * t)
    traj = tr.waypoints(t, x, y)
    for ti, xi, yi in zip(t[1:-1], x[1:-1], y[1:-1]):
        np.testing.assert_allclose(traj.evaluate(ti)[0], [xi, yi], atol=1e-12)
    _fd_check(traj, 7.3, h=1e-4, rtol=1e-5)
    knot = t[4]
    jerk_left, jerk_right = traj.evaluate(knot - 1e-9)[3], traj.evaluate(knot + 1e-9)[3]
    np.testing.assert_allclose(jerk_left, jerk_right, atol=1e-6)


def test_waypoints_hold_the_end_point_outside_their_times():
    t = np.arange(7.0)
    traj = tr.waypoints(t, t, 2 * t)
    np.testing.assert_allclose(traj.evaluate(100.0), [[6.0, 12.0], [0, 0], [0, 0], [0, 0]])


@pytest.mark.parametrize("rows, message", [
    ([(0, 0, 0), (1, 1, 0), (1, 2, 0), (3, 3, 0), (4, 4, 0), (5, 5, 0)], "row 2"),
    ([(0, 0, 0), (2, 1, 0), (1, 2, 0), (3, 3, 0), (4, 4, 0), (5, 5, 0)], "row 2"),
    ([(0, 0, 0), (1, 1, 0), (2, 2, 0), (3, float("nan"), 0), (4, 4, 0), (5, 5, 0)], "row 3"),
    ([(0, 0, 0), (1, 1, 0), (2, 2, 0)], "at least 6"),
])
def test_bad_waypoints_name_the_wrong_row(rows, message):
    t, x, y = np.array(rows, dtype=float).T
    with pytest.raises(ValueError, match=message):
        tr.waypoints(t, x, y)


def test_waypoints_from_csv(tmp_path):
    path = tmp_path / "wp.csv"
    path.write_text("t,x,y\n" + "".join(f"{t},{0.5 * t},{0.1 * t * t}\n" for t in range(8)))
    traj = tr.waypoints_from_csv(path)
    np.testing.assert_allclose(traj.evaluate(3.0)[0], [1.5, 0.9], atol=1e-12)


@pytest.mark.parametrize("text, message", [
    ("t,x\n0,1\n", "expected exactly t,x,y"),
    ("t,x,y\n0,1,abc\n", "data row 0"),
    ("t,x,y\n", "no waypoint rows"),
])
def test_bad_csv_is_explained(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        tr.waypoints_from_csv(path)
