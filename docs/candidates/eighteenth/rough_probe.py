"""Does a flippers-down stance get the baseline over rough ground where it high-centres?

Single-family `rough` courses, randomised as in the nominal suites, seeds no suite uses (66000+).
VARIANT is `baseline`, `baseline-belly-push` or `stance:DEG[:T]`: the baseline, except that where the heightmap shows
rough ground under or just ahead of the robot (the mean over those rows of the height's standard
deviation across the width exceeds T m, default 0.025; every other family is level across the
width) all four flippers point DEG degrees down at full torque, lifting the belly off the blocks.
Or `belly:DEG[:C]`: the baseline, except that where the heightmap under the rear half of the belly
comes within C m of it (default 0.01; the median over the three rear rows of each row's lower
clearance of the two columns under the belly) and the nose is not down, the rear flippers
point DEG degrees down at full torque. `bellyfront:DEG[:C]` adds the same for the front half
of the belly and the row just ahead of its front face (the second-lowest row clearance: a block is
two rows long), where the columns nearest the tracks stay 0.03 m clearer than those (a block
between the tracks, not an edge across the course): the front flippers point DEG degrees down,
lifting the nose over it.

    python docs/candidates/eighteenth/rough_probe.py VARIANT LO HI N [OUT.json]
"""
import json
import math
import sys

import numpy as np

import flipperctl.sim  # noqa: F401
from flipperctl.policies.baseline import BaselineController
from flipperctl.policies.evaluation import make_eval_env

variant, lo, hi, n = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
env = make_eval_env("rough", (lo, hi))
u = env.unwrapped
base = BaselineController(u.builder, u.mapping, u.config.physics.control_hz)
rows = (base._x >= -0.35) & (base._x <= 0.75)


def roughness(obs: np.ndarray) -> float:
    hm = obs[u.builder.slices["heightmap"]].reshape(base._shape)[:, base._cols]
    return float(np.mean(np.std(hm[rows], axis=1)))


if variant == "baseline":
    pol = base
elif variant == "baseline-belly-push":  # the package's rule (policies.baseline): bellyfront:35:0.02
    pol = BaselineController(u.builder, u.mapping, u.config.physics.control_hz, belly_push=True)
elif variant.startswith("belly"):
    parts = variant.split(":")
    deg = float(parts[1])
    margin = float(parts[2]) if len(parts) > 2 else 0.01
    spec = u.builder.heightmap
    gx, gy = spec.cell_centres()
    body = u.mapping.robot.body
    belly_rows = np.flatnonzero(np.abs(gx[:, 0]) <= 0.5 * body.length + 1e-6)
    rear_rows = belly_rows[gx[belly_rows, 0] < 0]
    front_rows = np.flatnonzero((gx[:, 0] > 0) & (gx[:, 0] <= 0.5 * body.length + spec.resolution + 1e-6))
    belly_cols = np.flatnonzero(np.abs(gy[0]) <= 0.5 * body.width)
    track = u.mapping.robot.track
    track_cols = np.flatnonzero(np.abs(np.abs(gy[0]) - track.y_offset) <= track.width)  # the two columns nearest each track
    with_front = variant.startswith("bellyfront")
    belly_z = body.z_offset - 0.5 * body.height  # belly under the base frame (axle height)
    f = u.mapping.robot.flipper

    def clearance(obs: np.ndarray, rows: np.ndarray, cols: np.ndarray, k: int | None = None) -> float:
        pitch = float(obs[u.builder.slices["roll_pitch"]][1])
        hm = obs[u.builder.slices["heightmap"]].reshape(spec.shape)
        x = gx[rows, 0]
        line = belly_z / math.cos(pitch) - math.tan(pitch) * x
        c = line[:, None] - hm[np.ix_(rows, cols)]
        rowmin = c.min(axis=1)
        return float(np.median(rowmin)) if k is None else float(np.sort(rowmin)[k])

    def rear_clearance(obs: np.ndarray) -> float:
        return clearance(obs, rear_rows, belly_cols)

    def pol(obs):
        a = base(obs)
        pitch = float(obs[u.builder.slices["roll_pitch"]][1])
        if pitch < math.radians(5.0) and rear_clearance(obs) < margin:
            targets = np.array(u.mapping.to_command(a).targets, dtype=float)
            targets[2:] = -math.radians(deg)  # the rear pair (FLIPPER_NAMES order: front left, front right, rear left, rear right)
            a = u.mapping.to_action(targets, f.max_torque)
        front_belly = clearance(obs, front_rows, belly_cols, k=1)  # two rows: a block is 0.2 m long
        if with_front and pitch > math.radians(-12.0) and front_belly < margin \
                and clearance(obs, front_rows, track_cols, k=1) > front_belly + 0.03:
            targets = np.array(u.mapping.to_command(a).targets, dtype=float)
            targets[:2] = -math.radians(deg)
            a = u.mapping.to_action(targets, f.max_torque)
        return a
else:
    parts = variant.split(":")
    deg = float(parts[1])
    thr = float(parts[2]) if len(parts) > 2 else 0.025
    f = u.mapping.robot.flipper

    def pol(obs):
        if roughness(obs) > thr:
            return u.mapping.to_action(np.full(4, -math.radians(deg)), f.max_torque)
        return base(obs)

records = []
for seed in range(66000, 66000 + n):
    obs, info = env.reset(seed=seed)
    seg = u.course.segments[0]
    r_trace, push = [], []
    done = False
    while not done:
        r_trace.append(roughness(obs))
        obs, _, term, trunc, info = env.step(pol(obs))
        done = term or trunc
    rec = dict(seed=seed, difficulty=round(seg.difficulty, 3), amplitude=round(seg.params["amplitude"], 3),
               success=bool(info["goal_reached"]), tipped=bool(info["tipped"]), stuck=bool(info["stuck"]),
               x=round(info["x"], 2), rough_share=round(float(np.mean(np.array(r_trace) > 0.025)), 2))
    records.append(rec)
    print(json.dumps(rec), flush=True)
fails = [r for r in records if not r["success"]]
summary = dict(variant=variant, difficulty=[lo, hi], episodes=n, successes=n - len(fails),
               tipped=sum(r["tipped"] for r in fails), stuck=sum(r["stuck"] for r in fails))
print(json.dumps(summary), flush=True)
if len(sys.argv) > 5:
    json.dump(dict(summary=summary, episodes=records), open(sys.argv[5], "w"), indent=1)
