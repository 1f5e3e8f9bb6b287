"""Evaluation: seeded episodes from a suite file, per-episode records, summaries,
a markdown table, plots and (on request) videos.

A suite is a TOML file naming terrains, difficulty ranges, randomisation
overrides and seeds; ``nominal``, ``hard`` and ``shifted`` ship in
policies/suites/, and a user can write their own in the same form::

    name = "mine"
    seed = 50000          # first seed; entry k, episode i uses seed + 1000 k + i
    episodes = 10         # per entry, unless the entry says otherwise
    [[entry]]
    terrain = "stairs_up"
    difficulty = [0.3, 0.6]
    name = "stairs_heavy"  # results are by entry name (default: the terrain)
    [entry.config.randomization.terms]   # any EnvConfig overrides
    mass = [1.2, 1.2]
"""

from __future__ import annotations

import json
from collections import defaultdict, deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np

from .suites import SUITE_DIR, load_suite, on_plant  # noqa: F401  (the suite files, read and checked there)

Policy = Callable[[np.ndarray], np.ndarray]
RESIDUAL_SATURATED = 0.9  # |network output| above this counts as pinned at the residual's bound
TANH_FLAT = 0.01  # tanh's gradient below this (|pre-tanh| > 3): too flat for the actor's gradient to move the output
END_WINDOW = 20  # control steps (1 s at 20 Hz) over which the terrain's push on the body is averaged at the end


def run_episode(env, policy: Policy, seed: int, options: dict | None = None, max_steps: int | None = None, trace: bool = False) -> dict:
    """One episode; returns its record (and the per-step trace when asked)."""
    obs, info = env.reset(seed=seed, options=options)
    start_x, goal_x = info["x"], info["goal_x"]
    limit = max_steps or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1200)
    ret, max_pitch, max_roll, rates, energy, collisions = 0.0, 0.0, 0.0, [], 0.0, 0
    steps, last = 0, info
    push: deque[np.ndarray] = deque(maxlen=END_WINDOW)  # the terrain's push on the body box, last steps
    rows = []
    # A residual policy: how far its network pulls off the baseline controller (|output| in [0, 1]),
    # as applied (zero where a residual gate hands the robot to the baseline).
    residual = policy.correction if getattr(policy, "residual_scale", 0.0) > 0 else None
    residual_abs: list[np.ndarray] = []
    pre_squash = getattr(policy, "pre_squash", None) if residual is not None else None
    residual_flat: list[np.ndarray] = []  # per output: is tanh's gradient below TANH_FLAT there
    terminated = truncated = False
    while not (terminated or truncated):
        if residual is not None:
            residual_abs.append(np.abs(residual(obs)))
            pre = pre_squash(obs) if pre_squash is not None else None
            if pre is not None:
                residual_flat.append(1.0 - np.tanh(pre) ** 2 < TANH_FLAT)
        action = policy(obs)
        obs, r, terminated, truncated, last = env.step(action)
        steps += 1
        ret += float(r)
        max_pitch = max(max_pitch, abs(last["pitch"]))
        max_roll = max(max_roll, abs(last["roll"]))
        rates.append(last["pitch_rate"])
        energy += last["flipper_energy"]
        collisions += int(last["body_collision"])
        push.append(np.asarray(last.get("body_contact_push", np.zeros(3)), dtype=float))
        if trace:
            rows.append(
                {
                    "t": last["time"],
                    "x": last["x"],
                    "pitch": last["pitch"],
                    "roll": last["roll"],
                    "flippers": [float(v) for v in last["flipper_position"]],
                    "action": [float(v) for v in np.asarray(action).ravel()],
                }
            )
        if steps >= limit:
            truncated = True
    success = bool(last.get("goal_reached", False))
    rec = {
        "seed": int(seed),
        "terrain": info.get("terrain"),
        "difficulty": float(info.get("difficulty", float("nan"))),
        "success": success,
        "time_to_goal": float(last["time"]) if success else None,
        "steps": steps,
        "return": ret,
        "max_abs_pitch": max_pitch,
        "max_abs_roll": max_roll,
        "rms_pitch_rate": float(np.sqrt(np.mean(np.square(rates)))) if rates else 0.0,
        "flipper_energy": energy,
        "tipped": bool(last.get("tipped", False)),
        "stuck": bool(last.get("stuck", False)),
        "body_collision_steps": collisions,
        "progress_fraction": float(np.clip((last.get("x", start_x) - start_x) / max(goal_x - start_x, 1e-6), 0.0, 1.0)),
        # Where and how it ended: the obstacle it stalled or tipped at, and how hard the terrain
        # pushed on the body box over the last second, in shares of the robot's weight: up on the
        # belly (high-centred: the belts carry little and spin) and back on the front face (it ran
        # into a face the belts did not climb). One step's contact force is too jumpy to tell.
        "end_obstacle": _end_obstacle(env, last.get("x", start_x)),
        "end_body_push": _end_push(env, push),
        "randomization": info.get("randomization", {}),
    }
    if residual_abs:
        res = np.array(residual_abs)
        rec["residual_mean_abs"] = float(res.mean())
        rec["residual_saturated_share"] = float((res > RESIDUAL_SATURATED).mean())
    if residual_flat:
        rec["residual_flat_share"] = float(np.mean(residual_flat))
    if trace:
        rec["trace"] = rows
    return rec


def _end_obstacle(env, x: float) -> str:
    seg = env.unwrapped.course.segment_at(x)
    return seg.family if seg is not None else "start"


def _end_push(env, push: deque) -> dict:
    world = env.unwrapped.world
    f = np.mean(push, axis=0) / (world.total_mass * world.physics.gravity) if push else np.zeros(3)
    return {"belly": float(f[2]), "front": float(-f[0])}


# -- policies by name -----------------------------------------------------------
EXPERT = "expert"  # the privileged planner (policies.learning.expert): it drives the env it is given


def resolve_policy(spec: str, env) -> Policy:
    """The policy named ``spec`` (policies.runtime.registry: 'baseline', 'baseline-belly-push',
    a shipped name or the path of an exported policy; or ``expert``, the planner that
    simulates ahead in ``env``) on ``env``'s observation layout, action mapping and control rate."""
    from ..runtime.registry import resolve

    u = env.unwrapped
    if str(spec) == EXPERT:
        from .expert import SamplingExpert

        return SamplingExpert(u)
    return resolve(spec, builder=u.builder, mapping=u.mapping, control_hz=u.config.physics.control_hz, robot=u.robot)


def make_eval_env(terrain: str, difficulty, config: dict | None = None, blind: bool = False, render: bool = False):
    from ...sim.env import FlipperEnv
    from ...sim.registration import MAX_EPISODE_STEPS

    env = FlipperEnv(config=config or {}, terrain=terrain, difficulty=tuple(difficulty), blind=blind, render_mode="rgb_array" if render else None)
    return gym.wrappers.TimeLimit(env, MAX_EPISODE_STEPS)


# -- suites ---------------------------------------------------------------------
def _run_entry(args) -> list[dict]:
    policy_spec, entry, seeds, video_dir, video_set = args
    import flipperctl.sim  # noqa: F401

    env = make_eval_env(entry["terrain"], entry["difficulty"], entry.get("config"), render=bool(video_set))
    try:
        policy = resolve_policy(policy_spec, env)
        out = []
        for idx, seed in seeds:
            record_video = idx in video_set
            rec = run_episode(env, policy, seed, trace=True)
            rec["episode"] = idx
            rec["entry"] = entry["name"]
            if record_video:
                from ...sim.recorder import write_mp4

                frames = _replay_frames(env, policy, seed)
                rec["video"] = str(write_mp4(frames, Path(video_dir) / f"episode_{idx}.mp4", env.metadata["render_fps"] / 2))
            out.append(rec)
        return out
    finally:
        env.close()


def _replay_frames(env, policy, seed) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    done, k = False, 0
    while not done:
        obs, _, term, trunc, _ = env.step(policy(obs))
        k += 1
        done = term or trunc
        if k % 2 == 0 or done:
            frames.append(env.render())
    return frames


def suite_seeds(suite: dict, k: int, episodes: int | None = None, seed: int | None = None) -> list[int]:
    """The episode seeds of entry ``k``: seed + 1000 k + i (``episodes`` and ``seed`` override the suite's)."""
    base = suite["seed"] if seed is None else seed
    n = episodes or suite["entry"][k].get("episodes", suite["episodes"])
    return [base + 1000 * k + i for i in range(n)]


def evaluate(policy_spec: str, suite: dict, episodes: int | None = None, seed: int | None = None, workers: int = 1, video: set[int] | None = None, video_dir: str | Path = ".") -> dict:
    """Run a suite; returns {"suite", "policy", "episodes": [...], "summary": {...}}."""
    idx = 0
    episodes_by_entry: dict[str, list[tuple[int, int]]] = {}
    for k, entry in enumerate(suite["entry"]):
        entry_seeds = suite_seeds(suite, k, episodes, seed)
        episodes_by_entry[entry["name"]] = list(zip(range(idx, idx + len(entry_seeds)), entry_seeds))
        idx += len(entry_seeds)
    records = run_episodes(policy_spec, suite, episodes_by_entry, workers, video, video_dir)
    return {"suite": suite["name"], "policy": policy_spec, "episodes": records, "summary": summarize(records)}


def run_episodes(policy_spec: str, suite: dict, episodes_by_entry: dict[str, list[tuple[int, int]]], workers: int = 1,
                 video: set[int] | None = None, video_dir: str | Path = ".") -> list[dict]:
    """The records of chosen episodes of a suite's entries (entry name -> [(episode index, seed)]),
    sorted by episode index; ``video``: the indices to film."""
    video = video or set()
    entries = {e["name"]: e for e in suite["entry"]}
    unknown = sorted(set(episodes_by_entry) - set(entries))
    if unknown:
        raise ValueError(f"suite {suite['name']!r} has no entry {', '.join(map(repr, unknown))}")
    from .ray_cluster import cluster_cpus, episode_cluster

    cluster = episode_cluster()  # set by ray_cluster.episodes_on (`flipper eval --ray ADDRESS`)
    if cluster is not None and workers <= 1:
        workers = cluster_cpus(cluster)
    jobs = []
    for name, seeds in episodes_by_entry.items():
        # Split entries into chunks so that workers share the load.
        chunk = max(1, -(-len(seeds) // max(1, workers)))
        for j in range(0, len(seeds), chunk):
            part = seeds[j : j + chunk]
            jobs.append((policy_spec, entries[name], part, str(video_dir), {i for i, _ in part} & video))
    records: list[dict] = []
    if cluster is not None:
        for recs in _run_on_ray(cluster, jobs):
            records.extend(recs)
    elif workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for recs in pool.map(_run_entry, jobs):
                records.extend(recs)
    else:
        for j in jobs:
            records.extend(_run_entry(j))
    records.sort(key=lambda r: r["episode"])
    return records


def _run_on_ray(ray, jobs: list[tuple]) -> list[list[dict]]:
    """Each chunk of episodes as one Ray task (one CPU), by the code a local worker runs: every episode
    is seeded by its own seed, so the records are those of a local run. What ships to a task is its
    chunk (policy name or path, the suite entry as plain data, seeds); videos are written on the node that ran them."""
    from .ray_cluster import run_tasks

    return run_tasks(ray, _run_entry, jobs)


def _stats(recs: list[dict]) -> dict:
    n = len(recs)
    times = [r["time_to_goal"] for r in recs if r["time_to_goal"] is not None]
    out = {
        "episodes": n,
        "success_rate": float(np.mean([r["success"] for r in recs])) if n else 0.0,
        "mean_time_to_goal": float(np.mean(times)) if times else None,
        "mean_max_abs_pitch_deg": float(np.degrees(np.mean([r["max_abs_pitch"] for r in recs]))) if n else 0.0,
        "mean_max_abs_roll_deg": float(np.degrees(np.mean([r["max_abs_roll"] for r in recs]))) if n else 0.0,
        "mean_rms_pitch_rate": float(np.mean([r["rms_pitch_rate"] for r in recs])) if n else 0.0,
        "mean_flipper_energy": float(np.mean([r["flipper_energy"] for r in recs])) if n else 0.0,
        "tip_overs": int(sum(r["tipped"] for r in recs)),
        "stuck": int(sum(r["stuck"] for r in recs)),
        "mean_body_collision_steps": float(np.mean([r["body_collision_steps"] for r in recs])) if n else 0.0,
    }
    res = [r for r in recs if "residual_mean_abs" in r]
    if res:
        out["mean_residual_abs"] = float(np.mean([r["residual_mean_abs"] for r in res]))
        out["residual_saturated_share"] = float(np.mean([r["residual_saturated_share"] for r in res]))
    flat = [r["residual_flat_share"] for r in recs if "residual_flat_share" in r]
    if flat:
        out["residual_flat_share"] = float(np.mean(flat))
    return out


def summarize(records: list[dict]) -> dict:
    by_entry = defaultdict(list)
    by_family = defaultdict(list)
    by_bin = defaultdict(list)
    for r in records:
        by_entry[r["entry"]].append(r)
        for fam in r["terrain"].split("+"):
            by_family[fam].append(r)
        by_bin[f"{min(int(r['difficulty'] * 5), 4) * 0.2:.1f}"].append(r)
    out = _stats(records)
    out["by_entry"] = {k: _stats(v) for k, v in by_entry.items()}
    out["by_family"] = {k: _stats(v) for k, v in sorted(by_family.items())}
    out["by_difficulty"] = {k: _stats(v) for k, v in sorted(by_bin.items())}
    out["failures_by_obstacle"] = failures_by_obstacle(records)
    return out


BODY_PUSHED = 0.5  # share of the weight on the body box, belly or front face, that makes it the stall's cause


def failures_by_obstacle(records: list[dict]) -> dict:
    """Failed episodes by the obstacle they ended at: how many, tipped, stuck, and of those stuck,
    high-centred (the belly carries more than BODY_PUSHED of the weight) or with the front face
    against the obstacle (pushed back by as much). Records without ``end_obstacle`` (measured
    before it existed) are left out."""
    out: dict[str, dict] = {}
    for r in records:
        if r["success"] or "end_obstacle" not in r:
            continue
        c = out.setdefault(r["end_obstacle"], {"failed": 0, "tipped": 0, "stuck": 0, "high_centred": 0, "front_face": 0})
        push = r["end_body_push"]
        c["failed"] += 1
        c["tipped"] += int(r["tipped"])
        c["stuck"] += int(r["stuck"])
        c["high_centred"] += int(r["stuck"] and push["belly"] > BODY_PUSHED)
        c["front_face"] += int(r["stuck"] and push["front"] > BODY_PUSHED)
    return dict(sorted(out.items(), key=lambda kv: (-kv[1]["failed"], kv[0])))


def success_interval(successes: int, episodes: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success rate (scipy): honest at 40 episodes near 90%, where the normal one spills past 1."""
    from scipy.stats import binomtest

    if episodes == 0:
        return (0.0, 1.0)
    ci = binomtest(successes, episodes).proportion_ci(confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def paired_outcomes(records: list[dict], reference: list[dict], entry: str | None = None) -> dict:
    """Episodes of the same entry and seed (the same course and randomisation) compared with a reference
    run: how many this policy won (crossed where the reference failed) and lost, and the exact McNemar
    p-value, a two-sided binomial test on the discordant pairs. Only the discordant pairs carry
    information on which of the two is better: 3 won and 1 lost is p 0.62."""
    ref = {(r["entry"], r["seed"]): r["success"] for r in reference if entry is None or r["entry"] == entry}
    pairs = [(r["success"], ref[(r["entry"], r["seed"])]) for r in records if (r["entry"], r["seed"]) in ref]
    won = sum(1 for a, b in pairs if a and not b)
    lost = sum(1 for a, b in pairs if b and not a)
    return {"pairs": len(pairs), "won": won, "lost": lost, "p_value": sign_test(won, lost)}


def sign_test(won: int, lost: int) -> float:
    """Exact two-sided binomial test of won against lost discordant pairs (1.0 when there are none)."""
    from scipy.stats import binomtest

    return float(binomtest(won, won + lost).pvalue) if won + lost else 1.0


def markdown_table(result: dict) -> str:
    s = result["summary"]
    lines = [
        f"Suite `{result['suite']}`, policy `{result['policy']}`: success {100 * s['success_rate']:.0f}% over {s['episodes']} episodes.",
        "",
        "| entry | episodes | success | time to goal (s) | max pitch (deg) | max roll (deg) | RMS pitch rate (rad/s) | flipper energy (J) | tip-overs | body collision steps |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, st in list(s["by_entry"].items()) + [("all", s)]:
        t = f"{st['mean_time_to_goal']:.1f}" if st["mean_time_to_goal"] is not None else "-"
        lines.append(
            f"| {name} | {st['episodes']} | {100 * st['success_rate']:.0f}% | {t} | {st['mean_max_abs_pitch_deg']:.1f} | "
            f"{st['mean_max_abs_roll_deg']:.1f} | {st['mean_rms_pitch_rate']:.3f} | {st['mean_flipper_energy']:.1f} | {st['tip_overs']} | "
            f"{st['mean_body_collision_steps']:.1f} |"
        )
    if s.get("failures_by_obstacle"):
        parts = []
        for fam, c in s["failures_by_obstacle"].items():
            how = [f"{c[k]} {k.replace('_', ' ')}" for k in ("tipped", "stuck", "high_centred", "front_face") if c[k]]
            parts.append(f"{fam} {c['failed']}" + (f" ({', '.join(how)})" if how else ""))
        lines += ["", f"Failures by the obstacle they ended at: {'; '.join(parts)}. Of those stuck, high centred: the "
                  f"belly carries more than {BODY_PUSHED:.0%} of the weight; front face: the body's front is pushed back "
                  "by as much."]
    if "mean_residual_abs" in s:
        lines += ["", f"Residual network: mean |output| {s['mean_residual_abs']:.2f} of its bound 1, "
                  f"{100 * s['residual_saturated_share']:.0f}% of outputs above {RESIDUAL_SATURATED} (pinned at the bound)"
                  + (f"; {100 * s['residual_flat_share']:.0f}% where tanh's gradient is below {TANH_FLAT} (too flat to learn from)."
                     if "residual_flat_share" in s else ".")]
    return "\n".join(lines) + "\n"


def main_eval(args) -> int:
    from .plots import plot_episode_trace, plot_success

    suite = load_suite(args.suite)
    if getattr(args, "plant", None):
        try:
            suite = on_plant(suite, args.plant)
        except (OSError, ValueError) as exc:
            raise SystemExit(f"error: --plant {args.plant}: {exc}") from None
    video = {int(v) for v in args.video.split(",")} if args.video else set()
    plots = Path(args.plots) if args.plots else None
    if plots:
        plots.mkdir(parents=True, exist_ok=True)
    result = evaluate(args.policy, suite, args.episodes, args.seed, args.workers, video, plots or Path("."))
    if getattr(args, "mcap", None):  # one file per chosen episode, re-run and recorded (episode_mcap)
        from .episode_mcap import parse_episodes, write_episode_mcaps

        for res in write_episode_mcaps(args.policy, suite, parse_episodes(args.mcap_episodes, result["episodes"]), args.mcap):
            print(f"wrote {res['path']}" + ("" if res["matches_record"] is not False else " (the re-run differs from the evaluated episode)"))
    table = markdown_table(result)
    print(table)
    if args.json_out:
        Path(args.json_out).parent.mkdir(parents=True, exist_ok=True)
        slim = dict(result, episodes=[{k: v for k, v in r.items() if k != "trace"} for r in result["episodes"]])
        Path(args.json_out).write_text(json.dumps(slim, indent=1))
    if args.markdown:
        Path(args.markdown).write_text(table)
    if plots:
        plot_success(result, plots / "success_by_terrain.png")
        first = result["episodes"][0]
        plot_episode_trace(first, plots / "episode_trace.png")
    return 0


def drive_once(policy_spec: str, terrain: str, difficulty: float, seed: int, video: str | None = None, config: dict | None = None) -> dict:
    """One episode of ``policy_spec`` on ``terrain`` (its EnvConfig overrides ``config``), with its trace."""
    import flipperctl.sim  # noqa: F401

    env = make_eval_env(terrain, (difficulty, difficulty), config, render=bool(video))
    try:
        policy = resolve_policy(policy_spec, env)
        rec = run_episode(env, policy, seed, trace=True)
        if video:
            from ...sim.recorder import write_mp4

            rec["video"] = str(write_mp4(_replay_frames(env, policy, seed), video, env.metadata["render_fps"] / 2))
        return rec
    finally:
        env.close()
