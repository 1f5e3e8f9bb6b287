"""The shipped TD3's network with its correction gated by terrain features, on single-family courses.

Session probe (2026-12-18). Variant `stairs` is the first stairs detector (commit 49a8680: rises
counted one by one); `none` is the network ungated, `baseline` the baseline alone. A second
argument adds steps up, rough ground and a ramp to the stairs courses.
"""
import sys, json, math, time
import numpy as np
import flipperctl.sim  # noqa
from flipperctl.policies.evaluation import make_eval_env, resolve_policy

def features(bl, obs):
    s = bl.builder.slices
    pitch = float(obs[s["roll_pitch"]][1])
    hm = obs[s["heightmap"]].reshape(bl._shape)[:, bl._cols]
    profile = np.median(hm, axis=1)
    ground = float(np.median(profile[bl._under]))
    line = ground - math.tan(pitch) * bl._x[bl._ahead]
    ahead = profile[bl._ahead] - line
    return pitch, float(ahead.max()), float(-ahead.min())

def gated(pol, variant):
    bl = pol._baseline
    def act(obs):
        obs32 = np.asarray(obs, dtype=np.float32).reshape(-1)
        base = bl(obs32); net = pol.network(obs)
        pitch, rise, drop = features(bl, obs32)
        g = np.ones(5, dtype=np.float32)
        climbing = pitch < math.radians(-10.0)
        aligned = rise < 0.04 and drop < 0.04
        if variant == 'slope' and climbing and aligned: g[:] = 0
        if variant == 'slope_front' and climbing and aligned: g[:2] = 0
        if variant == 'noseup' and climbing: g[:] = 0
        if variant == 'baseline': g[:] = 0
        if variant.startswith('stairs'):
            s_ = bl.builder.slices
            prof = np.median(obs32[s_["heightmap"]].reshape(bl._shape)[:, bl._cols], axis=1)
            dp = np.diff(prof)
            if np.sum(dp > 0.08) >= 2 and not np.any(dp < -0.08):
                if variant == 'stairs': g[:] = 0
                elif variant == 'stairs_front': g[:2] = 0
        if variant == 'slope_loose' and pitch < math.radians(-8.0) and rise < 0.06 and drop < 0.06: g[:] = 0
        act.gated += int(g[0] == 0); act.steps += 1
        if variant == 'noseup_front' and climbing: g[:2] = 0
        return np.clip(base + pol.residual_scale * g * net, -1, 1).astype(np.float32)
    act.gated = 0; act.steps = 0
    return act

variants = sys.argv[1].split(',')
plan = [('stairs_up', d, 20) for d in (0.4, 0.55, 0.7, 0.85)] + [('rough', 0.7, 20)] if len(sys.argv) < 3 else [('stairs_up', d, 20) for d in (0.4, 0.55, 0.7, 0.85)] + [('step_up', d, 10) for d in (0.5, 0.7, 0.9)] + [('rough', 0.7, 20), ('ramp', 0.9, 10)]
for terrain, d, n in plan:
    env = make_eval_env(terrain, (d, d))
    pol = resolve_policy('shipped-td3', env)
    for v in variants:
        act = gated(pol, v); ok = 0; t0 = time.time()
        for s in range(61000, 61000 + n):
            obs, info = env.reset(seed=s); done = False
            while not done:
                obs, r, term, trunc, info = env.step(act(obs)); done = term or trunc
            ok += bool(info['goal_reached'])
        print(json.dumps(dict(terrain=terrain, d=d, variant=v, ok=ok, n=n, s=round(time.time() - t0), gated_share=round(act.gated / max(act.steps, 1), 3))), flush=True)
