"""Terrain generators and the simulator config's validation."""

import numpy as np
import pytest

from flipperctl.robot.description import DEFAULT_ROBOT
from flipperctl.sim.config import DEFAULT_RANDOMIZATION, TERRAIN_FAMILIES, ConfigError, EnvConfig
from flipperctl.sim.env import FlipperEnv
from flipperctl.sim.terrain import GENERATORS, STEP_UP_MAX, build_course
from flipperctl.sim.validation import step_reach_bound


@pytest.mark.parametrize("family", TERRAIN_FAMILIES)
def test_every_family_builds_at_every_difficulty(family):
    for d in (0.0, 0.5, 1.0):
        c = build_course(family, d, np.random.default_rng(0))
        assert c.boxes and c.goal_x > 1.0
        assert all(h > 0 for b in c.boxes for h in b.half_extents)
        assert c.segments and all(s.family in GENERATORS for s in c.segments)


def test_difficulty_scales_obstacles_to_the_required_maxima():
    rng = np.random.default_rng(0)
    hard_step = build_course("step_up", 1.0, rng).segments[0].params["height"]
    easy_step = build_course("step_up", 0.0, rng).segments[0].params["height"]
    assert hard_step == pytest.approx(STEP_UP_MAX) and STEP_UP_MAX >= 0.4 and easy_step < 0.1
    assert build_course("step_down", 1.0, rng).segments[0].params["height"] >= 0.45
    assert build_course("stairs_up", 1.0, rng).segments[0].params["angle_deg"] >= 40.0 - 1e-9
    assert build_course("stairs_down", 1.0, rng).segments[0].params["angle_deg"] >= 40.0 - 1e-9


def test_the_highest_step_up_stays_within_the_flippers_reach():
    # The highest step any course holds (difficulty 1, the largest terrain scale) against the
    # highest edge a raised front flipper can put a lifting contact on, at its best angle.
    reach = max(step_reach_bound(DEFAULT_ROBOT, [a, a, 0.0, 0.0]) for a in range(0, 90))
    highest = build_course("step_up", 1.0, np.random.default_rng(0), scale=DEFAULT_RANDOMIZATION["terrain"][1]).segments[0].params["height"]
    assert highest == pytest.approx(STEP_UP_MAX * DEFAULT_RANDOMIZATION["terrain"][1])
    assert 0.4 < highest < reach < 0.5


def test_mixed_course_chains_several_families():
    c = build_course("mixed", 0.5, np.random.default_rng(1))
    assert len(c.segments) == EnvConfig().terrain.mixed_segments
    xs = [(s.x_start, s.x_end) for s in c.segments]
    assert all(a[1] <= b[0] for a, b in zip(xs, xs[1:]))


def test_segment_at_finds_the_stretch_of_course_a_position_is_on():
    c = build_course("mixed", 0.5, np.random.default_rng(1))
    first, *rest = c.segments
    assert c.segment_at(first.x_start - 0.01) is None  # still on the start pad
    for seg, nxt in zip(c.segments, rest):
        assert c.segment_at(seg.x_start) is seg
        assert c.segment_at(0.5 * (seg.x_end + nxt.x_start)) is seg  # its exit floor
        assert c.segment_at(nxt.x_start) is nxt
    assert c.segment_at(c.goal_x + 5.0) is c.segments[-1]


def _family_counts(families: tuple[str, ...], courses: int = 300) -> dict[str, int]:
    config = EnvConfig.from_dict({"terrain": {"mixed_families": list(families)}}).terrain
    rng = np.random.default_rng(3)
    counts = dict.fromkeys(families, 0)
    for _ in range(courses):
        for s in build_course("mixed", 0.5, rng, config).segments:
            counts[s.family] += 1
    return counts


def test_a_family_listed_three_times_is_drawn_about_three_times_as_often():
    # The stairs-weighted TD3 config relies on this to bias its training courses.
    counts = _family_counts(("step_up", "stairs_up", "stairs_up", "stairs_up"))
    segments = sum(counts.values())
    assert segments == 300 * EnvConfig().terrain.mixed_segments
    assert 0.68 < counts["stairs_up"] / segments < 0.82  # 3 of 4 entries: 0.75


@pytest.mark.parametrize(
    "data, words",
    [
        ({"robot": {"body": {"mass": -3.0}}}, ["robot.body.mass", "> 0"]),
        ({"terrain": {"family": "moon"}}, ["terrain.family", "stairs_up"]),
        ({"terrain": {"difficulty": [0.2, 1.5]}}, ["terrain.difficulty", "[0.0, 1.0]", "1.5"]),
        ({"terrain": {"difficulty": [0.9, 0.1]}}, ["terrain.difficulty", "low <= high"]),
        ({"terrain": {"mixed_families": ["moon"]}}, ["terrain.mixed_families", "step_up", "moon"]),
        ({"randomization": {"terms": {"gravity_flip": [0, 1]}}}, ["gravity_flip", "allowed", "latency"]),
        ({"physics": {"control_hz": 30}}, ["physics_hz", "multiple"]),
        ({"randomization": {"enabled": "yes"}}, ["randomization.enabled", "true or false"]),
        ({"randomization": {"terms": {"mass": [0.0, 1.0]}}}, ["randomization.terms.mass", "> 0"]),
        ({"sensors": {"heightmap_dropout": 2.0}}, ["sensors.heightmap_dropout", "[0.0, 1.0]"]),
        ({"bogus": 1}, ["bogus", "allowed", "terrain"]),
    ],
)
def test_bad_config_names_the_field_and_the_allowed_values(data, words):
    with pytest.raises(ConfigError) as e:
        EnvConfig.from_dict(data)
    for w in words:
        assert w in str(e.value)


def test_bad_env_arguments_are_rejected_with_the_field_named():
    with pytest.raises(ConfigError, match="terrain.family"):
        FlipperEnv(terrain="lava")
    with pytest.raises(ConfigError, match="difficulty"):
        FlipperEnv(difficulty=2.0)
    with pytest.raises(ConfigError, match="difficulty"):
        build_course("step_up", -0.1, np.random.default_rng(0))


def test_the_flat_course_is_one_box_and_only_level_abutting_boxes_merge():
    from flipperctl.sim.terrain import Box, merge_floors

    assert len(build_course("flat", 0.0, np.random.default_rng(0)).boxes) == 1
    a, b = Box((0.5, 0.0, -1.0), (0.5, 1.5, 1.0)), Box((1.5, 0.0, -1.0), (0.5, 1.5, 1.0))
    (merged,) = merge_floors([a, b])
    assert merged.centre == pytest.approx((1.0, 0.0, -1.0)) and merged.half_extents == pytest.approx((1.0, 1.5, 1.0))
    higher = Box((1.5, 0.0, -0.9), (0.5, 1.5, 1.1))
    apart = Box((2.5, 0.0, -1.0), (0.4, 1.5, 1.0))
    assert len(merge_floors([a, higher])) == 2 and len(merge_floors([a, apart])) == 2
