"""Why robots stall on flights of stairs up in the simulator (a script).

Drives a policy on `stairs_up` courses at each difficulty asked for and, for every episode
that ends stuck, reads at its last step:

- the friction the slope asks for, tan(stair angle) / mu_long (the episode's belt friction
  along the belt): below 1, Coulomb friction alone could hold and push the robot up;
- the belt slip, as a share of the belt speed, over the last second: 1 means the belts
  spin over the nosings while the robot stands;
- the contact normals: the largest angle between an engine normal and the normal of the
  robot's belly, and the sum of the normal forces along the slope as a share of the
  robot's weight (negative: down the slope). On a flat belt resting on nosings every
  normal is the belly's and that sum is 0.

    python -m flipperctl.tools.stairs_stall --policy baseline --difficulties 0.5 0.7 0.9 1.0 --episodes 10

For every difficulty it also reports the flipper stance while climbing: the four flipper
angles averaged over the steps with the nose up more than 15 deg, and how far left and right
differ there. A flight of stairs is left-right symmetric, and so is the robot.

`--flat-belt-normals` runs the same episodes with traction.flat_belt_normals on (sim.tracks).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

STALL_WINDOW = 20  # control steps averaged for the belt slip (1 s at 20 Hz)
CLIMBING_PITCH = math.radians(-15.0)  # nose up beyond this: on the flight (pitch > 0 is nose down)


def stall_state(env) -> dict:
    """The contact and friction figures of the robot where it stands now (see the module's doc)."""
    u = env.unwrapped
    world = u.world
    rot = world.rotation()
    belly, forward = rot[:, 2], rot[:, 0]  # the robot's up and forward axes in the world
    normals, forces = world.contact_normals()
    weight = world.total_mass * world.physics.gravity
    tilt = np.degrees(np.arccos(np.clip(normals @ belly, -1.0, 1.0))) if len(forces) else np.zeros(0)
    angle = u.course.segments[0].params["angle_deg"]
    mu_long = world.traction.friction[0]
    return {
        "angle_deg": float(angle),
        "friction_needed": math.tan(math.radians(angle)) / mu_long,
        "max_normal_tilt_deg": float(tilt.max()) if len(tilt) else 0.0,
        "normal_force_along_slope": float((forces[:, None] * normals).sum(axis=0) @ forward / weight) if len(forces) else 0.0,
    }


def sweep(policy_spec: str, difficulties: list[float], episodes: int, seed: int, config: dict | None = None) -> list[dict]:
    from ..policies.evaluation import make_eval_env, resolve_policy

    rows = []
    for d in difficulties:
        env = make_eval_env("stairs_up", (d, d), config=config)
        try:
            policy = resolve_policy(policy_spec, env)
            goals, stalls, climbing = 0, [], []
            for k in range(episodes):
                obs, _ = env.reset(seed=seed + k)
                slip_share, done, info = [], False, {}
                while not done:
                    obs, _, terminated, truncated, info = env.step(policy(obs))
                    done = terminated or truncated
                    if info["pitch"] < CLIMBING_PITCH:
                        climbing.append(info["flipper_position"])
                    traction = env.unwrapped.world.traction
                    belt = float(np.abs(traction.track_speed).mean())
                    slip_share.append(float(np.abs(traction.last_belt_slip).mean()) / belt if belt > 1e-3 else 0.0)
                goals += bool(info.get("goal_reached"))
                if info.get("stuck"):
                    stalls.append({"seed": seed + k, "slip_share": float(np.mean(slip_share[-STALL_WINDOW:])), **stall_state(env)})
        finally:
            env.close()
        rows.append({"difficulty": d, "episodes": episodes, "goals": goals, "stuck": stalls, **stance(climbing)})
    return rows


def stance(flipper_positions: list[np.ndarray]) -> dict:
    """Mean flipper angles (deg, FLIPPER_NAMES order) over the climbing steps, and the mean
    left-right difference |left - right| over front and rear pairs (deg)."""
    if not flipper_positions:
        return {"climbing_steps": 0, "stance_deg": None, "left_right_deg": None}
    q = np.degrees(np.asarray(flipper_positions))
    lr = 0.5 * (np.abs(q[:, 0] - q[:, 1]) + np.abs(q[:, 2] - q[:, 3]))
    return {"climbing_steps": len(q), "stance_deg": q.mean(axis=0).round(1).tolist(), "left_right_deg": round(float(lr.mean()), 1)}


def _median(stalls: list[dict], key: str) -> float:
    return float(np.median([s[key] for s in stalls])) if stalls else float("nan")


def table(rows: list[dict]) -> str:
    lines = [
        "| difficulty | stair angle | reached the goal | stuck | tan(angle) / mu_long of the stuck (range) | belt slip / belt speed, last second (median) | largest normal tilt off the belly normal (median) | normal forces along the slope / weight (median) | flippers while climbing, FL FR RL RR (deg) | left-right difference while climbing (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["stuck"]
        need = f"{min(x['friction_needed'] for x in s):.2f}-{max(x['friction_needed'] for x in s):.2f}" if s else ""
        angles = [x["angle_deg"] for x in s]
        angle = f"{np.median(angles):.1f} deg" if s else ""
        lines.append(
            f"| {r['difficulty']:.2f} | {angle} | {r['goals']} / {r['episodes']} | {len(s)} | {need} | "
            + (f"{_median(s, 'slip_share'):.2f} | {_median(s, 'max_normal_tilt_deg'):.1f} deg | {_median(s, 'normal_force_along_slope'):+.3f} |" if s else " | | |")
            + (f" {' '.join(f'{a:.0f}' for a in r['stance_deg'])} | {r['left_right_deg']:.1f} |" if r["climbing_steps"] else " | |")
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flipperctl.tools.stairs_stall", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="baseline", help="baseline, shipped, or an exported policy's folder")
    ap.add_argument("--difficulties", type=float, nargs="+", default=[0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    ap.add_argument("--episodes", type=int, default=10, help="episodes per difficulty")
    ap.add_argument("--seed", type=int, default=60000, help="first episode seed (no suite or held-out evaluation uses 60000+)")
    ap.add_argument("--flat-belt-normals", action="store_true", help="simulate with traction.flat_belt_normals on (off by default)")
    ap.add_argument("--json", help="also write the per-episode figures here")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if any(not 0.0 <= d <= 1.0 for d in args.difficulties):
        ap.error("--difficulties must lie in [0, 1]")
    config = {"traction": {"flat_belt_normals": True}} if args.flat_belt_normals else None
    rows = sweep(args.policy, args.difficulties, args.episodes, args.seed, config)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"policy": args.policy, "flat_belt_normals": args.flat_belt_normals, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
