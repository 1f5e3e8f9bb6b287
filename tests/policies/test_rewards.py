"""Reward terms and potential-based shaping."""

import numpy as np
import pytest

from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning.rewards import PRESETS, TERMS, RewardConfig, RewardWrapper, potential
from flipperctl.sim.env import FlipperEnv


def _episode(config, steps=120, seed=0):
    env = RewardWrapper(FlipperEnv(terrain="step_up", difficulty=0.3, randomize=False), config)
    try:
        _, info0 = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(steps):
            _, r, term, trunc, info = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
            out.append((r, info, term))
            if term or trunc:
                break
        return info0, out
    finally:
        env.close()


def test_potential_term_sums_to_discounted_potential_difference():
    gamma = 0.97
    info0, steps = _episode(RewardConfig(preset="custom", weights={"shaping": 1.0}, gamma=gamma), steps=150)
    total = sum(gamma**t * r for t, (r, _, _) in enumerate(steps))
    r_last, info_last, term_last = steps[-1]
    phi_end = 0.0 if term_last else potential(info_last)
    expected = gamma ** len(steps) * phi_end - potential(info0)
    assert total == pytest.approx(expected, abs=1e-9)
    assert abs(expected) > 0.1  # the robot moved: the check is not trivially 0 = 0


def test_every_term_is_reported_and_the_reward_is_their_sum():
    _, steps = _episode(RewardConfig(preset="dense"), steps=40)
    for r, info, _ in steps:
        terms = info["reward_terms"]
        assert set(terms) == set(PRESETS["dense"])
        assert r == pytest.approx(sum(terms.values()))
    assert any(abs(info["reward_terms"]["progress"]) > 0 for _, info, _ in steps)


def test_presets_zero_weights_and_bad_names():
    assert RewardConfig(preset="dense", weights={"pitch_roll": 0.0}).resolved().get("pitch_roll") is None
    assert set(RewardConfig(preset="sparse").resolved()) == {"goal", "tipped", "stuck"}
    assert "shaping" in RewardConfig(preset="shaped").resolved()
    with pytest.raises(ConfigError, match="^weights.speediness: unknown key; allowed: goal, tipped, .*, residual_size, shaping$"):
        RewardConfig(preset="custom", weights={"speediness": 1.0}).resolved()
    with pytest.raises(ConfigError, match="^preset: must be one of sparse, dense, shaped, custom; got 'fancy'$"):
        RewardConfig(preset="fancy").resolved()
    with pytest.raises(ConfigError, match=r"^gamma: must be > 0.0, got 0.0$"):
        RewardConfig(gamma=0.0).resolved()
    with pytest.raises(ConfigError, match=r"^gamma: must be <= 1.0, got 1.5$"):
        RewardConfig(gamma=1.5).resolved()
    assert RewardConfig(preset="shaped", gamma=1.0).resolved()["shaping"] == 10.0
    assert issubclass(ConfigError, ValueError)
    assert set(TERMS) >= {"goal", "tipped", "stuck", "progress", "pitch_roll", "pitch_roll_rate", "body_collision", "flipper_effort", "flipper_torque", "residual_size"}


def test_residual_size_term_prices_the_networks_output():
    from flipperctl.policies.learning.residual import ResidualActionWrapper

    w = -0.05
    env = RewardWrapper(ResidualActionWrapper(FlipperEnv(terrain="flat", randomize=False), 0.4), RewardConfig(preset="custom", weights={"residual_size": w}))
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for scale in (0.0, 0.5, 1.0):
            action = (scale * rng.choice([-1.0, 1.0], 5)).astype(np.float32)
            _, r, *_, info = env.step(action)
            assert info["residual_size"] == pytest.approx(scale**2)
            assert r == pytest.approx(w * scale**2) and info["reward_terms"]["residual_size"] == r
    finally:
        env.close()


def test_residual_size_needs_a_residual_policy(tmp_path):
    from flipperctl.policies.learning.training import TrainConfig

    cfg = tmp_path / "bad.toml"
    cfg.write_text('algo = "td3"\nreward_weights = { residual_size = -0.05 }\n')
    with pytest.raises(ValueError, match="residual_scale"):
        TrainConfig.load(cfg)
    cfg.write_text('algo = "td3"\nresidual_scale = 0.4\nreward_weights = { residual_size = -0.05 }\n')
    assert TrainConfig.load(cfg).reward_weights == {"residual_size": -0.05}
