"""The privileged expert (a planner on the simulator's saved states) and imitation (BC, DAgger)."""

from __future__ import annotations

import numpy as np
import pytest

from flipperctl.policies.learning.evaluation import make_eval_env, resolve_policy, run_episode
from flipperctl.policies.learning.expert import PRIMITIVES, PlannerSettings, Rollout, SamplingExpert
from flipperctl.policies.learning.imitation import (
    CloningSettings,
    Demonstrations,
    export_student,
    fit,
    record,
    record_episode,
)
from flipperctl.policies.runtime.registry import resolve
from flipperctl.sim.env import FlipperEnv

STEP_COURSE = {"terrain": "step_up", "difficulty": (0.3, 0.6)}  # about 230 steps an episode for the rules


@pytest.fixture(scope="module")
def env():
    e = make_eval_env("mixed", (0.8, 1.0))
    yield e
    e.close()


def _drive(u, policy, obs, steps):
    xs, out = [], []
    for _ in range(steps):
        obs, _, _, _, info = u.step(policy(obs))
        xs.append(info["x"])
        out.append(obs.copy())
    return np.array(xs), out


def test_restored_episode_repeats_itself_bit_for_bit(env):
    u = env.unwrapped
    rules = resolve_policy("baseline-belly-push", env)
    obs, _ = u.reset(seed=11)
    obs = _drive(u, rules, obs, 120)[1][-1]
    state = u.save_state()
    try:
        runs = []
        for action in ("rules", "rules", "down", "rules"):
            u.restore_state(state)
            policy = rules if action == "rules" else (lambda o: np.full(5, -1.0, dtype=np.float32))
            runs.append(_drive(u, policy, obs, 30))
            assert u.step_count == 120 + 30
        # Engine (contact caches included), belts, filters, profile, random stream: all come
        # back, so the first restore after the save and those after other rollouts agree.
        (x1, o1), (x2, o2), (x_down, _), (x4, o4) = runs
        assert np.array_equal(x1, x2) and np.array_equal(x1, x4)
        assert all(np.array_equal(a, b) and np.array_equal(a, c) for a, b, c in zip(o1, o2, o4))
        # A different action changes the course of things (the restore is not a no-op).
        assert np.abs(x_down - x1).max() > 1e-2
    finally:
        u.discard_state(state)


def test_a_plan_leaves_the_driven_episode_untouched(env):
    u = env.unwrapped
    rules = resolve_policy("baseline-belly-push", env)
    runs = []
    for plan in (False, True):
        obs, _ = u.reset(seed=7)
        obs = _drive(u, rules, obs, 60)[1][-1].copy()
        if plan:
            expert = SamplingExpert(u, PlannerSettings(horizon=8, keep_progress=50.0))  # searches every primitive
            expert.plan(obs)
            assert expert.searches == 1 and u.step_count == 60
        runs.append(_drive(u, rules, obs, 20)[0])
    # The episode is only read (into the planner's twin), never restored: it steps on bit for bit.
    assert np.array_equal(runs[0], runs[1])


def test_a_twin_continues_the_episode_closely_and_refuses_another_config(env):
    u = env.unwrapped
    rules = resolve_policy("baseline-belly-push", env)
    twin = FlipperEnv(u.config)
    try:
        for seed in (11, 12):  # the second episode has another course: the twin rebuilds its world
            obs, _ = u.reset(seed=seed)
            obs = _drive(u, rules, obs, 100)[1][-1].copy()
            twin.continue_from(u)
            assert twin.course is u.course and twin.step_count == u.step_count == 100
            x_twin, o_twin = _drive(twin, rules, obs, 10)
            x_env, o_env = _drive(u, rules, obs, 10)
            # The twin's contact solver starts cold, so it follows closely, not exactly.
            assert np.abs(x_twin - x_env).max() < 0.02
            assert np.abs(o_twin[0] - o_env[0]).max() < 0.2
    finally:
        twin.close()
    other = FlipperEnv(u.config, terrain="flat")
    try:
        with pytest.raises(ValueError, match="same config"):
            other.continue_from(u)
    finally:
        other.close()


def test_expert_keeps_the_rules_where_they_progress_and_searches_where_they_stall(env):
    u = env.unwrapped
    expert = SamplingExpert(u, PlannerSettings(horizon=10))
    obs, _ = u.reset(seed=3, options={"terrain": "flat"})
    for _ in range(30):
        obs, *_ = u.step(expert(obs))
    assert expert.plans >= 3 and expert.searches == 0  # flat ground at speed: the rules alone
    # Asked for a progress it cannot make, it searches every primitive and returns one of them.
    slow = SamplingExpert(u, PlannerSettings(horizon=10, keep_progress=50.0))
    offset = slow.plan(obs.copy())
    assert slow.searches == 1 and slow.rollout_steps >= 10 * 10
    assert tuple(offset) in {(0.0, 0.0, 0.0), *PRIMITIVES}


class _Scripted(SamplingExpert):
    """Rollout outcomes by (offset, held steps, steps handed back to the rules), no physics."""

    def __init__(self, env, outcomes, settings):
        super().__init__(env, settings)
        self.outcomes, self.asked = outcomes, []

    def _rollout(self, env, root, obs, offset, steps=None, then=0):
        key = (tuple(float(v) for v in offset), self.settings.horizon if steps is None else steps, then)
        self.asked.append(key)
        progress, tipped = self.outcomes.get(key, (0.0, False))
        return Rollout(key[0], progress, tipped, False, 0.1, 0.1)


@pytest.mark.parametrize(
    "longer, chosen",
    [
        ({}, (0.0, 0.0, 0.0)),  # lurches on for the horizon, then less far than the rules: the rules
        ({((0.5, 0.0, 0.0), 12, 0): (0.9, False)}, (0.5, 0.0, 0.0)),  # held, it still beats them
        ({((0.5, 0.0, 0.0), 6, 6): (0.9, False)}, (0.5, 0.0, 0.0)),  # handed back to the rules, too
        ({((0.5, 0.0, 0.0), 12, 0): (0.9, True)}, (0.0, 0.0, 0.0)),  # further on it tips over
    ],
)
def test_a_primitive_replaces_the_rules_only_if_it_beats_them_over_the_longer_look(env, longer, chosen):
    u = env.unwrapped
    u.reset(seed=5)
    settings = PlannerSettings(horizon=6, lookahead=12)
    # Over the horizon the rules stall (0 m) and front-up gets on (0.3 m); over the
    # longer look the rules cross (0.6 m) and front-up, held or not, reaches 0.4 m unless told.
    outcomes = {((0.0, 0.0, 0.0), 6, 0): (0.0, False), ((0.5, 0.0, 0.0), 6, 0): (0.3, False),
                ((0.0, 0.0, 0.0), 12, 0): (0.6, False), ((0.5, 0.0, 0.0), 12, 0): (0.4, False), ((0.5, 0.0, 0.0), 6, 6): (0.4, False)}
    expert = _Scripted(u, {**outcomes, **longer}, settings)
    offset = expert.plan(np.zeros(u.observation_space.shape, dtype=np.float32))
    assert tuple(offset) == chosen and expert.searches == 1
    assert expert.overrides == (chosen != (0.0, 0.0, 0.0))
    assert {((0.0, 0.0, 0.0), 12, 0), ((0.5, 0.0, 0.0), 12, 0), ((0.5, 0.0, 0.0), 6, 6)} <= set(expert.asked)
    # Without the longer look, the horizon's winner is taken as it is.
    short = _Scripted(u, outcomes, PlannerSettings(horizon=6, lookahead=0))
    assert tuple(short.plan(np.zeros(u.observation_space.shape, dtype=np.float32))) == (0.5, 0.0, 0.0)


def test_expert_is_an_eval_policy(env):
    assert isinstance(resolve_policy("expert", env), SamplingExpert)


@pytest.mark.slow
def test_expert_crosses_a_course_the_rules_get_stuck_on():
    e = make_eval_env("mixed", (0.8, 1.0))
    try:
        rules = run_episode(e, resolve_policy("baseline-belly-push", e), 97001)
        expert = run_episode(e, resolve_policy("expert", e), 97001)
    finally:
        e.close()
    assert not rules["success"] and rules["stuck"]
    assert expert["success"]


# -- imitation --------------------------------------------------------------------
def test_demonstrations_file_round_trip_and_refusals(tmp_path):
    d = Demonstrations(np.ones((3, 4)), np.zeros((3, 5)), [1, 1, 2])
    back = Demonstrations.load(d.save(tmp_path / "d.npz"))
    assert np.array_equal(back.obs, d.obs) and np.array_equal(back.seeds, [1, 1, 2]) and len(back + d) == 6
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(ValueError, match="not a demonstrations file"):
        Demonstrations.load(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="3 observations, 2 actions"):
        Demonstrations(np.ones((3, 4)), np.zeros((2, 5)), [1, 1, 2])


@pytest.fixture(scope="module")
def rules_demos():
    return record("baseline-belly-push", [1, 2, 3, 4, 5], env=STEP_COURSE)


def test_recorded_labels_are_the_teachers_actions(rules_demos):
    demos, recs = rules_demos
    assert len(recs) == 5 and len(demos) == sum(r["steps"] for r in recs)
    assert list(np.unique(demos.seeds)) == [1, 2, 3, 4, 5]
    e = make_eval_env(**STEP_COURSE)
    try:
        teacher = resolve_policy("baseline-belly-push", e)
        k = np.linspace(0, len(demos) - 1, 25).astype(int)
        assert np.allclose([teacher(o) for o in demos.obs[k]], demos.actions[k], atol=1e-6)
    finally:
        e.close()


def test_cloning_fits_the_teacher_and_exports_the_same_network(rules_demos, tmp_path):
    demos, _ = rules_demos
    e = make_eval_env(**STEP_COURSE)
    u = e.unwrapped
    try:
        student = fit(demos, u.builder, u.mapping, CloningSettings(hidden=(64, 64), epochs=25, validation_share=0.2))
        first, last = student.history[0], student.history[-1]
        spread = float(demos.actions.var(axis=0).mean())
        # It learns: the loss on held-out episodes falls well below the actions' own variance.
        assert last["validation_mse"] < 0.25 * spread and last["validation_mse"] < first["validation_mse"]
        out = export_student(student, tmp_path / "student", u.builder, u.mapping, 20.0, u.robot, {"method": "test"})
        exported = resolve(out, builder=u.builder)
        k = np.linspace(0, len(demos) - 1, 20).astype(int)
        assert np.allclose([exported(o) for o in demos.obs[k]], [student(o) for o in demos.obs[k]], atol=1e-5)
        # The student drives: DAgger's data comes from its states, labelled by the teacher.
        teacher = resolve_policy("baseline-belly-push", e)
        driven, rec = record_episode(e, teacher, 9, driver=exported)
        assert rec["steps"] == len(driven) and np.allclose(teacher(driven.obs[-1]), driven.actions[-1], atol=1e-6)
    finally:
        e.close()


def test_imitate_command_writes_every_stage_and_refuses_bad_ranges(tmp_path, capsys):
    import json

    from flipperctl.tools.cli import main

    out = tmp_path / "student"
    assert main(["imitate", "--out", str(out), "--teacher", "baseline-belly-push", "--terrain", "step_up", "--difficulty", "0.3", "0.6",
                 "--episodes", "3", "--dagger-iterations", "1", "--dagger-episodes", "2", "--epochs", "3"]) == 0
    log = json.loads((out / "imitation.json").read_text())
    assert [s["driver"] for s in log["stages"]] == ["teacher", "stage_0"] and log["command"].startswith("flipper imitate")
    assert [s["episodes"] for s in log["stages"]] == [3, 2]
    assert (out / "stage_0" / "policy.json").exists() and (out / "stage_1" / "policy.json").exists()
    meta = json.loads((out / "policy.json").read_text())
    assert meta["algo"] == "imitation" and meta["training"]["settings"]["difficulty"] == [0.3, 0.6]
    demos = Demonstrations.load(out / "demonstrations.npz")
    assert len(demos) == log["stages"][-1]["samples"] + log["stages"][0]["samples"]
    assert "3/3 episodes" in capsys.readouterr().out
    assert main(["imitate", "--out", str(tmp_path / "x"), "--difficulty", "0.6", "0.3"]) == 2
    assert main(["imitate", "--out", str(tmp_path / "x"), "--episodes", "0"]) == 2
    assert "--episodes must be at least 1" in capsys.readouterr().err
