"""Flatness (eq. 6) with the exact r_dot_R, heading hold and unwrapping."""
import numpy as np
import pytest

from controller import trajectory as tr
from controller.flatness import reference
from controller.vessel import VesselParams

P = VesselParams()
CASES = {"line": tr.line(0.6, 0.3, 4.0), "sine": tr.sine(0.5, 10.0, 0.1, 2.0)}


def _reference_at(traj, t):
    chi, tau = reference(traj.evaluate(t), P, 0.0)
    return chi, tau


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("t", [3.0, 17.0, 41.0, 66.0])
def test_reference_satisfies_nominal_surge_and_yaw_equations(name, t):
    traj = CASES[name]
    h = 1e-4
    chi, tau = _reference_at(traj, t)
    chi_dot = (_reference_at(traj, t + h)[0] - _reference_at(traj, t - h)[0]) / (2 * h)
    _, _, psi, u, v, r = chi
    surge = P.m11 * chi_dot[3] - P.m22 * v * r + P.d11 * u - tau[0]
    yaw = P.m33 * chi_dot[5] - (P.m11 - P.m22) * u * v + P.d33 * r - tau[1]
    assert abs(surge) < 1e-8 and abs(yaw) < 1e-8
    # kinematics: the reference moves along the trajectory with v_R = 0
    np.testing.assert_allclose(chi_dot[:3], [u * np.cos(psi), u * np.sin(psi), r], atol=1e-8)


def test_exact_r_dot_agrees_with_finite_difference_and_printed_formula_does_not():
    traj = CASES["sine"]
    t, h = 23.0, 1e-5
    r_fd = (_reference_at(traj, t + h)[0][5] - _reference_at(traj, t - h)[0][5]) / (2 * h)
    _, tau = _reference_at(traj, t)
    r = _reference_at(traj, t)[0][5]
    r_dot = (tau[1] - P.d33 * r) / P.m33
    assert abs(r_dot - r_fd) < 1e-8
    (_, _), (xd, yd), (xdd, ydd), _ = traj.evaluate(t)
    s2 = xd * xd + yd * yd
    cross = ydd * xd - xdd * yd
    printed = (cross * s2 - 2 * (xd * xdd + yd * ydd) * cross) / s2**2
    assert abs(printed - r_fd) > 100 * abs(r_dot - r_fd) + 1e-6


def test_heading_is_held_at_zero_speed():
    derivs = np.array([[1.0, 2.0], [0.0, 0.0], [0.3, 0.4], [0.0, 0.0]])
    chi, tau = reference(derivs, P, 0.7)
    assert chi[2] == 0.7 and chi[3] == 0.0 and chi[5] == 0.0
    np.testing.assert_allclose(tau, [P.m11 * (0.3 * np.cos(0.7) + 0.4 * np.sin(0.7)), 0.0])


def test_heading_is_unwrapped_next_to_the_previous_one():
    derivs = np.array([[0.0, 0.0], [np.cos(0.2), np.sin(0.2)], [0, 0], [0, 0]])
    chi, _ = reference(derivs, P, 2 * np.pi + 0.1)
    assert chi[2] == pytest.approx(2 * np.pi + 0.2)
