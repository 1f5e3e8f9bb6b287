"""Simulated episodes as MCAP files that open in Foxglove: the course, the robot's pose, IMU,
flipper joint states, set-points and the estimator, on the topics the robot's telemetry uses
(onboard.mcap_channels), so one Foxglove layout (docs/foxglove_layout.json) opens both.

An episode is re-run from its seed with its policy, as the videos of ``flipper eval --video``
are, and recorded at every control step, stamped with the simulator's time.  The file says
whether the re-run ended as the evaluated episode did (steps and outcome); a mismatch is
also a warning on /safety.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...onboard.mcap_channels import McapRecorder

VISIBLE_DEPTH = 0.5  # m of each floor box drawn below the lowest top: the boxes reach 3 m down


def course_boxes(course: Any) -> list[tuple[tuple[float, float, float], tuple[float, float, float], float]]:
    """A sim.terrain.Course as (centre, half extents, pitch) boxes for McapRecorder.scene, cut
    off VISIBLE_DEPTH below the lowest box top (the solid ground below adds nothing to see)."""
    boxes = list(course.boxes)
    if not boxes:
        return []
    floor = min(b.centre[2] + b.half_extents[2] for b in boxes) - VISIBLE_DEPTH
    out = []
    for b in boxes:
        (cx, cy, cz), (hx, hy, hz) = b.centre, b.half_extents
        top, bottom = cz + hz, max(cz - hz, floor)
        if b.pitch:  # a rotated box keeps its shape
            top, bottom = cz + hz, cz - hz
        out.append(((cx, cy, 0.5 * (top + bottom)), (hx, hy, 0.5 * (top - bottom)), float(b.pitch)))
    return out


def record_episode(env: Any, policy: Any, seed: int, path: str | Path, record: dict | None = None,
                   metadata: dict[str, str] | None = None) -> dict:
    """Re-run the episode of ``seed`` with ``policy`` on ``env`` (a FlipperEnv, wrapped or not)
    and write it to ``path``; returns {"path", "steps", "success", "matches_record"}."""
    u = env.unwrapped
    obs, info = env.reset(seed=seed)
    meta = {"seed": str(seed), "terrain": str(info.get("terrain")), "difficulty": f"{float(info.get('difficulty', float('nan'))):.4f}",
            "clock": "simulator time", **(metadata or {})}
    with McapRecorder(path, robot=u.robot, metadata=meta) as rec:
        rec.scene(0.0, course_boxes(u.course))
        rec.log(0.0, "info", f"episode start: {info.get('terrain')} at difficulty {meta['difficulty']}, seed {seed}", name="episode")
        _record_step(rec, env, 0.0, np.zeros(u.mapping.size), info, policy_step=False)
        steps, done, last = 0, False, info
        while not done:
            action = np.asarray(policy(obs), dtype=float)
            obs, _, terminated, truncated, last = env.step(action)
            steps += 1
            done = terminated or truncated
            _record_step(rec, env, float(last["time"]), action, last, policy_step=True)
            if last.get("invalid_action"):
                rec.log(float(last["time"]), "warning", "invalid action replaced by hold", name="safety_state")
        t_end = float(last.get("time", 0.0))
        success = bool(last.get("goal_reached", False))
        ending = "reached the goal" if success else "tipped over" if last.get("tipped") else "stuck" if last.get("stuck") else "ran out of time"
        rec.log(t_end, "info" if success else "warning", f"episode end after {steps} steps: {ending}", name="episode")
        matches = None
        if record is not None:
            matches = record.get("steps") == steps and bool(record.get("success")) == success
            if not matches:
                rec.log(t_end, "warning", f"this re-run differs from the evaluated episode ({record.get('steps')} steps, "
                        f"success {record.get('success')})", name="episode")
    return {"path": str(path), "steps": steps, "success": success, "matches_record": matches}


def _record_step(rec: McapRecorder, env: Any, t: float, action: np.ndarray, info: dict, *, policy_step: bool) -> None:
    u = env.unwrapped
    world = u.world
    st = world.true_state()
    reading = getattr(u, "_reading", None)  # the noisy sensor reading the estimator saw this step
    if reading is not None:
        rec.imu(t, reading.gyro, reading.accel, reading.orientation_rpy)
    rec.joints(t, st.flipper_position, st.flipper_velocity, st.flipper_torque, st.track_position, st.track_velocity,
               base_pose=(world.base_frame_position(), st.orientation))
    targets = u.trajectory.target
    rec.command(t, targets, targets, float(info.get("torque_limit", u.robot.flipper.max_torque)),
                None, action, policy_step)
    est = u.estimate
    rec.estimate(t, est.roll, est.pitch, est.forward_speed)


def parse_episodes(spec: str, records: Sequence[dict]) -> list[dict]:
    """The records ``spec`` chooses: 'all', 'failures', 'first', or comma-separated episode indices."""
    spec = spec.strip()
    if spec == "all":
        return list(records)
    if spec == "failures":
        return [r for r in records if not r.get("success")]
    if spec == "first":
        return list(records[:1])
    try:
        wanted = {int(v) for v in spec.split(",") if v.strip()}
    except ValueError:
        raise ValueError(f"--mcap-episodes must be all, failures, first or comma-separated episode indices, not {spec!r}") from None
    by_index = {r.get("episode"): r for r in records}
    missing = sorted(wanted - set(by_index))
    if missing:
        raise ValueError(f"--mcap-episodes: no episode {', '.join(map(str, missing))} in this evaluation (0-{len(records) - 1})")
    return [by_index[i] for i in sorted(wanted)]


def write_episode_mcaps(policy_spec: str, suite: dict, records: Iterable[dict], out: str | Path) -> list[dict]:
    """One MCAP per record, ``out``/episode_INDEX.mcap, re-run from each record's suite entry and
    seed; each record gets its file's path under "mcap"."""
    from .evaluation import make_eval_env, resolve_policy

    out = Path(out)
    entries = {e["name"]: e for e in suite["entry"]}
    written = []
    for r in records:
        entry = entries[r["entry"]]
        env = make_eval_env(entry["terrain"], entry["difficulty"], entry.get("config"))
        try:
            policy = resolve_policy(policy_spec, env)
            res = record_episode(env, policy, r["seed"], out / f"episode_{r['episode']}.mcap", r,
                                 {"policy": policy_spec, "suite": str(suite.get("name")), "entry": r["entry"], "episode": str(r["episode"])})
        finally:
            env.close()
        r["mcap"] = res["path"]
        written.append(res)
    return written
