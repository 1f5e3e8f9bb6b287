"""The belly-push rule's pitch window, on single-family courses: the shipped TD3's weights (gated
on stairs up) over the plain baseline, over the rule as committed in 1a70cf6 (`v1`), and over the
rule with the rear push kept to a nose-up pitch of less than LIMIT degrees (`v2:LIMIT`).
Training randomisation, seeds 67000+ (no suite uses them).

    python docs/candidates/eighteenth/belly_probe.py FAMILY LO HI N VARIANT[,VARIANT...] [OUT.json]
"""
import json
import math
import sys

import flipperctl.sim  # noqa: F401
from flipperctl.policies.baseline import BaselineController
from flipperctl.policies.evaluation import make_eval_env, run_episode
from flipperctl.policies.runtime import load_policy, policy_path


class PitchWindow(BaselineController):
    """The committed rule, but no rear push with the nose up by more than `limit` degrees."""

    def __init__(self, *a, limit: float, **kw) -> None:
        super().__init__(*a, belly_push=True, **kw)
        self.limit = math.radians(limit)

    def belly_contact(self, obs):
        rear, front = super().belly_contact(obs)
        pitch = float(obs[self.builder.slices["roll_pitch"]][1])
        return rear and pitch > -self.limit, front


family, lo, hi, n = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
variants = sys.argv[5].split(",")
env = make_eval_env(family, (lo, hi))
u = env.unwrapped
results = {}
for v in variants:
    pol = load_policy(policy_path("shipped-td3"), u.robot)
    if v == "v1":
        pol._baseline = BaselineController(u.builder, u.mapping, belly_push=True)
    elif v.startswith("v2:"):
        pol._baseline = PitchWindow(u.builder, u.mapping, limit=float(v[3:]))
    elif v != "plain":
        raise SystemExit(f"unknown variant {v}")
    recs = [run_episode(env, pol, s) for s in range(67000, 67000 + n)]
    results[v] = [dict(seed=r["seed"], success=r["success"], tipped=r["tipped"], stuck=r.get("stuck")) for r in recs]
    print(v, family, sum(r["success"] for r in recs), "of", n, "tipped", sum(r["tipped"] for r in recs), flush=True)
if len(sys.argv) > 6:
    json.dump(dict(family=family, difficulty=[lo, hi], results=results), open(sys.argv[6], "w"), indent=1)
