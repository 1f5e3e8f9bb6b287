"""The privileged expert: a planner that tries flipper actions in the simulator itself.

It is the ceiling every learned policy is measured against: how much of a terrain a
flipper controller can cross when it may look ahead by simulating.  It is not
deployable (it needs the simulator's state and seconds of compute per second of
driving); it answers ``flipper eval --policy expert`` and labels states for imitation.

Every ``replan_every`` control steps it copies the episode into a twin env of the same
config (FlipperEnv.continue_from: the engine's bodies, the belts, the set-point profile,
the filters, the random stream), saves the twin there and rolls out candidate controllers
for ``horizon`` steps from that save, each the hand-made rules (baseline with belly push)
plus a constant offset on the flipper targets and the compliance, a lattice of motion
primitives.  It first rolls out the rules alone; when they make good progress without
nearing a tip-over, it keeps them (most of a course needs no search).  Otherwise it rolls
out every primitive and the last choice.  The best replaces the rules only if it also
beats them over a longer look (``lookahead``), held or handed back to the rules after the
horizon: the rules that slow at a trench's edge and then cross are not traded for a
primitive that gets on faster for 1.5 s and ends in the trench.  It drives with the
choice until the next plan.  Rollouts see the true state: progress along the course, the
goal, a tip-over, the peak pitch and roll.

The episode it drives is only read, never restored, so it runs on the same physics as
every other policy's: a restore starts the contact solver cold, which changes the outcome
where contacts are delicate (trench edges most).  The twin starts each plan cold, so a
rollout predicts the episode closely, not exactly; within a plan every rollout starts from
the same bits (TrackedRobotSim.save_state), so candidates differ by their actions only.
The offsets are a fixed lattice rather than random draws, so an episode's result depends
on its seed only, not on which worker ran it or in what order.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

# Offsets on (front pair, rear pair, compliance) in action units (1 = 60 deg of flipper
# target, or the whole compliance range).  Front up/down, rear up/down, both, and softer.
PRIMITIVES: tuple[tuple[float, float, float], ...] = (
    (0.5, 0.0, 0.0),
    (-0.5, 0.0, 0.0),
    (0.0, 0.5, 0.0),
    (0.0, -0.5, 0.0),
    (0.5, -0.5, 0.0),
    (-0.5, -0.5, 0.0),
    (0.5, 0.5, 0.0),
    (-0.5, 0.5, 0.0),
    (0.0, 0.0, -1.0),
)


@dataclass(frozen=True)
class PlannerSettings:
    horizon: int = 30  # control steps a candidate is rolled out for (1.5 s at 20 Hz)
    replan_every: int = 10  # control steps between plans
    # A primitive that beats the rules over the horizon replaces them only if it also beats
    # them over this longer look (held, or handed back to the rules after the horizon): at
    # a trench edge the rules slow down and then cross, where a primitive that lurches on
    # for 1.5 s ends in the trench.  0 or <= horizon: no check.
    lookahead: int = 60
    # The rules alone are kept when a rollout advances at least this share of the commanded
    # speed and stays below these angles (tip-over ends an episode at 65 deg pitch, 60 deg roll).
    keep_progress: float = 0.5
    safe_pitch: float = 0.75  # rad, 43 deg
    safe_roll: float = 0.5  # rad, 29 deg
    tip_cost: float = 5.0  # m of progress a tip-over costs in a rollout's score
    angle_cost: float = 1.0  # m of progress per rad of peak pitch or roll beyond the safe angles


@dataclass
class Rollout:
    offset: tuple[float, float, float]
    progress: float
    tipped: bool
    goal: bool
    max_pitch: float
    max_roll: float

    def score(self, s: PlannerSettings) -> float:
        over = max(0.0, self.max_pitch - s.safe_pitch) + max(0.0, self.max_roll - s.safe_roll)
        return self.progress - s.tip_cost * self.tipped - s.angle_cost * over + (1.0 if self.goal else 0.0)


class SamplingExpert:
    """Planner for one FlipperEnv (the unwrapped env it drives, only read); call it with the env's observation."""

    blind = False
    residual_scale = 0.0

    def __init__(self, env, settings: PlannerSettings | None = None) -> None:
        from ..runtime.registry import resolve

        self.env = env
        self.settings = settings or PlannerSettings()
        self.rules = resolve("baseline-belly-push", builder=env.builder, mapping=env.mapping, control_hz=env.config.physics.control_hz, robot=env.robot)
        self.control_hz = float(env.config.physics.control_hz)
        self.offset = np.zeros(env.mapping.size)
        self.plans = 0
        self.searches = 0  # plans where the rules alone were not kept
        self.overrides = 0  # searches that chose a primitive over the rules
        self.rollout_steps = 0
        self._twin = None  # the env rollouts run in, built at the first plan

    def _twin_env(self):
        if self._twin is None:
            from ...sim.env import FlipperEnv

            self._twin = FlipperEnv(self.env.config)
            weakref.finalize(self, self._twin.close)
        return self._twin

    def _act(self, obs: np.ndarray, offset) -> np.ndarray:
        a = np.asarray(self.rules(obs), dtype=np.float64)
        off = np.asarray(offset, dtype=np.float64)
        a[0:2] += off[0]
        a[2:4] += off[1]
        a[4] += off[2]
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def _rollout(self, env, root, obs: np.ndarray, offset, steps: int | None = None, then: int = 0) -> Rollout:
        """``offset`` for ``steps`` control steps (default: the horizon), then the rules alone for ``then`` more."""
        env.restore_state(root)
        x0 = env.robot_x
        o = obs.copy()
        tipped = goal = False
        max_pitch = max_roll = 0.0
        held = self.settings.horizon if steps is None else steps
        for i in range(held + then):
            o, _, terminated, _, info = env.step(self._act(o, offset if i < held else (0.0, 0.0, 0.0)))
            self.rollout_steps += 1
            max_pitch = max(max_pitch, abs(info["pitch"]))
            max_roll = max(max_roll, abs(info["roll"]))
            tipped, goal = info["tipped"], info["goal_reached"]
            if terminated:
                break
        return Rollout(tuple(offset), float(env.robot_x - x0), bool(tipped), bool(goal), max_pitch, max_roll)

    def _beats_rules_further(self, env, root, obs: np.ndarray, offset) -> bool:
        """Whether ``offset`` still beats the rules over the longer look (held, or handed back to them)."""
        s = self.settings
        if s.lookahead <= s.horizon:
            return True
        rules = self._rollout(env, root, obs, (0.0, 0.0, 0.0), s.lookahead)
        held = self._rollout(env, root, obs, offset, s.lookahead)
        handed = self._rollout(env, root, obs, offset, s.horizon, s.lookahead - s.horizon)
        return max(held.score(s), handed.score(s)) > rules.score(s)

    def plan(self, obs: np.ndarray) -> np.ndarray:
        """Choose the offset to drive with until the next plan (the driven episode is not touched)."""
        s = self.settings
        env = self._twin_env()
        env.continue_from(self.env)
        root = env.save_state()
        try:
            self.plans += 1
            rules = self._rollout(env, root, obs, (0.0, 0.0, 0.0))
            wanted = s.keep_progress * env.operator.speed * s.horizon / self.control_hz
            if not rules.tipped and (rules.goal or rules.progress >= wanted) and rules.max_pitch < s.safe_pitch and rules.max_roll < s.safe_roll:
                return np.zeros(3)
            self.searches += 1
            tried = [rules]
            candidates = list(PRIMITIVES)
            last = tuple(float(v) for v in self.offset)
            if any(last) and last not in candidates:
                candidates.append(last)
            tried += [self._rollout(env, root, obs, c) for c in candidates]
            best = max(tried, key=lambda r: r.score(s))  # (the first of equals: the rules)
            if best is rules or not self._beats_rules_further(env, root, obs, best.offset):
                return np.zeros(3)
            self.overrides += 1
            return np.asarray(best.offset, dtype=float)
        finally:
            env.discard_state(root)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        env = self.env
        if env.step_count == 0:
            self.offset = np.zeros(3)
        if env.step_count % self.settings.replan_every == 0:
            self.offset = self.plan(np.asarray(obs, dtype=np.float32))
        return self._act(obs, self.offset)
