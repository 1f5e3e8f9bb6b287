"""The constant-velocity filters' steady-state mode (onboard/estimation.py)."""

import numpy as np

from flipperctl.onboard.estimation import ConstantVelocityFilter, EstimatorConfig


def _pair(n: int, std: float, accel: float) -> tuple[ConstantVelocityFilter, ConstantVelocityFilter]:
    fast = ConstantVelocityFilter(n, 0.05, std, accel)
    full = ConstantVelocityFilter(n, 0.05, std, accel)
    full.STEADY_TOL = -1.0  # never switches: the full predict/update every step
    return fast, full


def test_steady_state_filter_matches_the_full_filter_and_resets_to_full():
    c = EstimatorConfig()
    for n, std, accel in [(4, c.flipper_encoder_std, c.flipper_accel_std), (2, c.track_position_std, c.track_accel_std)]:
        fast, full = _pair(n, std, accel)
        rng = np.random.default_rng(1)
        switched_at = None
        for k in range(600):  # 30 s at 20 Hz of moving channels
            z = np.sin(0.05 * k * np.arange(1, n + 1)) + rng.normal(0.0, std, n)
            (p1, v1), (p2, v2) = fast.update(z), full.update(z)
            if fast.steady and switched_at is None:
                switched_at = k
            np.testing.assert_allclose(p1, p2, rtol=0, atol=1e-9)
            np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-8)
        assert switched_at is not None and switched_at < 40, switched_at  # within 2 s
        assert not full.steady
        # A reset (new episode, or re-arming on the robot) starts from a wide
        # covariance again, which the steady-state gain would not reflect.
        fast.reset(np.zeros(n))
        assert not fast.steady
        full.reset(np.zeros(n))
        for k in range(5):
            z = np.full(n, 0.3)
            np.testing.assert_allclose(fast.update(z)[1], full.update(z)[1], atol=1e-12)
