"""Gymnasium environments: registration, API checks, seeding, observations."""

from contextlib import closing

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import flipperctl.sim  # noqa: F401  (registers the ids)
from flipperctl.sim import all_ids
from flipperctl.sim.env import FlipperEnv


@pytest.mark.parametrize("env_id", all_ids())
def test_every_registered_id_passes_both_env_checkers(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with closing(gym.make(env_id)) as env:
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=False)
        assert env.spec.max_episode_steps == 1200


def _rollout(seed, steps=60, **kw):
    with closing(FlipperEnv(**kw)) as env:
        obs, info = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(123)
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 5).astype(np.float32))
            out.append(obs)
            out.append(np.array([r, info["x"], info["pitch"]]))
            if term or trunc:
                break
        return out, info


def test_same_seed_reproduces_the_same_episode_exactly():
    a, ia = _rollout(7, terrain="mixed")
    b, ib = _rollout(7, terrain="mixed")
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c, _ = _rollout(8, terrain="mixed")
    assert any(not np.array_equal(x, y) for x, y in zip(a, c))


def test_randomisation_draws_every_term_from_the_env_rng():
    with closing(FlipperEnv()) as env:
        _, i1 = env.reset(seed=3)
        _, i2 = env.reset(seed=3)
        _, i3 = env.reset(seed=4)
        assert set(i1["randomization"]) == set(env.config.randomization.terms)
        assert i1["randomization"] == i2["randomization"]
        assert i1["randomization"] != i3["randomization"]


def test_each_episode_loads_its_own_centre_of_mass_whatever_ran_before():
    # pybullet caches URDFs by path: a regression here freezes the COM at the first episode.
    import pybullet as p

    with closing(FlipperEnv()) as env:
        w = env.world
        seen = []
        for seed in (3, 4, 5):
            env.reset(seed=seed)
            com = np.asarray(p.getDynamicsInfo(w.robot_id, -1, physicsClientId=w.client)[3][:2])
            seen.append((com, np.asarray(env.sample.dynamics.com_offset)))
        offsets = [o for _, o in seen]
        assert not np.allclose(offsets[0], offsets[1])  # the draws differ, so the test can fail
        for (com, off), (com0, off0) in zip(seen[1:], seen[:1] * 2):
            np.testing.assert_allclose(com - com0, off - off0, atol=1e-9)


def test_noise_seed_keeps_the_episode_and_resamples_only_the_noise():
    with closing(FlipperEnv(terrain="mixed")) as env:
        o1, i1 = env.reset(seed=5)
        o2, i2 = env.reset(seed=5, options={"noise_seed": 1})
        o3, i3 = env.reset(seed=5, options={"noise_seed": 1})
        o4, _ = env.reset(seed=5, options={"noise_seed": 2})
    assert i1["randomization"] == i2["randomization"] and i1["terrain"] == i2["terrain"]
    assert i1["speed_command"] == i2["speed_command"] and i1["goal_x"] == i2["goal_x"]
    np.testing.assert_array_equal(o2, o3)
    assert not np.array_equal(o1, o2) and not np.array_equal(o2, o4)


def test_fixed_dynamics_keep_the_course_a_seed_gives():
    # The shifted suite fixes terms to single values; the sim-to-real gap compares the same courses.
    fixed = {"randomization": {"terms": {"mass": [1.3, 1.3], "latency": [0.06, 0.06], "imu_noise": [3.0, 3.0]}}}
    with closing(FlipperEnv(terrain="mixed")) as a, closing(FlipperEnv(terrain="mixed", config=fixed)) as b:
        for seed in (1, 2):
            _, ia = a.reset(seed=seed)
            _, ib = b.reset(seed=seed)
            assert (ia["terrain"], ia["difficulty"], ia["goal_x"], ia["speed_command"]) == (ib["terrain"], ib["difficulty"], ib["goal_x"], ib["speed_command"])
            np.testing.assert_array_equal(np.asarray(a.course.boxes, dtype=object), np.asarray(b.course.boxes, dtype=object))
            assert ib["randomization"]["mass"] == 1.3 and ia["randomization"]["mass"] != 1.3


def test_randomisation_off_gives_nominal_values():
    with closing(FlipperEnv(randomize=False)) as env:
        _, info = env.reset(seed=1)
        assert info["randomization"] == {}
        assert env.sample.dynamics.mass_scale == 1.0 and env.sample.latency == 0.0


def test_heightmap_sees_a_step_ahead_and_blind_option_drops_it():
    with closing(FlipperEnv(terrain="step_up", difficulty=1.0, randomize=False)) as env, closing(FlipperEnv(terrain="step_up", blind=True)) as blind:
        obs, info = env.reset(seed=0)
        while info.get("x", 0.0) < 0.8:  # drive up to the step (it starts at x = 1.8 m)
            obs, _, _, _, info = env.step(np.zeros(5, dtype=np.float32))
        hm = obs[env.builder.slices["heightmap"]].reshape(env.builder.heightmap.shape)
        # The robot's base origin is at axle height (0.09 m): the floor reads about -0.09,
        # the 0.5 m step, now within the map's front rows, reads about +0.41.
        assert abs(np.median(hm[:8]) + 0.09) < 0.05
        assert np.median(hm[-2:]) > 0.3
        assert "heightmap" not in blind.builder.slices
        assert blind.observation_space.shape[0] == env.observation_space.shape[0] - hm.size


def test_nan_action_is_held_like_on_the_robot():
    with closing(FlipperEnv(randomize=False)) as env:
        env.reset(seed=0)
        env.step(np.full(5, 0.5, dtype=np.float32))
        _, _, _, _, info = env.step(np.full(5, np.nan, dtype=np.float32))
        assert info["invalid_action"]
        np.testing.assert_allclose(env.trajectory.target, env.mapping.to_command(np.full(5, 0.5)).targets)


def test_render_and_episode_recorder_write_an_mp4(tmp_path):
    import cv2

    from flipperctl.sim.recorder import EpisodeRecorder

    with closing(EpisodeRecorder(FlipperEnv(terrain="flat", render_mode="rgb_array"), tmp_path, frame_skip=5)) as env:
        env.reset(seed=0)
        frame = env.render()
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 5
        for _ in range(20):
            env.step(np.zeros(5, dtype=np.float32))
    assert env.written and env.written[0].stat().st_size > 1000
    cap = cv2.VideoCapture(str(env.written[0]))
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) >= 4
    cap.release()


def test_success_flag_is_in_every_step_info_for_monitor_on_truncation():
    from stable_baselines3.common.monitor import Monitor

    with closing(Monitor(gym.make("Flipper-Flat-v0", max_episode_steps=5), info_keywords=("is_success",))) as env:
        env.reset(seed=0)
        for _ in range(5):
            _, _, term, trunc, info = env.step(np.zeros(5, dtype=np.float32))
        assert trunc and not term
        assert info["episode"]["is_success"] is False


def _box_surface_heights(boxes, xy: np.ndarray, top: float = 4.0) -> np.ndarray:
    """Exact height of the first box surface a vertical ray from ``top`` meets
    (slab test in each box's frame), NaN where it meets none: the reference."""
    best = np.full(len(xy), np.inf)  # distance travelled down from ``top``
    origins = np.column_stack([xy, np.full(len(xy), top)])
    for b in boxes:
        c, s = np.cos(b.pitch), np.sin(b.pitch)
        rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about y, as pybullet's Euler (0, pitch, 0)
        o = (origins - np.asarray(b.centre)) @ rot  # rows: R^T (origin - centre)
        d = np.array([0.0, 0.0, -1.0]) @ rot
        h = np.asarray(b.half_extents)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - o) / d, (h - o) / d
        flat = np.abs(d) < 1e-12  # ray parallel to a slab: inside it or never
        lo = np.where(flat, np.where(np.abs(o) <= h, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(flat, np.where(np.abs(o) <= h, np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = lo.max(axis=1), hi.min(axis=1)
        hit = (enter <= leave) & (enter >= 0.0)
        best = np.where(hit & (enter < best), enter, best)
    return np.where(np.isfinite(best), top - best, np.nan)


def test_heightmap_rays_in_the_terrain_only_client_match_the_physics_world():
    # The rays are cast against a triangle mesh of the course's boxes, in a client
    # without the robot (cheaper).  On every terrain family, their heights must be
    # the boxes' exact surface heights, and agree with rays cast against the boxes
    # in the physics client.  pybullet's ray-box test is a convex cast: ~1e-7 m
    # off on faces and up to ~1 mm within a few mm of a tilted box's corner, where
    # the mesh is still exact.
    import pybullet as p

    from flipperctl.sim.config import TERRAIN_FAMILIES
    from flipperctl.sim.world import TERRAIN_GROUP

    def heights(xy, client, mask=None):
        frm = [[x, y, 4.0] for x, y in xy]
        to = [[x, y, -4.0] for x, y in xy]
        kw = {} if mask is None else {"collisionFilterMask": mask}
        return np.array([h[3][2] if h[0] >= 0 else np.nan for h in p.rayTestBatch(frm, to, physicsClientId=client, **kw)])

    rng = np.random.default_rng(0)
    for terrain in TERRAIN_FAMILIES:
        with closing(FlipperEnv(terrain=terrain)) as env:
            for seed in (0, 1):
                env.reset(seed=seed)
                w = env.world
                xy = np.column_stack([rng.uniform(-1.0, w.course.goal_x + 1.0, 1500), rng.uniform(-0.6, 0.6, 1500)])
                mesh = heights(xy, w.ray_client)
                boxes = heights(xy, w.client, TERRAIN_GROUP)
                exact = _box_surface_heights(w.course.boxes, xy)
                assert np.isfinite(exact).mean() > 0.9
                assert np.array_equal(np.isnan(mesh), np.isnan(exact))
                np.testing.assert_allclose(mesh, exact, rtol=0, atol=1e-9, err_msg=f"{terrain} seed {seed}")
                assert np.array_equal(np.isnan(boxes), np.isnan(exact))
                assert np.mean(np.abs(boxes - exact) <= 1e-5) > 0.99, (terrain, seed)


def test_the_mirrored_command_from_the_mirrored_start_gives_the_mirrored_observations():
    """Pins ObservationBuilder.mirror to the simulator's frames: one front flipper pushed hard
    down rolls the robot one way; the other front flipper, from the mirrored start, the other."""
    quiet = {k: 0.0 for k in ("gyro_noise", "gyro_bias", "accel_noise", "accel_bias", "orientation_noise",
                              "flipper_encoder_noise", "torque_noise", "track_speed_noise", "heightmap_noise", "heightmap_dropout")}
    start = np.array([0.5, -0.1, 0.3, 0.05])
    action = np.array([-1.0, 0.2, 0.5, -0.3, 0.4], np.float32)

    def run(flippers, a):
        with closing(FlipperEnv(config={"sensors": quiet}, terrain="flat", randomize=False)) as env:
            obs, _ = env.reset(seed=1, options={"flippers": flippers})
            out = [obs]
            for _ in range(40):
                out.append(env.step(a)[0])
            return np.array(out), env.builder, env.mapping

    left, builder, mapping = run(start, action)
    right, _, _ = run(start[[1, 0, 3, 2]], mapping.mirror(action))
    s = builder.slices
    assert left[-1, 0] > 0.1 and right[-1, 0] < -0.1  # rolled, to opposite sides
    # The engine's contact solver is not exactly mirror-symmetric: once the robot rolls onto
    # one track the two runs part, so the frames are compared over the first 30 steps.
    mirrored = builder.mirror(left)
    for name, tol in (("roll_pitch", 0.03), ("flipper_position", 0.02), ("previous_action", 1e-5), ("heightmap", 0.005)):
        np.testing.assert_allclose(right[:30, s[name]], mirrored[:30, s[name]], atol=tol, err_msg=name)
