"""Han's tracking differentiator (eq. 7-8) and the latched switch of eq. 9."""
import numpy as np
import pytest

from controller.transition import Switch, TrackingDifferentiator, TransitionSettings, fhan


@pytest.mark.parametrize("k_r, dt", [(0.5, 0.1), (2.0, 0.05), (0.5, 0.5)])
def test_reaches_fixed_target_from_rest_without_overshoot(k_r, dt):
    """No overshoot beyond fhan's linear zone d = k_r dt^2 (the resolution of the discrete synthesis)."""
    d = k_r * dt * dt
    target = np.array([5.0, -3.0])
    td = TrackingDifferentiator(TransitionSettings(k_r, 1.0), [0.0, 0.0], dt)
    rows = np.array([td.step(target) for _ in range(int(40 / dt))])
    x1, u_f = rows[:, 0], rows[:, 2]
    assert np.all(np.abs(u_f) <= k_r + 1e-12)
    assert np.all(x1[:, 0] <= target[0] + d) and np.all(x1[:, 1] >= target[1] - d)
    np.testing.assert_allclose(td.x1, target, atol=1e-6)
    np.testing.assert_allclose(td.x2, 0.0, atol=1e-6)


def test_fhan_is_time_optimal_bang_bang_far_from_target():
    assert fhan(np.array([-100.0]), np.array([0.0]), 0.5, 0.1)[0] == pytest.approx(0.5)
    assert fhan(np.array([100.0]), np.array([0.0]), 0.5, 0.1)[0] == pytest.approx(-0.5)


def test_switch_latches():
    s = Switch(TransitionSettings(0.5, 1.0))
    assert not s.update(2.5)
    assert s.update(0.9)
    assert s.update(7.0)
