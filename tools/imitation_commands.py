"""`flipper imitate`: a student network learns the privileged expert (behaviour cloning, then DAgger).

Wire into the main CLI with ``register(subparsers)``.
"""

from __future__ import annotations

import argparse
import time

IMITATE_EPILOG = """\
examples:
  flipper imitate --out runs/student                                  # the expert teaches, mixed courses
  flipper imitate --out runs/student --difficulty 0.4 1.0 --episodes 80 --dagger-iterations 1 --workers 2
  flipper imitate --out runs/quick --teacher baseline-belly-push --episodes 10 --dagger-iterations 0
  flipper eval --policy runs/student --suite hard_mixed_200            # the student is an exported policy

The expert plans with the simulator: about 5-30 s per episode on one core, so the
demonstrations take most of the time (--workers spreads them over processes).
OUT holds the final student (policy.safetensors + policy.json), every stage's student
(stage_K/), the demonstrations (demonstrations.npz) and imitation.json (per stage: episodes,
the driver's success and tip-overs, samples, wall time)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "imitate", help="teach a deployable student network from the privileged expert (behaviour cloning, then DAgger)",
        description="Records the teacher's demonstrations on training seeds, fits the student actor on the onboard observation, "
                    "then lets the student drive and the teacher label what it reaches (DAgger), and exports the student.",
        epilog=IMITATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, help="folder for the student, its stages and its demonstrations")
    p.add_argument("--teacher", default="expert", help="the policy that labels: 'expert' (default), or any name `flipper eval --policy` takes")
    p.add_argument("--terrain", default="mixed", help="terrain family of the courses (default: mixed)")
    p.add_argument("--difficulty", type=float, nargs=2, default=(0.0, 1.0), metavar=("LOW", "HIGH"), help="difficulty range (default: 0 1)")
    p.add_argument("--episodes", type=int, default=60, help="demonstrations by the teacher driving (default: 60)")
    p.add_argument("--dagger-iterations", type=int, default=2, help="rounds of the student driving and the teacher labelling (default: 2)")
    p.add_argument("--dagger-episodes", type=int, default=30, help="episodes per DAgger round (default: 30)")
    p.add_argument("--epochs", type=int, default=30, help="passes over the data per fit (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="seed of the network's initialisation and batches (default: 0)")
    p.add_argument("--workers", type=int, default=1, help="processes that record episodes (default: 1)")
    p.set_defaults(func=_imitate)


def _imitate(args) -> int:
    from ..policies.learning.imitation import CloningSettings, ImitationSettings, imitate

    for name in ("episodes", "dagger_episodes", "epochs", "workers"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1, not {getattr(args, name)}")
    if args.dagger_iterations < 0:
        raise ValueError(f"--dagger-iterations must be 0 or more, not {args.dagger_iterations}")
    low, high = args.difficulty
    if not 0.0 <= low <= high <= 1.0:
        raise ValueError(f"--difficulty {low} {high}: needs 0 <= LOW <= HIGH <= 1")
    settings = ImitationSettings(
        teacher=args.teacher, terrain=args.terrain, difficulty=(low, high), episodes=args.episodes,
        dagger_iterations=args.dagger_iterations, dagger_episodes=args.dagger_episodes, workers=args.workers,
        cloning=CloningSettings(epochs=args.epochs, seed=args.seed),
    )
    t0 = time.time()
    out = imitate(args.out, settings, log=lambda line: print(f"[{time.time() - t0:6.0f} s] {line}", flush=True), command=args.command_line)
    print(f"student: {out}")
    return 0
