"""The simulator benchmark's bookkeeping; `flipper bench sim` records its figures in benchmarks/sim_throughput.json."""

import numpy as np
import pybullet as p
import pytest

from flipperctl.sim import benchmark
from flipperctl.sim.env import FlipperEnv
from flipperctl.sim.tracks import TrackTraction


def test_benchmark_reports_consistent_rates_and_shares_and_unwraps_what_it_timed():
    step, apply = p.stepSimulation, TrackTraction.apply
    res = benchmark.run(seconds=0.6, repeats=1, workers=0)
    for key in ("env_steps_per_s", "raw_physics_steps_per_s", "ratio", "real_time_factor", "raw_physics_steps_per_s_at_start"):
        assert res[key] > 0, key
    sub = res["physics_steps_per_env_step"]
    assert res["ratio"] == pytest.approx(res["env_steps_per_s"] * sub / res["raw_physics_steps_per_s"], rel=1e-2)
    shares = res["time_shares"]
    assert sum(shares.values()) == pytest.approx(1.0, abs=0.01)
    assert all(0.0 < v < 1.0 for k, v in shares.items() if k != "everything else")
    # The timing wrappers are gone afterwards.
    assert p.stepSimulation is step and TrackTraction.apply is apply


def test_parallel_workers_each_report_their_own_rate():
    rates = benchmark.parallel_rates(2, 0.5, terrain="flat")
    assert len(rates) == 2 and all(r > 0 for r in rates)


def test_raw_sample_leaves_the_episode_where_it_was():
    env = FlipperEnv(terrain="step_up")
    try:
        env.reset(seed=3)
        for _ in range(10):
            env.step(np.zeros(5, dtype=np.float32))
        before = p.getBasePositionAndOrientation(env.world.robot_id, physicsClientId=env.world.client)
        benchmark._raw_sample(env)
        after = p.getBasePositionAndOrientation(env.world.robot_id, physicsClientId=env.world.client)
        np.testing.assert_allclose(np.concatenate(after), np.concatenate(before), atol=1e-9)
    finally:
        env.close()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="seconds"):
        benchmark.run(seconds=0.0)
