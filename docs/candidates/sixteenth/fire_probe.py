"""Where the stairs detector fires off stairs: shipped TD3 (ungated) on high steps and rough ground."""
import sys, json
import numpy as np
import flipperctl.sim  # noqa
from flipperctl.policies.evaluation import make_eval_env, resolve_policy

def groups(steps, edge):
    up = steps > edge
    # runs of adjacent rises count as one edge
    return int(np.sum(up[1:] & ~up[:-1]) + up[0])

for terrain, d in [('step_up', 0.85), ('step_up', 1.0), ('rough', 0.9), ('stairs_up', 0.3), ('stairs_up', 1.0)]:
    env = make_eval_env(terrain, (d, d)); pol = resolve_policy('shipped-td3', env); bl = pol._baseline
    fired = g2 = n = 0; shown = 0
    for s in range(63000, 63010):
        obs, info = env.reset(seed=s); done = False
        while not done:
            prof = bl._profile(np.asarray(obs, dtype=np.float32))
            st = np.diff(prof)
            f = bl.stairs_up_ahead(obs); fired += f; n += 1
            ng = groups(st, 0.08); g2 += (ng >= 2 and not np.any(st < -0.08))
            if f and terrain != 'stairs_up' and shown < 3:
                print(terrain, d, s, 'steps', np.round(st, 2).tolist(), 'groups', ng); shown += 1
            obs, r, term, trunc, info = env.step(pol(obs)); done = term or trunc
    print(json.dumps(dict(terrain=terrain, d=d, fired=round(fired / n, 4), two_groups=round(g2 / n, 4))), flush=True)
