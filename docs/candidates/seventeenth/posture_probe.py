"""Does another climbing posture get the baseline up the flights it stalls on?  The baseline with its
climbing rule (body pitched nose-up past 10 deg) changed: rear flippers at REAR deg instead of -10, and
the front at FRONT deg instead of 5 where it reaches forward over an edge.  Single-family stairs_up
courses at difficulty 0.5-1.0, seeds 65000+ (as stall_probe.py, the same courses).

    python docs/candidates/seventeenth/posture_probe.py N FRONT,REAR [FRONT,REAR ...]
"""
import json
import math
import sys

import numpy as np

import flipperctl.sim  # noqa: F401
from flipperctl.policies.baseline import BaselineController
from flipperctl.policies.evaluation import make_eval_env


class Posture(BaselineController):
    def __init__(self, builder, mapping, control_hz, front_deg, rear_deg):
        super().__init__(builder, mapping, control_hz)
        self.front, self.rear = math.radians(front_deg), math.radians(rear_deg)

    def __call__(self, obs):
        a = super().__call__(obs)
        pitch = float(obs[self.builder.slices["roll_pitch"]][1])
        if pitch >= math.radians(-10.0):
            return a
        cmd = self.mapping.to_command(a)
        t = np.array(cmd.targets, dtype=float)
        if abs(t[0] - math.radians(5.0)) < 1e-3:  # the baseline reaches forward over the edge
            t[0] = t[1] = self.front
        t[2] = t[3] = self.rear
        return self.mapping.to_action(t, cmd.torque_limit)


n = int(sys.argv[1])
env = make_eval_env("stairs_up", (0.5, 1.0))
u = env.unwrapped
for spec in sys.argv[2:]:
    front, rear = (float(v) for v in spec.split(","))
    pol = Posture(u.builder, u.mapping, u.config.physics.control_hz, front, rear)
    ok = []
    for seed in range(65000, 65000 + n):
        obs, info = env.reset(seed=seed)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(pol(obs))
            done = term or trunc
        ok.append(bool(info["goal_reached"]))
    print(json.dumps(dict(front=front, rear=rear, episodes=n, successes=sum(ok), climbed=[65000 + i for i, s in enumerate(ok) if s])), flush=True)
