"""`flipper tune`: hyperparameter sweeps with Optuna (policies.learning.tune).

Wire into the main CLI with ``register(subparsers)``; the subcommand sets ``func``
(``args.func(args) -> int`` exit status).
"""

from __future__ import annotations

import argparse
import sys

TUNE_EPILOG = """\
a sweep file is a training config with a [search] table, for example:

  extends = "td3"
  [search]
  metric = "success_rate"        # or mean_progress, mean_return (maximised)
  timesteps = 100000             # environment steps per trial
  pruner = "median"              # or "none"
  [search.params]
  "hyperparams.learning_rate" = { type = "float", low = 1e-4, high = 3e-3, log = true }
  "hyperparams.batch_size" = { type = "int", low = 64, high = 512, step = 64 }
  "hyperparams.policy_kwargs.net_arch" = { type = "categorical", choices = [[64, 64], [256, 256]] }

the study is stored in RUN/study.db (SQLite); running the same command again continues it, keeping
its trials. Watch or inspect it with optuna-dashboard (pip install optuna-dashboard; it serves on
127.0.0.1:8080):
  optuna-dashboard sqlite:///RUN/study.db

RUN/best.toml extends the sweep's base with the best trial's values only:
  flipper train --algo td3 --config RUN/best.toml --out runs/best --timesteps 1000000

examples:
  flipper tune sweep.toml --trials 20 --out runs/sweep
  flipper tune sweep.toml --trials 20 --out runs/sweep --ray local            # trials side by side on this machine
  flipper tune sweep.toml --trials 40 --out runs/sweep --ray ray://head:10001 --storage postgresql://optuna@head/optuna
(docs/scale_out.md)"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `tune` subcommand to a subparsers object."""
    p = subparsers.add_parser(
        "tune", help="hyperparameter sweep with Optuna over a training config's [search] table (resumable, pruned on held-out evaluations)",
        description="Runs --trials more trials of the Optuna study in --out: each trains the config with the trial's values, "
                    "reports each held-out evaluation to the pruner, and scores the final evaluation. Prints a table of "
                    "the trials and the best values, and writes them to RUN/best.toml.",
        epilog=TUNE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", metavar="CONFIG", help="sweep file: a training config (TOML, or a name in policies/configs/) with a [search] table")
    p.add_argument("--trials", type=int, required=True, help="trials to run now (a study already in --out keeps its trials and gets these more)")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder: study.db, trials/NNNN/ (each trial's training run), best.toml")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage URL (default: sqlite:///RUN/study.db); with a Ray cluster of several machines, a database every node reaches")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run each trial as a Ray task (pip install '.[scale]'): 'local' starts Ray on this machine on loopback only; "
                        "ray://HOST:10001 or HOST:6379 joins a cluster (`ray start --head`)")
    p.set_defaults(func=_tune)


def _tune(args: argparse.Namespace) -> int:
    from ..policies.learning.tune import Sweep, best_values, trials_table, tune, write_best_config

    sweep = Sweep.load(args.config)
    study = tune(sweep, args.out, args.trials, storage=args.storage, ray_address=args.ray, command=["flipper"] + sys.argv[1:])
    print()
    print(trials_table(study, sweep))
    print()
    try:
        values = best_values(study, sweep)
    except ValueError as exc:
        print(f"flipper tune: {exc}", file=sys.stderr)
        return 1
    best = study.best_trial
    print(f"best: trial {best.number}, {sweep.search.metric} {best.value:.4g}")
    for name, value in values.items():
        print(f"  {name} = {value!r}")
    print(f"wrote {write_best_config(study, sweep, args.out)}")
    return 0
