"""How much room a residual policy has above the baseline (a script).

For every episode of a suite entry that the baseline controller fails, try
``--tries`` controllers of the residual family the learned policies use,
action = clip(baseline(obs) + scale * c, -1, 1), each with one constant c drawn
uniformly from [-1, 1]^5, and count the episodes that at least one of them
crosses. A constant offset is a small subset of what a learned residual can
express (it cannot depend on the state), so the count is a lower bound on
the episodes a residual policy could win back; episodes no offset crosses may
still be crossable.

    python -m flipperctl.tools.headroom --suite nominal --entry mixed --tries 30 --out out/headroom.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..onboard import ActionSpec
from ..policies.evaluation import load_suite, make_eval_env, resolve_policy, run_episode, suite_seeds
from ..policies.residual import DEFAULT_SCALE, combine


def _tries(args: tuple) -> dict:
    entry, seed, offsets, scale = args
    import flipperctl.sim  # noqa: F401

    env = make_eval_env(entry["terrain"], entry["difficulty"], entry.get("config"))
    try:
        base = resolve_policy("baseline", env)
        if run_episode(env, base, seed)["success"]:
            return {"seed": seed, "baseline": True, "crossed_by": []}
        crossed = []
        for k, c in enumerate(offsets):
            c32 = np.asarray(c, dtype=np.float32)
            if run_episode(env, lambda obs, c32=c32: combine(base(obs), c32, scale), seed)["success"]:
                crossed.append(k)
        return {"seed": seed, "baseline": False, "crossed_by": crossed}
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="nominal")
    ap.add_argument("--entry", default="mixed", help="the suite entry's name")
    ap.add_argument("--tries", type=int, default=30, help="constant offsets tried on each episode the baseline fails")
    ap.add_argument("--scale", type=float, default=DEFAULT_SCALE, help="residual scale (the shipped policies': %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the offsets")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default=None, help="write the per-episode result as JSON")
    args = ap.parse_args(argv)
    if args.tries < 1:
        ap.error("--tries must be >= 1")
    suite = load_suite(args.suite)
    names = [e["name"] for e in suite["entry"]]
    if args.entry not in names:
        ap.error(f"suite {suite['name']!r} has no entry {args.entry!r}; it has {', '.join(names)}")
    k = names.index(args.entry)
    entry = suite["entry"][k]
    seeds = suite_seeds(suite, k)
    n = len(seeds)
    offsets = np.random.default_rng(args.seed).uniform(-1.0, 1.0, size=(args.tries, ActionSpec().size)).tolist()
    t0 = time.time()
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(_tries, [(entry, s, offsets, args.scale) for s in seeds]))
    failed = [r for r in results if not r["baseline"]]
    won = [r for r in failed if r["crossed_by"]]
    summary = {
        "suite": suite["name"], "entry": args.entry, "episodes": n, "tries": args.tries, "scale": args.scale,
        "baseline_success": (n - len(failed)) / n, "baseline_failures": len(failed), "won_back_by_an_offset": len(won),
        "success_if_won_back": (n - len(failed) + len(won)) / n, "minutes": (time.time() - t0) / 60.0,
    }
    print(f"{suite['name']} / {args.entry}: the baseline crosses {n - len(failed)} of {n}; of the {len(failed)} it fails, "
          f"{len(won)} are crossed by at least one of {args.tries} constant offsets (scale {args.scale}): "
          f"{100 * summary['success_if_won_back']:.0f}% if a residual won those back. {summary['minutes']:.1f} min.")
    for r in failed:
        print(f"  seed {r['seed']}: crossed by {len(r['crossed_by'])} of {args.tries} offsets")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"summary": summary, "episodes": results, "offsets": offsets}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
