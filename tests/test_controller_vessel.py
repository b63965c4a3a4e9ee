"""Vessel model (eq. 1/5) and its Jacobians (eq. 13-14)."""
import numpy as np
import pytest

from controller.vessel import VesselParams, coriolis, dynamics, jacobians

P = VesselParams()


def test_defaults_are_table_1():
    assert (P.m11, P.m22, P.m33, P.d11, P.d22, P.d33) == (25.8, 33.8, 2.76, 12.0, 17.0, 0.5)


@pytest.mark.parametrize("name", ["m11", "m22", "m33", "d11", "d22", "d33"])
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_non_positive_coefficient_is_rejected_by_name(name, bad):
    with pytest.raises(ValueError, match=name):
        VesselParams(**{name: bad})


def test_dynamics_matches_matrix_form_of_eq_1():
    chi = np.array([1.0, -2.0, 0.7, 0.8, -0.3, 0.25])
    tau, tau_d = np.array([12.0, -3.0]), np.array([1.0, 2.0, -0.5])
    nu = chi[3:]
    psi = chi[2]
    J = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    tau3 = np.array([tau[0], 0.0, tau[1]])
    nu_dot = np.linalg.solve(P.M, tau3 + tau_d - P.C(nu) @ nu - P.D @ nu)
    np.testing.assert_allclose(dynamics(chi, tau, P, tau_d), np.concatenate([J @ nu, nu_dot]), rtol=1e-14)


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_agree_with_central_differences(seed):
    rng = np.random.default_rng(seed)
    chi = rng.normal(size=6) * [5, 5, 3, 1, 0.5, 0.5]
    tau = rng.normal(size=2) * 20
    A, B = jacobians(chi, tau, P)
    h = 1e-6
    A_fd = np.column_stack([(dynamics(chi + h * e, tau, P) - dynamics(chi - h * e, tau, P)) / (2 * h) for e in np.eye(6)])
    B_fd = np.column_stack([(dynamics(chi, tau + h * e, P) - dynamics(chi, tau - h * e, P)) / (2 * h) for e in np.eye(2)])
    scale_A, scale_B = np.abs(A_fd).max(), np.abs(B_fd).max()
    assert np.abs(A - A_fd).max() <= 1e-6 * scale_A
    assert np.abs(B - B_fd).max() <= 1e-6 * scale_B


def test_linearisation_is_rotation_invariant():
    """A(psi) = T^T A(0) T with T = diag(R(psi)^T, I): the basis of the cached terminal design."""
    chi = np.array([0.0, 0.0, 0.0, 0.6, 0.0, 0.05])
    A0, B0 = jacobians(chi, np.zeros(2), P)
    psi = 1.1
    A1, B1 = jacobians(chi + [3.0, -1.0, psi, 0, 0, 0], np.zeros(2), P)
    T = np.eye(6)
    T[:2, :2] = [[np.cos(psi), np.sin(psi)], [-np.sin(psi), np.cos(psi)]]
    np.testing.assert_allclose(A1, T.T @ A0 @ T, atol=1e-15)
    np.testing.assert_array_equal(B1, B0)


def test_coriolis_vector_is_C_times_nu():
    nu = np.array([0.7, -0.2, 0.3])
    np.testing.assert_allclose(coriolis(nu, P), P.C(nu) @ nu, rtol=1e-15)
