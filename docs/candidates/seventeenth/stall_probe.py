"""Where on a flight of stairs up a policy stalls: single-family stairs_up courses, randomised as in
the nominal suites, seeds no suite uses (65000+). For each failed episode: the step of the flight
under the robot's centre where it last made progress, its pitch then, and how much of the last
3 s the stairs gate was shut (for a gated residual policy; the detector's reading for the baseline).

    python docs/candidates/seventeenth/stall_probe.py POLICY LO HI N [OUT.json]
"""
import json
import math
import sys

import numpy as np

import flipperctl.sim  # noqa: F401
from flipperctl.policies.baseline import BaselineController
from flipperctl.policies.evaluation import make_eval_env, resolve_policy
from flipperctl.sim.terrain import APPROACH

spec, lo, hi, n = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
env = make_eval_env("stairs_up", (lo, hi))
pol = resolve_policy(spec, env)
u = env.unwrapped
detector = BaselineController(u.builder, u.mapping, u.config.physics.control_hz)
records = []
for seed in range(65000, 65000 + n):
    obs, info = env.reset(seed=seed)
    seg = u.course.segments[0]
    p = seg.params
    foot = seg.x_start + APPROACH  # x of the first riser
    trace = []  # (x, pitch, shut)
    done = False
    while not done:
        shut = detector.stairs_up_ahead(obs)
        obs, _, term, trunc, info = env.step(pol(obs))
        trace.append((info["x"], info["pitch"], shut))
        done = term or trunc
    xs = np.array([t[0] for t in trace])
    best = int(np.argmax(xs > xs.max() - 0.05))  # the first step within 5 cm of its furthest x: where progress ended
    x_best = float(xs.max())
    rec = dict(
        seed=seed,
        difficulty=round(seg.difficulty, 3),
        angle_deg=round(p["angle_deg"], 1),
        rise=round(p["rise"], 3),
        success=bool(info["goal_reached"]),
        tipped=bool(info["tipped"]),
        stuck=bool(info["stuck"]),
        # Step of the flight under the robot's centre (0 = the first tread; -1 before the first riser; 6 = the top landing).
        centre_step=int(math.floor((x_best - foot) / p["run"])) if x_best >= foot else -1,
        pitch_deg_at_stall=round(math.degrees(trace[best][1]), 1),
        shut_last_3s=round(float(np.mean([t[2] for t in trace[-60:]])), 2),
        shut_whole=round(float(np.mean([t[2] for t in trace])), 2),
    )
    records.append(rec)
    if not rec["success"]:
        print(json.dumps(rec), flush=True)
fails = [r for r in records if not r["success"]]
summary = dict(policy=spec, difficulty=[lo, hi], episodes=n, successes=n - len(fails),
               stall_steps=sorted(r["centre_step"] for r in fails),
               tipped=sum(r["tipped"] for r in fails))
print(json.dumps(summary), flush=True)
if len(sys.argv) > 5:
    json.dump(dict(summary=summary, episodes=records), open(sys.argv[5], "w"), indent=1)
