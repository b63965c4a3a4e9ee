"""The NDO of eq. 11 (sign of eq. 10), exactly discretised."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.observer import DisturbanceObserver, ObserverSettings
from controller.vessel import VesselParams, dynamics

P = VesselParams()
L = np.array([3.0, 3.0, 3.0])


def _run(tau_d, h, T, printed_sign=False):
    """Nominal vessel under tau_d(t) and a known input that keeps it turning gently (held per sample).

    Returns the sample times and the estimate errors tau_d - tau_d_hat (n, 3).
    """
    chi = np.array([0.0, 0.0, 0.0, 0.5, 0.0, 0.0])
    obs = DisturbanceObserver(ObserverSettings(P, L, printed_sign), h, chi[3:])
    errors, times = [], []
    for k in range(int(round(T / h))):
        t = k * h
        d = tau_d(t)
        tau = np.array([10.0 - d[0], 0.1 - d[2] - 2.0 * chi[5]])
        errors.append(d - obs.estimate(chi[3:]))
        times.append(t)
        obs.hold(chi[3:], np.array([tau[0], 0.0, tau[1]]))
        chi = solve_ivp(lambda s, x: dynamics(x, tau, P, tau_d(s)), (t, t + h), chi, rtol=1e-10, atol=1e-10).y[:, -1]
    return np.array(times), np.array(errors)


def test_constant_disturbance_error_decays_at_the_designed_rate():
    tau_d = lambda t: np.array([5.0, 1.0, 5.0])  # noqa: E731
    times, err = _run(tau_d, 0.01, 3.0)
    for i in (10, 100, 200, 300 - 1):
        np.testing.assert_allclose(err[i], err[0] * np.exp(-L * times[i]), rtol=0.02, atol=1e-3)


def test_paper_disturbance_error_stays_bounded_and_small():
    tau_d = lambda t: np.array([5 + 5 * np.sin(0.2 * t), 1 + np.sin(0.2 * t), 5 + 5 * np.sin(0.2 * t)])  # noqa: E731
    times, err = _run(tau_d, 0.1, 40.0)
    late = np.abs(err[times > 5.0]).max(axis=0)
    # first-order filter at 0.2 rad/s with bandwidth 3 rad/s: |error| ~ amp * 0.2 / 3
    assert np.all(late < [0.5, 0.1, 0.5])


def test_printed_sign_of_eq_11_biases_the_estimate():
    tau_d = lambda t: np.array([5.0, 1.0, 5.0])  # noqa: E731
    _, good = _run(tau_d, 0.1, 10.0)
    _, bad = _run(tau_d, 0.1, 10.0, printed_sign=True)
    assert np.abs(bad[-20:]).max() > 5 * np.abs(good[-20:]).max() + 0.1


@pytest.mark.parametrize("h", [0.01, 0.5, 5.0])
def test_discretisation_is_stable_for_any_sample_time(h):
    obs = DisturbanceObserver(ObserverSettings(P, L, False), h, np.zeros(3))
    assert np.all((obs.decay > 0) & (obs.decay < 1))
    nu, tau3 = np.array([0.6, 0.05, 0.1]), np.array([10.0, 0.0, 2.0])
    for _ in range(int(20 / h) + 10):
        obs.estimate(nu)
        obs.hold(nu, tau3)
    # with nu held constant the estimate settles at tau_d = M nu_dot + C nu + D nu - tau with nu_dot = 0
    np.testing.assert_allclose(obs.estimate(nu), P.C(nu) @ nu + P.D @ nu - tau3, atol=1e-6)
