"""The `flipper` command line: composes the layers; holds no logic of its own.

Each subcommand imports what it needs when it runs, so `flipper --help` and the
hardware commands never pull in the simulator or stable-baselines3.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

DEFAULT_TIMESTEPS = 200_000  # flipper train without --timesteps


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: a policy drives the simulated robot over a mixed course (summary, plot, video)",
        description="Runs the shipped policy on the embedded default and writes a summary table, a plot and an mp4.",
    )
    p.add_argument("--out", default="out/demo", help="folder for the plot, the video and summary.json (default: out/demo)")
    p.add_argument("--seed", type=int, default=1, help="seed of the first course (default: 1)")
    p.add_argument("--courses", type=int, default=3, help="how many mixed courses to drive (default: 3)")
    p.add_argument("--policy", default="shipped", help="'shipped' (the shipped TD3 policy), 'baseline', or an exported policy folder")
    p.add_argument("--no-video", action="store_true", help="skip the mp4 (rendering is the slowest part)")
    p.add_argument("--sim-only", action="store_true", help="drive the simulator directly instead of through the virtual CAN bus")
    p.add_argument("--in-process", action="store_true",
                   help="run the virtual robot in this process on python-can's virtual bus, instead of in a process of its own served on 127.0.0.1")
    p.add_argument("--telemetry", choices=("mcap", "csv"), default="mcap",
                   help="the first course's telemetry: mcap (opens in Foxglove: docs/deploy.md) or csv (default: mcap)")
    p.set_defaults(func=_demo)


def _demo(args) -> int:
    from ..integration.demo import run_demo

    return run_demo(args.out, seed=args.seed, courses=args.courses, policy=args.policy, video=not args.no_video, sim_only=args.sim_only,
                    telemetry=args.telemetry, in_process=args.in_process)


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train an A2C or TD3 flipper policy with stable-baselines3", description="Train a policy; checkpoints, TensorBoard logs and held-out evaluations go to --out.")
    p.add_argument("--algo", choices=["a2c", "td3"], default=None, help="learning algorithm (required without --recipe)")
    p.add_argument("--recipe", default=None, metavar="NAME",
                   help="make a policy from nothing by a recipe (policies/recipes/NAME.toml): the expert's demonstrations, imitation, "
                        "TD3 fine-tuning, the held-out choice of checkpoint; --out and --seed apply, the recipe states the rest")
    p.add_argument("--config", default=None, help="hyperparameter TOML file, or the name of a shipped one (a2c, td3); default: the algo's")
    p.add_argument("--env", default=None, help="environment id (default: the config's, Flipper-Mixed-v0)")
    p.add_argument("--reward", default=None, choices=["sparse", "dense", "shaped", "custom"], help="reward preset (default: the config's)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--timesteps", type=int, default=None, help=f"total environment steps (default: {DEFAULT_TIMESTEPS})")
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this much wall time (default: the config's; 0: no limit)")
    p.add_argument("--stop-at-step", type=int, default=None, metavar="STEPS",
                   help="stop at this environment step, where a run's wall-time limit stopped it (reproduces that run's final model exactly)")
    p.add_argument("--n-envs", type=int, default=None, help="parallel environments (default: the config's)")
    p.add_argument("--no-randomization", action="store_true", help="train with domain randomisation off")
    p.add_argument("--init-policy", default=None, metavar="POLICY",
                   help="TD3: start the actor from this exported policy (a `flipper imitate` stage) and keep its observation normalisation")
    p.add_argument("--plant", default=None, metavar="PLANT", help="train (and pick checkpoints) on a plant file's dynamics and sensors, laid over the "
                   "config's: `flipper identify`'s output centres the randomisation on the identified robot; or a shipped plant's name (sim/plants)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args) -> int:
    from ..policies.learning.training import TrainConfig, train

    if args.recipe is not None:
        return _train_recipe(args)
    if args.algo is None:
        raise SystemExit("error: flipper train needs --algo (a2c or td3), or --recipe NAME")
    cfg = TrainConfig.load(args.config or args.algo)
    if cfg.algo != args.algo:
        raise SystemExit(f"error: config {args.config} is for {cfg.algo}, not {args.algo}")
    if args.max_minutes is not None:
        cfg.max_minutes = args.max_minutes
    if args.n_envs is not None:
        cfg.n_envs = args.n_envs
    if args.no_randomization:
        cfg.env_kwargs = dict(cfg.env_kwargs, randomize=False)
    if args.init_policy is not None:
        cfg.init_policy = args.init_policy
    if args.plant:
        from ..onboard.schema import merge

        cfg.env_kwargs = dict(cfg.env_kwargs, config=merge(cfg.env_kwargs.get("config") or {}, _plant_or_exit(args.plant)))
    summary = train(
        cfg,
        args.out,
        seed=args.seed,
        timesteps=DEFAULT_TIMESTEPS if args.timesteps is None else args.timesteps,
        resume=args.resume,
        reward=args.reward,
        env_id=args.env,
        progress_bar=not args.no_progress,
        command=["flipper"] + sys.argv[1:],
        stop_at_step=args.stop_at_step,
    )
    print(json.dumps(summary, indent=2))
    return 0


def _train_recipe(args) -> int:
    from ..policies.learning.recipe import run_recipe

    given = [flag for flag, value in (("--algo", args.algo), ("--config", args.config), ("--env", args.env), ("--reward", args.reward),
                                      ("--resume", args.resume), ("--init-policy", args.init_policy), ("--plant", args.plant),
                                      ("--no-randomization", args.no_randomization), ("--n-envs", args.n_envs), ("--timesteps", args.timesteps),
                                      ("--max-minutes", args.max_minutes is not None), ("--stop-at-step", args.stop_at_step is not None)) if value]
    if given:
        raise SystemExit(f"error: --recipe states the training itself; drop {', '.join(given)}")
    t0 = time.time()
    record = run_recipe(args.recipe, args.out, seed=args.seed, command=args.command_line, progress_bar=not args.no_progress,
                        log=lambda line: print(f"[{(time.time() - t0) / 60:5.1f} min] {line}", flush=True))
    print(json.dumps({k: record[k] for k in ("policy", "chosen_checkpoint", "wall_minutes")}, indent=2))
    return 0


def _plant_or_exit(plant: str) -> dict:
    """The plant file's config, or the command's exit with what is wrong with it."""
    from ..sim.config import load_plant

    try:
        return load_plant(plant)
    except (OSError, ValueError) as exc:
        raise SystemExit(f"error: --plant {plant}: {exc}") from None


def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="evaluate a policy (or the baseline) on a suite of terrains", description="Runs the episodes a suite file describes and writes per-episode records and a summary.")
    p.add_argument("--policy", required=True, help="an exported policy folder, 'baseline', 'baseline-belly-push', "
                   "'shipped-td3' / 'shipped-a2c' / 'shipped-td3-ensemble', or 'expert' (the planner that simulates ahead: "
                   "the ceiling, about 5-30 s per episode)")
    p.add_argument("--suite", default="nominal", help="suite TOML file or a shipped suite name: nominal, hard, shifted (default: nominal)")
    p.add_argument("--episodes", type=int, default=None, help="episodes per suite entry (default: the suite's)")
    p.add_argument("--seed", type=int, default=None, help="first seed (default: the suite's held-out seeds)")
    p.add_argument("--plant", default=None, metavar="PLANT", help="run every episode of the suite on this plant: a plant file "
                   "(`flipper identify` writes one) or a shipped plant's name (sim/plants), laid over each entry's config")
    p.add_argument("--json", dest="json_out", default=None, help="write records and summary to this JSON file")
    p.add_argument("--markdown", default=None, help="write a markdown table to this file")
    p.add_argument("--plots", default=None, help="folder for plots (success by terrain and difficulty, episode traces)")
    p.add_argument("--video", default=None, help="comma-separated episode indices to record as mp4 into --plots (or ./)")
    p.add_argument("--mcap", default=None, metavar="DIR", help="write episodes as MCAP files for Foxglove into DIR (episode_INDEX.mcap: "
                   "course, pose, IMU, joints, set-points, estimate; re-run from their seeds as videos are; docs/deploy.md)")
    p.add_argument("--mcap-episodes", default="all", metavar="WHICH", help="with --mcap: all, failures, first, or comma-separated episode indices (default: all)")
    p.add_argument("--workers", type=int, default=1, help="processes to run episodes in (default: 1); with --ray: the chunks "
                   "each entry is split into (default: the cluster's CPUs) and, with --ray local, its CPUs")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="spread the episodes over Ray tasks, with the same records as a local run (pip install '.[scale]'): "
                        "'local' starts Ray on this machine on loopback only; ray://HOST:10001 or HOST:6379 joins a cluster "
                        "(`ray start --head`; docs/scale_out.md)")
    p.set_defaults(func=_eval)


def _eval(args) -> int:
    from ..policies.learning.evaluation import main_eval

    if not args.ray:
        return main_eval(args)
    from ..policies.learning.ray_cluster import LOCAL, episodes_on

    with episodes_on(args.ray, num_cpus=args.workers if args.ray == LOCAL and args.workers > 1 else None):
        return main_eval(args)


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="export a trained model to safe weights + metadata", description="Writes policy.safetensors and policy.json; the robot loads only these.")
    p.add_argument("--run", default=None, help="a training run folder (uses final_model.zip, final_vecnormalize.pkl, run.json)")
    p.add_argument("--checkpoint", type=int, default=None, metavar="STEPS", help="with --run: export checkpoints/model_STEPS_steps.zip instead of the final model")
    p.add_argument("--model", default=None, help="a stable-baselines3 zip (instead of --run); a run.json beside it or one folder up is used")
    p.add_argument("--vecnormalize", default=None, help="the run's VecNormalize statistics (with --model)")
    p.add_argument("--policy", default=None, help="an exported policy folder or 'shipped-td3' / 'shipped-a2c' / 'shipped-td3-ensemble' (with --mirror-average, --residual-gate or --belly-push: re-export it)")
    p.add_argument("--mirror-average", action="store_true", help="the exported policy averages its action with its mirrored action on the mirrored observation (left-right symmetric)")
    p.add_argument("--residual-gate", default=None, metavar="GATE", help="with --policy: re-export a residual policy with its correction shut off where GATE says (stairs_up: on a flight of stairs up)")
    p.add_argument("--belly-push", action="store_true", help="with --policy: re-export a residual policy over the baseline with its belly_push rule (flippers push down where the terrain reaches the belly)")
    p.add_argument("--ensemble", nargs="+", default=None, metavar="POLICY", help="exported policy folders (or shipped names) whose network outputs the exported policy averages")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_export)


def _export(args) -> int:
    from ..policies.learning.export import export_ensemble, export_gated, export_mirror_averaged, export_model, export_with_belly_push
    from ..policies.runtime.exported import policy_path
    from ..policies.learning.training import checkpoint_files, checkpoint_steps

    if args.ensemble:
        if args.run or args.model or args.policy or args.mirror_average or args.residual_gate or args.belly_push:
            raise SystemExit("error: --ensemble takes exported policies only (export each member first, mirror-averaged or not; gate the ensemble after)")
        out = export_ensemble([policy_path(p) for p in args.ensemble], args.out)  # (a refusal is a ValueError: exit 2)
        print(f"exported an ensemble of {len(args.ensemble)} to {out}")
        return 0
    if args.policy:
        if args.run or args.model or sum((args.mirror_average, bool(args.residual_gate), args.belly_push)) != 1:
            raise SystemExit("error: --policy re-exports an exported policy and goes with one of --mirror-average, --residual-gate or --belly-push")
        if args.mirror_average:
            print(f"exported to {export_mirror_averaged(policy_path(args.policy), args.out)}")
        elif args.belly_push:
            print(f"exported to {export_with_belly_push(policy_path(args.policy), args.out)}")
        else:
            print(f"exported to {export_gated(policy_path(args.policy), args.out, args.residual_gate)}")
        return 0
    if args.residual_gate or args.belly_push:
        raise SystemExit("error: --residual-gate and --belly-push go with --policy (a training run's are in its config)")
    if args.run:
        run = Path(args.run)
        if args.checkpoint is None:
            model, vn = run / "final_model.zip", run / "final_vecnormalize.pkl"
        else:
            model, vn = checkpoint_files(run, args.checkpoint)
        if not model.exists():
            raise SystemExit(f"error: no {model}; checkpoints in {run}: {checkpoint_steps(run) or 'none'}")
        out = export_model(model, args.out, vn if vn.exists() else None, run / "run.json", args.mirror_average)
    elif args.model:
        if args.checkpoint is not None:
            raise SystemExit("error: --checkpoint goes with --run")
        # The run's settings (residual scale, algo, training config) are in its
        # run.json: without it a residual policy would export as a plain one.
        model = Path(args.model)
        run_json = next((d / "run.json" for d in (model.parent, model.parent.parent) if (d / "run.json").exists()), None)
        if run_json is None:
            print(f"note: no run.json beside {model} or one folder up: exported without the training config (no residual)")
        out = export_model(model, args.out, args.vecnormalize, run_json, args.mirror_average)
    else:
        raise SystemExit("error: give --run, --model or --policy")
    print(f"exported to {out}")
    return 0


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: each records its results in benchmarks/; `report` renders BENCHMARKS.md from them",
                       description="Each benchmark writes benchmarks/AREA.json (the command, the machine, the date, the load and the figures); "
                                   "`flipper bench report` renders BENCHMARKS.md from those files.")
    bsub = p.add_subparsers(dest="bench", required=True)
    s = bsub.add_parser("sim", help="simulator throughput against raw pybullet stepping", description="Env steps/s vs raw pybullet physics steps/s on the same robot and course, one core.")
    s.add_argument("--seconds", type=float, default=10.0, help="seconds per measurement (default: 10)")
    s.add_argument("--terrain", default="mixed", help="terrain family (default: mixed)")
    s.add_argument("--repeats", type=int, default=3, help="alternating repeats, the median is reported (default: 3)")
    s.add_argument("--workers", type=int, default=2, help="processes stepping one env each at the same time, their rates summed; 0: none (default: 2)")
    s.add_argument("--out", default=None, help="result file (default: benchmarks/sim_throughput.json)")
    s.set_defaults(func=_bench_sim)
    rs = bsub.add_parser("resets", help="resident memory over many episode resets", description="RSS of one process over N env resets after a warm-up.")
    rs.add_argument("--resets", type=int, default=1000, help="resets measured after the warm-up (default: 1000)")
    rs.add_argument("--terrain", default="mixed", help="terrain family (default: mixed)")
    rs.add_argument("--out", default=None, help="result file (default: benchmarks/reset_memory.json)")
    rs.set_defaults(func=_bench_resets)
    from ..hardware import benchmark as hardware_benchmark
    from ..integration import agreement, fault_matrix, gc_benchmark, identification_benchmark, soak, split_benchmark
    from ..policies.learning import learner_benchmark

    h = bsub.add_parser("hardware", help="control-loop timing against the virtual robot (60 s at 100 Hz)", description="Period jitter, TPDO-to-RPDO latency and bus load of the deploy loop against the virtual robot in real time.")
    hardware_benchmark.add_arguments(h)
    h.add_argument("--out", default=None, help="result file (default: benchmarks/hal_timing.json)")
    h.set_defaults(func=_bench_hardware)
    from ..policies.learning import train_benchmark

    tr = bsub.add_parser("train", help="training rate against the env capacity of each config", description=train_benchmark.__doc__.split("\n\n")[0])
    train_benchmark.add_arguments(tr)
    tr.set_defaults(func=_bench_train)
    cu = bsub.add_parser("curves", help="held-out success against learning time of training runs, in one plot",
                         description="Learning curves of training runs against wall-clock time (their evaluations' time excluded), as a figure and a result file.")
    train_benchmark.add_curve_arguments(cu)
    cu.set_defaults(func=_bench_curves)
    le = bsub.add_parser("learner", help="ms per TD3 gradient step by torch thread count", description=learner_benchmark.__doc__.splitlines()[0])
    learner_benchmark.add_arguments(le)
    le.add_argument("--out", default=None, help="result file (default: benchmarks/learner.json)")
    le.set_defaults(func=_bench_learner)
    po = bsub.add_parser("policies", help="evaluate the baselines the shipped policies are compared with", description="Evaluates `baseline` and every baseline a shipped policy stands on, on the comparison suites, into benchmarks/eval/; files already there are kept (evaluation is deterministic by seed) unless --force.")
    po.add_argument("--suites", nargs="+", default=None, help="suites (default: nominal_mixed_200 hard_mixed_200)")
    po.add_argument("--workers", type=int, default=1, help="processes to run episodes in (default: 1)")
    po.add_argument("--force", action="store_true", help="evaluate again even where a result file is there")
    po.add_argument("--results", default=None, metavar="DIR", help="the results folder (default: benchmarks/ of the checkout)")
    po.set_defaults(func=_bench_policies)
    ce = bsub.add_parser("ceiling", help="the privileged expert (and learned students) against the rules it plans around",
                         description="Evaluates `expert`, `baseline-belly-push` and each --policy on the comparison suites into benchmarks/eval/ "
                                     "(files already there are kept unless --force) and records them in benchmarks/ceiling.json. "
                                     "The expert takes 5-30 s per episode: 30-60 minutes per 200-episode suite per worker.")
    ce.add_argument("--policy", action="append", default=[], metavar="LABEL=SPEC", help="a learned policy to show beside the expert (repeatable)")
    ce.add_argument("--suites", nargs="+", default=None, help="suites (default: nominal_mixed_200 hard_mixed_200)")
    ce.add_argument("--workers", type=int, default=1, help="processes to run episodes in (default: 1)")
    ce.add_argument("--force", action="store_true", help="evaluate again even where a result file is there")
    ce.add_argument("--results", default=None, metavar="DIR", help="the results folder (default: benchmarks/ of the checkout)")
    ce.set_defaults(func=_bench_ceiling)
    rc = bsub.add_parser("recipes", help="finished `flipper train --recipe` runs: their learning curves and held-out figures",
                         description="Collects the recipe.json of each run folder into benchmarks/recipes.json and draws their learning "
                                     "curves into benchmarks/recipe_curves.png (no training here: the runs are the measurement).")
    rc.add_argument("runs", nargs="+", metavar="RUN", help="the --out folder of a finished recipe run")
    rc.add_argument("--results", default=None, metavar="DIR", help="the results folder (default: benchmarks/ of the checkout)")
    rc.set_defaults(func=_bench_recipes)
    for name, module, text in (("agreement", agreement, "simulator-only against over-CAN success on the same seeds"),
                               ("faults", fault_matrix, "the fault-injection matrix over virtual CAN, in real time"),
                               ("gc", gc_benchmark, "a full garbage collection in the drive loop, with and without timing.freeze_gc"),
                               ("split", split_benchmark, "deploy-loop timing with the virtual robot in-process and in its own process"),
                               ("soak", soak, "an hour of split deploy: memory growth, overruns, frames lost between the processes"),
                               ("identify", identification_benchmark, "the identification routine on plants outside the training ranges: fitted against true parameters")):
        q = bsub.add_parser(name, help=text, description=module.__doc__.split("\n\n")[0])
        module.add_arguments(q)
        q.set_defaults(func=lambda args, _run=module.run: _run(args, args.command_line))
    from ..integration import ray_benchmark  # imports Ray only when the benchmark runs

    q = bsub.add_parser("ray", help="evaluation episodes/s in one process, in local workers and on a local Ray instance",
                        description=ray_benchmark.__doc__.split("\n\n")[0])
    ray_benchmark.add_arguments(q)
    q.set_defaults(func=lambda args: ray_benchmark.run(args, args.command_line))
    from ..integration import fuzz

    q = bsub.add_parser("fuzz", help="random and mutated frames into the running controller: counted, and the expected reaction",
                        description=fuzz.__doc__.split("\n\n")[0])
    fuzz.add_arguments(q)
    q.set_defaults(func=lambda args: fuzz.run(args, args.command_line))
    r = bsub.add_parser("report", help="render BENCHMARKS.md from the results in benchmarks/", description="Renders BENCHMARKS.md from benchmarks/*.json and the shipped policies' training.json and eval_SUITE.json.")
    r.add_argument("--check", action="store_true", help="only compare: exit 1 where BENCHMARKS.md differs from what the results render")
    r.add_argument("--out", default=None, help="the file to write or check (default: BENCHMARKS.md of the checkout)")
    r.add_argument("--results", default=None, metavar="DIR", help="the results folder (default: benchmarks/ of the checkout)")
    r.set_defaults(func=_bench_report)


def _bench_sim(args) -> int:
    from ..integration.benchmark_report import measure
    from ..sim.benchmark import run

    res = measure("sim_throughput", args.command_line, lambda: run(seconds=args.seconds, terrain=args.terrain, repeats=args.repeats, workers=args.workers), args.out)
    for k, v in res.items():
        print(f"{k:32s} {v}")
    return 0


def _bench_hardware(args) -> int:
    from ..hardware.benchmark import measure as hal_timing
    from ..integration.benchmark_report import measure

    runs = measure("hal_timing", args.command_line, lambda: hal_timing(args), args.out)
    return 0 if all(r["safety_ok"] for r in runs) else 1


def _bench_learner(args) -> int:
    from ..integration.benchmark_report import measure
    from ..policies.learning.learner_benchmark import measure as learner

    measure("learner", args.command_line, lambda: learner(args), args.out)
    return 0


def _bench_resets(args) -> int:
    from ..integration.benchmark_report import measure
    from ..sim.benchmark import reset_memory

    res = measure("reset_memory", args.command_line, lambda: reset_memory(args.resets, terrain=args.terrain), args.out)
    print(f"RSS {res['rss_mb_after_warmup']:.1f} MB after {res['warmup_resets']} resets, {res['rss_mb_end']:.1f} MB after {res['resets']} more: "
          f"{res['growth_mb']:+.2f} MB")
    return 0


def _bench_train(args) -> int:
    from ..integration.benchmark_report import measure
    from ..policies.learning.train_benchmark import measure as train_rates

    measure("train", args.command_line, lambda: train_rates(args), args.out)
    return 0


def _bench_curves(args) -> int:
    from ..integration.benchmark_report import measure
    from ..policies.learning.train_benchmark import measure_curves

    measure("train_curves", args.command_line, lambda: measure_curves(args), args.out)
    return 0


def _bench_policies(args) -> int:
    from ..integration.benchmark_report import ROOT, SUITES, evaluate_baselines

    evaluate_baselines(tuple(args.suites or SUITES), args.workers, root=Path(args.results) if args.results else ROOT,
                       force=args.force, command=args.command_line)
    return 0


def _bench_recipes(args) -> int:
    from ..integration.benchmark_report import ROOT, collect_recipes

    collect_recipes([Path(r) for r in args.runs], root=Path(args.results) if args.results else ROOT, command=args.command_line)
    return 0


def _bench_ceiling(args) -> int:
    from ..integration.benchmark_report import ROOT, SUITES, evaluate_ceiling

    policies = {}
    for item in args.policy:
        label, sep, spec = item.partition("=")
        if not sep or not label or not spec:
            raise ValueError(f"--policy {item}: expected LABEL=SPEC, e.g. student=runs/student")
        policies[label] = spec
    evaluate_ceiling(policies, tuple(args.suites or SUITES), args.workers, root=Path(args.results) if args.results else ROOT,
                     force=args.force, command=args.command_line)
    return 0


def _bench_report(args) -> int:
    from ..integration.benchmark_report import BENCHMARKS_MD, ROOT, report

    return report(Path(args.out) if args.out else BENCHMARKS_MD, Path(args.results) if args.results else ROOT, check=args.check)


def _add_drive(sub) -> None:
    p = sub.add_parser("drive", help="drive one simulated episode with a policy or the baseline", description="One episode in the simulator; prints its record, optionally writes an mp4.")
    p.add_argument("--terrain", default="mixed", help="terrain family (default: mixed)")
    p.add_argument("--difficulty", type=float, default=0.5, help="difficulty in [0, 1] (default: 0.5)")
    p.add_argument("--policy", default="baseline", help="'baseline', 'baseline-belly-push', 'shipped-td3', 'shipped-a2c', 'shipped-td3-ensemble' or an exported policy folder")
    p.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    p.add_argument("--video", default=None, help="write an mp4 of the episode here")
    p.add_argument("--plant", default=None, metavar="PLANT", help="the robot's dynamics and sensors from a plant file (`flipper identify` writes one) or a shipped plant (sim/plants)")
    p.set_defaults(func=_drive)


def _drive(args) -> int:
    from ..policies.learning.evaluation import drive_once

    config = _plant_or_exit(args.plant) if args.plant else None
    rec = drive_once(args.policy, args.terrain, args.difficulty, args.seed, args.video, config=config)
    print(json.dumps({k: v for k, v in rec.items() if k != "trace"}, indent=2))
    return 0


def _add_validate_sim(sub) -> None:
    p = sub.add_parser(
        "validate-sim",
        help="check the simulator against physical laws (slope limits, tipping, steps, stairs, drawbar, time step)",
        description="Runs each law of sim/validation.py and prints its expected and simulated value; exit status 1 if a law fails.",
    )
    p.add_argument("--law", action="append", default=None, metavar="NAME", help="run only this law (repeatable; default: all)")
    p.add_argument("--list", action="store_true", help="list the laws' names and exit")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the results to FILE")
    p.add_argument("--details", action="store_true", help="print each law's derivation and measurements below the table")
    p.set_defaults(func=_validate_sim)


def _validate_sim(args) -> int:
    from ..sim.validation import LAWS, format_table, run_laws

    if args.list:
        print("\n".join(LAWS))
        return 0
    results = run_laws(args.law)
    print(format_table(results, details=args.details))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"command": args.command_line, "laws": [r.to_dict() for r in results]}, indent=2) + "\n")
    return 0 if all(r.passed for r in results) else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flipper",
        description="Sim-to-real flipper control for TRADR/Absolem-class tracked robots: simulate, train, evaluate, export, deploy over CAN.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_demo(sub)
    _add_drive(sub)
    _add_train(sub)
    _add_eval(sub)
    _add_export(sub)
    _add_bench(sub)
    _add_validate_sim(sub)
    # Each tools/*_commands.py module adds its own subcommands through register(sub).
    import importlib
    import pkgutil

    for module in sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)])):
        if module.endswith("_commands"):
            importlib.import_module(f"{__package__}.{module}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # The command as typed: benchmarks record it beside their figures.
    args.command_line = "flipper " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"flipper {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
