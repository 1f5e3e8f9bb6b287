"""The baseline controller and the evaluation suite runner."""

import json

import numpy as np
import pytest

from flipperctl.policies.runtime.baseline import BaselineController
from flipperctl.policies.learning.evaluation import evaluate, load_suite, markdown_table, run_episode, summarize
from flipperctl.sim.env import FlipperEnv


def _success(env, policy, seed=0):
    return run_episode(env, policy, seed)["success"]


def test_baseline_climbs_a_step_that_flat_flippers_cannot():
    env = FlipperEnv(terrain="step_up", difficulty=0.4, randomize=False)  # a 0.23 m step
    try:
        baseline = BaselineController(env.builder, env.mapping)
        flat = lambda obs: env.mapping.to_action(np.zeros(4), 80.0)  # noqa: E731
        assert _success(env, baseline)
        assert not _success(env, flat)
    finally:
        env.close()


def test_baseline_lowers_front_flippers_for_a_drop_and_survives_it():
    env = FlipperEnv(terrain="step_down", difficulty=1.0, randomize=False)  # a 0.5 m drop
    try:
        baseline = BaselineController(env.builder, env.mapping)
        rec = run_episode(env, baseline, 0, trace=True)
        assert rec["success"] and not rec["tipped"]
        assert min(r["flippers"][0] for r in rec["trace"]) < np.radians(-20)
    finally:
        env.close()


def test_suite_file_runs_and_reports_per_episode_records_and_summary(tmp_path):
    suite_file = tmp_path / "mine.toml"
    suite_file.write_text(
        'name = "mine"\nseed = 5\nepisodes = 2\n[[entry]]\nterrain = "flat"\ndifficulty = [0.0, 0.0]\n'
        '[[entry]]\nterrain = "step_up"\ndifficulty = [0.2, 0.3]\n[entry.config.randomization.terms]\nmass = [1.2, 1.2]\n'
    )
    suite = load_suite(str(suite_file))
    result = evaluate("baseline", suite)
    assert [r["seed"] for r in result["episodes"]] == [5, 6, 1005, 1006]
    s = result["summary"]
    for key in ("success_rate", "mean_time_to_goal", "mean_max_abs_pitch_deg", "mean_max_abs_roll_deg", "mean_rms_pitch_rate", "mean_flipper_energy", "tip_overs", "mean_body_collision_steps"):
        assert key in s
    assert s["by_entry"]["flat"]["success_rate"] == 1.0
    assert result["episodes"][2]["randomization"]["mass"] == 1.2
    assert "| flat | 2 | 100% |" in markdown_table(result)
    json.dumps({k: v for k, v in result.items() if k != "episodes"})


def test_a_failed_episode_says_which_obstacle_stopped_it_and_what_held_the_body():
    # Rough ground at its top difficulty (blocks up to 0.15 m, belly clearance 0.04 m): on this
    # seed the baseline drives the body's front face into a block and stalls there (measured).
    env = FlipperEnv(terrain="rough", difficulty=1.0, randomize=False)
    try:
        rec = run_episode(env, BaselineController(env.builder, env.mapping), 4)
    finally:
        env.close()
    assert rec["stuck"] and not rec["success"] and rec["end_obstacle"] == "rough"
    assert rec["end_body_push"]["front"] > 1.0  # pushed back by more than its weight
    crossed = dict(rec, success=True, stuck=False, seed=5, entry="rough")
    on_its_belly = dict(rec, seed=6, entry="rough", end_body_push={"belly": 0.9, "front": 0.0})
    tipped = dict(rec, seed=7, entry="rough", stuck=False, tipped=True, end_obstacle="step_up", end_body_push={"belly": 0.0, "front": 0.0})
    summary = summarize([dict(rec, entry="rough"), crossed, on_its_belly, tipped])
    assert summary["failures_by_obstacle"] == {
        "rough": {"failed": 2, "tipped": 0, "stuck": 2, "high_centred": 1, "front_face": 1},
        "step_up": {"failed": 1, "tipped": 1, "stuck": 0, "high_centred": 0, "front_face": 0},
    }
    table = markdown_table({"suite": "s", "policy": "baseline", "summary": summary})
    assert "Failures by the obstacle they ended at: rough 2 (2 stuck, 1 high centred, 1 front face); step_up 1 (1 tipped)" in table


def test_suite_entries_of_one_terrain_need_distinct_names(tmp_path):
    entry = '[[entry]]\nterrain = "mixed"\ndifficulty = [{lo}, 1.0]\n'
    twice = tmp_path / "twice.toml"
    twice.write_text(entry.format(lo=0.0) + entry.format(lo=0.8))
    with pytest.raises(ValueError, match="2 entries are named 'mixed'"):
        load_suite(str(twice))
    named = tmp_path / "named.toml"
    named.write_text(entry.format(lo=0.0) + entry.format(lo=0.8) + 'name = "mixed_top"\n')
    assert [e["name"] for e in load_suite(str(named))["entry"]] == ["mixed", "mixed_top"]
    assert [e["name"] for e in load_suite("select")["entry"]] == ["mixed", "mixed_top"]


def test_larger_suites_extend_the_reported_ones_and_selection_seeds_are_used_nowhere_else():
    from flipperctl.policies.learning.evaluation import SUITE_DIR, suite_seeds

    def entry_keys(entry: dict) -> dict:
        return {key: entry[key] for key in ("terrain", "difficulty", "config")}

    def used_seeds(suite: dict) -> set[int]:
        return {s for k in range(len(suite["entry"])) for s in suite_seeds(suite, k)}

    for large, small in (("nominal_mixed_200", "nominal"), ("hard_mixed_200", "hard")):
        big, ref = load_suite(large), load_suite(small)
        (entry,) = big["entry"]
        k = [e["name"] for e in ref["entry"]].index("mixed")
        assert entry_keys(entry) == entry_keys(ref["entry"][k])
        seeds = suite_seeds(big, 0)
        assert len(seeds) == 200 and seeds[:40] == suite_seeds(ref, k), f"{large} must repeat {small}'s 40 mixed episodes first"
    # nominal_mixed_600: nominal's mixed entry on seeds of its own, to measure the 200-episode figures' precision.
    fresh, nominal = load_suite("nominal_mixed_600"), load_suite("nominal")
    (entry,) = fresh["entry"]
    assert entry_keys(entry) == entry_keys(nominal["entry"][[e["name"] for e in nominal["entry"]].index("mixed")])
    # select_fresh_150: select_150's entries on seeds of their own, for choosing without select_150's history.
    select, select_fresh = load_suite("select_150"), load_suite("select_fresh_150")
    assert [entry_keys(e) for e in select_fresh["entry"]] == [entry_keys(e) for e in select["entry"]]
    own = {"select_150": used_seeds(select), "nominal_mixed_600": used_seeds(fresh), "select_fresh_150": used_seeds(select_fresh)}
    assert len(own["select_150"]) == 300 and len(own["nominal_mixed_600"]) == 600 and len(own["select_fresh_150"]) == 300
    held_out = set(range(10000, 10030))  # training's periodic evaluation (eval_seed, eval_episodes in the configs)
    for path in SUITE_DIR.glob("*.toml"):
        other = used_seeds(load_suite(path.stem))
        for name, seeds in own.items():
            if path.stem != name:
                assert not seeds & other, f"{name} shares seeds with {path.stem}"
    for name, seeds in own.items():
        assert not seeds & held_out, f"{name} shares seeds with the held-out evaluation"


def test_success_interval_and_paired_outcomes():
    from flipperctl.policies.learning.evaluation import paired_outcomes, success_interval

    low, high = success_interval(36, 40)  # Wilson, by hand: centre 0.8650, half-width 0.0955
    assert low == pytest.approx(0.7695, abs=1e-3) and high == pytest.approx(0.9604, abs=1e-3)
    assert success_interval(40, 40)[1] == pytest.approx(1.0) and success_interval(40, 40)[0] > 0.9
    ref = [{"entry": "mixed", "seed": s, "success": s < 5} for s in range(10)]
    ref.append({"entry": "other", "seed": 0, "success": False})
    mine = [{"entry": "mixed", "seed": s, "success": s >= 0} for s in range(10)]  # wins seeds 5-9, loses none
    mine.append({"entry": "other", "seed": 0, "success": True})
    out = paired_outcomes(mine, ref, entry="mixed")
    assert out == {"pairs": 10, "won": 5, "lost": 0, "p_value": pytest.approx(2 * 0.5**5)}
    assert paired_outcomes(mine, ref)["won"] == 6  # every entry when none is named
    assert paired_outcomes(ref, ref, entry="mixed") == {"pairs": 10, "won": 0, "lost": 0, "p_value": 1.0}


def test_policy_report_gives_intervals_and_paired_outcomes():
    from flipperctl.policies.learning.evaluation import summarize
    from flipperctl.policies.learning.report import section

    def run(successes):
        eps = [{"entry": "mixed", "seed": 20000 + i, "success": ok, "terrain": "mixed", "difficulty": 0.5, "time_to_goal": 20.0 if ok else None,
                "max_abs_pitch": 0.3, "max_abs_roll": 0.0, "rms_pitch_rate": 0.2, "flipper_energy": 100.0, "tipped": False, "stuck": not ok,
                "body_collision_steps": 0} for i, ok in enumerate(successes)]
        return {"episodes": eps, "summary": summarize(eps)}

    base = [i % 5 != 0 for i in range(40)]  # 32 of 40
    mine = [ok or i in (0, 5, 10) for i, ok in enumerate(base)]  # wins 3 episodes back
    mine[1] = False  # and loses one
    text = section({"baseline": {"nominal": run(base)}, "td3": {"nominal": run(mine)}}, ["nominal"], "test machine", 60.0, "--x", "## Title")
    assert text.startswith("## Title\n")
    assert "| baseline | 80.0% (40; 65-90) |" in text and "| td3 | 85.0% (40; 71-93) |" in text
    assert "| td3 | 3 / 1 (p 0.62) |" in text


def test_ablation_tables_pool_seeds_and_pair_arms_episode_by_episode(tmp_path):
    from flipperctl.policies.learning.ablations import plot, plot_curves, pooled, table

    def run(successes):
        return {"episodes": [{"entry": "mixed", "seed": 20000 + i, "success": ok} for i, ok in enumerate(successes)]}

    baseline = [True, True, False, False]
    arms = {"dense": [run([True, True, True, False]), run([True, True, True, True])],  # wins 1 and 2 back, loses none
            "sparse": [run([True, False, False, False]), run([True, True, False, False])]}  # loses 1, then level
    out = pooled(arms, run(baseline)["episodes"])
    assert out["arms"]["dense"]["successes"] == 7 and out["arms"]["dense"]["episodes"] == 8
    assert out["arms"]["dense"]["vs_baseline"] == {"won": 3, "lost": 0, "p_value": 0.25}
    assert out["arms"]["sparse"]["vs_baseline"] == {"won": 0, "lost": 1, "p_value": 1.0}
    lo, hi = out["arms"]["sparse"]["interval"]
    assert lo < 3 / 8 < hi
    # dense against sparse, run 1 with run 1 (2 won) and run 2 with run 2 (2 won)
    assert out["pairs"] == {"dense vs sparse": {"won": 4, "lost": 0, "p_value": 0.125}}
    results = {"algo": "td3", "config": "c", "timesteps": 10, "seeds": [1, 2], "episodes": 4, "baseline": {"nominal_mixed": 0.5, "shifted": 0.5},
               "reward": {"dense": [0.75, 1.0], "sparse": [0.25, 0.5]}, "randomization": {"on": [0.75, 1.0], "off": [0.25, 0.5]},
               "pooled": {"reward": out, "randomization": pooled({"on": arms["dense"], "off": arms["sparse"]}, run(baseline)["episodes"])},
               "train_minutes": {"a": 14.0, "b": 16.0}}
    text = table(results)
    assert "| dense | 75%, 100% | 88% | 7 / 8 (" in text and "| 3 / 0 (0.25) |" in text
    assert "dense vs sparse 4 / 0 (p 0.12)" in text and "on vs off 4 / 0" in text
    assert "median 15 min" in text
    plot(results, tmp_path)
    assert (tmp_path / "ablation_reward.png").stat().st_size > 0 and (tmp_path / "ablation_randomization.png").exists()
    curve = [{"timesteps": 25000, "success_rate": 0.5}, {"timesteps": 50000, "success_rate": 0.7}]
    assert plot_curves({"dense": [curve, curve], "sparse": [curve]}, tmp_path / "curves.png", 0.6, "t").stat().st_size > 0


def test_an_episode_does_not_depend_on_the_worker_count_or_the_episodes_before_it():
    # With 2 workers, the third episode runs first in a fresh environment; with 1, after two others in
    # the same one. Candidates evaluated with --workers 1 and 2 are paired by seed, so this must hold.
    suite = {"name": "w", "seed": 3, "episodes": 3, "entry": [{"name": "step_up", "terrain": "step_up", "difficulty": [0.2, 0.4]}]}
    one = evaluate("baseline", suite, workers=1)["episodes"]
    two = evaluate("baseline", suite, workers=2)["episodes"]
    assert [r["seed"] for r in one] == [r["seed"] for r in two] == [3, 4, 5]
    assert one == two


def test_stairs_detector_flags_flights_of_stairs_up_and_hardly_any_other_obstacle():
    """BaselineController.stairs_up_ahead (the residual gate "stairs_up", policies.runtime.gates): on most
    steps of a flight of stairs up, its approach included; on no more than 5% of the steps of the
    obstacles it must not take for stairs, at their steepest (a 35 deg ramp, a 0.5 m step)."""
    shares = {}
    for family, difficulty in (("stairs_up", 0.0), ("stairs_up", 1.0), ("step_up", 1.0), ("ramp", 1.0), ("rough", 1.0), ("pallet", 1.0)):
        env = FlipperEnv(terrain=family, difficulty=difficulty, randomize=False)
        try:
            baseline = BaselineController(env.builder, env.mapping)
            obs, _ = env.reset(seed=0)
            flagged, steps, done = 0, 0, False
            while not done:
                flagged += baseline.stairs_up_ahead(obs)
                steps += 1
                obs, _, terminated, truncated, _ = env.step(baseline(obs))
                done = terminated or truncated
        finally:
            env.close()
        shares[(family, difficulty)] = flagged / steps
    assert shares[("stairs_up", 0.0)] > 0.6 and shares[("stairs_up", 1.0)] > 0.6, shares
    assert all(share <= 0.05 for (family, _), share in shares.items() if family != "stairs_up"), shares


def test_stair_edge_lies_between_the_steepest_ramp_and_the_lowest_stair_the_courses_build():
    """The detector's threshold against the course generator and its randomisation (sim/), so that a
    change of either that would let ramps pass for stairs, or stairs be missed, fails here."""
    import math

    from flipperctl.onboard import HeightmapSpec
    from flipperctl.policies.runtime.baseline import STAIR_EDGE, STEEPEST_RAMP
    from flipperctl.sim import terrain
    from flipperctl.sim.config import DEFAULT_RANDOMIZATION

    low, high = DEFAULT_RANDOMIZATION["terrain"]
    rng = np.random.default_rng(0)
    steepest = terrain.ramp(terrain.CourseBuilder(2.0), 1.0, rng, high)["angle_deg"]
    lowest_rise = terrain.stairs_up(terrain.CourseBuilder(2.0), 0.0, rng, low)["rise"]
    row = HeightmapSpec().resolution  # the default heightmap's row spacing
    assert math.degrees(STEEPEST_RAMP) >= steepest - 1e-9
    assert row * math.tan(math.radians(steepest)) < STAIR_EDGE < lowest_rise


def test_stairs_detector_counts_rises_in_neighbouring_rows_as_one_edge():
    """A tall step whose edge falls inside a heightmap row rises in two neighbouring rows: one edge,
    not a flight (the shipped TD3 gated on it lost high steps it climbs ungated). Two rises with a
    tread between them are a flight; a drop anywhere is not."""
    from flipperctl.onboard import ActionMapping, HeightmapSpec, ObservationBuilder
    from flipperctl.robot import DEFAULT_ROBOT

    mapping = ActionMapping(DEFAULT_ROBOT)
    builder = ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(), mapping.size)
    baseline = BaselineController(builder, mapping)
    rows = HeightmapSpec().shape[0]

    def seen(heights: dict[int, float]) -> bool:
        profile = np.zeros(rows)
        for row, h in sorted(heights.items()):
            profile[row:] = h  # from this row on, the ground is at h
        obs = np.zeros(builder.size, dtype=np.float32)
        obs[builder.slices["heightmap"]] = np.repeat(profile[:, None], HeightmapSpec().shape[1], axis=1).ravel()
        return baseline.stairs_up_ahead(obs)

    assert not seen({12: 0.22, 13: 0.44})  # a 0.44 m step, its edge inside row 12
    assert seen({10: 0.15, 12: 0.30})  # two stair edges, a two-row tread between
    assert seen({8: 0.15, 10: 0.30, 11: 0.45, 13: 0.60})  # a flight, one edge of it split
    assert not seen({10: 0.15, 12: 0.30, 14: 0.20})  # rough: it drops too
    assert not seen({row: 0.07 * (row - 5) for row in range(6, rows)})  # a 35 deg ramp


def test_stairs_detector_refuses_heightmap_rows_too_far_apart_to_tell_stairs_from_ramps():
    from flipperctl.onboard import ActionMapping, HeightmapSpec, ObservationBuilder
    from flipperctl.robot import DEFAULT_ROBOT

    mapping = ActionMapping(DEFAULT_ROBOT)
    coarse = ObservationBuilder(DEFAULT_ROBOT, HeightmapSpec(length=2.0, resolution=0.25), mapping.size)
    baseline = BaselineController(coarse, mapping)
    with pytest.raises(ValueError, match="cannot be told from ramps"):
        baseline.stairs_up_ahead(np.zeros(coarse.size, dtype=np.float32))


def test_belly_push_rule_reads_the_terrain_at_the_belly_and_pushes_that_end_up():
    """BaselineController(belly_push=True): where the terrain reaches the rear half of the belly the
    rear flippers push down; where a block between the tracks meets the front of the belly, the
    front ones. An edge across the course (a step) is not a block under the belly, and with the
    nose down the rear flippers keep holding the tail up. Off by default: the plain rules act."""
    from flipperctl.onboard import ActionMapping, HeightmapSpec, ObservationBuilder
    from flipperctl.policies.runtime.baseline import BELLY_PUSH
    from flipperctl.robot import DEFAULT_ROBOT

    mapping = ActionMapping(DEFAULT_ROBOT)
    spec = HeightmapSpec()
    builder = ObservationBuilder(DEFAULT_ROBOT, spec, mapping.size)
    plain, pushing = BaselineController(builder, mapping), BaselineController(builder, mapping, belly_push=True)
    gx, gy = spec.cell_centres()
    body, wheel = DEFAULT_ROBOT.body, DEFAULT_ROBOT.track.wheel_radius
    belly = body.z_offset - 0.5 * body.height  # belly under the base frame (axle height): -0.05 m
    ground = -wheel  # flat ground under the axles: 0.04 m of belly clearance
    under_belly = np.abs(gy) <= 0.5 * body.width

    def obs(cells: np.ndarray | None = None, height: float = 0.0, pitch_deg: float = 0.0) -> np.ndarray:
        hm = np.full(spec.shape, ground)
        if cells is not None:
            hm[cells] = ground + height
        o = np.zeros(builder.size, dtype=np.float32)
        o[builder.slices["heightmap"]] = hm.ravel()
        o[builder.slices["roll_pitch"]] = (0.0, np.radians(pitch_deg))
        return o

    rear_half = (gx < 0) & (gx >= -0.5 * body.length)
    front_block = (gx > 0.5 * body.length - 0.1) & (gx <= 0.5 * body.length + 0.1)  # two rows at the front face
    touching = belly - ground + 0.005  # 5 mm above the belly's plane
    cases = {
        "flat": (obs(), (False, False)),
        "rear on a block": (obs(rear_half & under_belly, touching), (True, False)),
        "rear, 3 cm clear": (obs(rear_half & under_belly, belly - ground - 0.03), (False, False)),
        "rear, nose down 10 deg": (obs(rear_half & under_belly, touching + 0.05, pitch_deg=10.0), (False, False)),
        "block between the tracks at the front": (obs(front_block & under_belly, touching), (False, True)),
        "a step across the course at the front": (obs(front_block, touching), (False, False)),
    }
    for name, (o, expected) in cases.items():
        assert pushing.belly_contact(o) == expected, name
        got, was = mapping.to_command(pushing(o)), mapping.to_command(plain(o))
        rear, front = expected
        for pair, pushed in ((slice(2, 4), rear), (slice(0, 2), front)):
            if pushed:
                np.testing.assert_allclose(got.targets[pair], -BELLY_PUSH, atol=1e-6, err_msg=name)
                assert got.torque_limit == pytest.approx(DEFAULT_ROBOT.flipper.max_torque)
                assert np.all(np.abs(was.targets[pair] + BELLY_PUSH) > 0.1), name  # off (the default), the plain rules act
            else:
                np.testing.assert_allclose(got.targets[pair], was.targets[pair], atol=1e-6, err_msg=name)


def test_belly_push_rule_drives_off_a_block_the_plain_baseline_high_centres_on():
    # Rough ground, training randomisation, a seed no suite uses (66033): the plain baseline stalls high-centred on the blocks,
    # its belly carrying more than half the weight; pushing the flippers under the belly down drives it off.
    from flipperctl.policies.learning.evaluation import make_eval_env

    env = make_eval_env("rough", (0.3, 1.0))
    try:
        u = env.unwrapped
        plain = run_episode(env, BaselineController(u.builder, u.mapping), 66033)
        pushing = run_episode(env, BaselineController(u.builder, u.mapping, belly_push=True), 66033)
    finally:
        env.close()
    assert plain["stuck"] and plain["end_obstacle"] == "rough" and plain["end_body_push"]["belly"] > 0.5
    assert pushing["success"]
