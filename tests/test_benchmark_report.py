"""BENCHMARKS.md is rendered from the committed results (benchmarks/ and policies/shipped/),
byte for byte, and the renderer reads small synthetic results the same way."""

import json
from pathlib import Path

import pytest

from flipperctl.integration import benchmark_report as br
from flipperctl.tools.cli import main as flipper

REPO = Path(__file__).resolve().parents[1]


def test_committed_benchmarks_md_is_what_the_committed_results_render():
    text = (REPO / "BENCHMARKS.md").read_text()
    assert br.render(REPO / "benchmarks") == text
    assert len(text.splitlines()) <= 320  # today's figures of each area, not a log
    assert flipper(["bench", "report", "--check", "--out", str(REPO / "BENCHMARKS.md"), "--results", str(REPO / "benchmarks")]) == 0


def test_report_check_finds_the_checkout_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert br.ROOT == REPO / "benchmarks" and br.BENCHMARKS_MD == REPO / "BENCHMARKS.md"
    assert flipper(["bench", "report", "--check"]) == 0
    assert list(tmp_path.iterdir()) == []  # checked in the checkout, nothing written here


def test_the_baseline_commands_name_their_files_from_the_checkout_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = br.ROOT / "eval" / "baseline_hard_mixed_200.json"
    assert br.eval_command("baseline", "hard_mixed_200", path).endswith("--json benchmarks/eval/baseline_hard_mixed_200.json")


def test_the_agreement_table_names_the_shipped_policy_it_measured():
    text = (REPO / "BENCHMARKS.md").read_text()
    rec = json.loads((REPO / "benchmarks" / "agreement.json").read_text())
    assert {r["policy"] for r in rec["results"]} == {"shipped"}
    lines = br.render_agreement(rec)
    assert "Policy `shipped`: policies/shipped/td3_mixed." in lines
    assert "\nPolicy `shipped`: policies/shipped/td3_mixed.\n" in text


def test_committed_baseline_evaluations_carry_the_date_they_were_written():
    rec = json.loads((REPO / "benchmarks" / "policies.json").read_text())
    for b in rec["results"]["baselines"]:
        assert json.loads((REPO / "benchmarks" / b["file"]).read_text())["written"] == b["written"]


# --- synthetic results ---------------------------------------------------------------------

def _episodes(successes: list[bool]) -> list[dict]:
    return [{"entry": "mixed", "seed": 20000 + i, "success": ok} for i, ok in enumerate(successes)]


def _eval(successes: list[bool]) -> dict:
    return {"episodes": _episodes(successes), "summary": {"episodes": len(successes), "success_rate": sum(successes) / len(successes)}}


def _env(area: str, command: str, results, load=(0.5, 1.25)) -> dict:
    return {"area": area, "command": command, "date": "2030-01-02 03:04 UTC",
            "machine": {"cpus": 4, "python": "3.11.0", "platform": "TestOS", "processor": "x86_64"},
            "load_average": {"start": load[0], "end": load[1]}, "wall_seconds": 1.0, "results": results}


def _write(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


@pytest.fixture
def results(tmp_path):
    """A results folder with every area, and a shipped folder with one TD3 over the belly-push baseline."""
    root, shipped = tmp_path / "benchmarks", tmp_path / "shipped"
    policy = [i % 5 != 0 for i in range(40)]  # 32 of 40
    policy[1] = False  # 31 of 40
    baseline = [i % 4 != 0 for i in range(40)]  # 30 of 40
    td3 = shipped / "td3_mixed"
    _write(td3 / "policy.json", {"baseline_belly_push": True})
    _write(td3 / "training.json", {"algo": "td3", "timesteps": 100000, "wall_seconds": 2000.0, "machine": "x86_64, 2 cores",
                                   "command": ["flipper", "train", "--seed", "0"], "config": {"n_envs": 2}})
    for suite in br.SUITES:
        _write(td3 / f"eval_{suite}.json", _eval(policy))
    runs = []
    for name, outcome in (("baseline", [True] * 20 + [False] * 20), ("baseline-belly-push", baseline)):
        for suite in br.SUITES:
            _write(root / "eval" / f"{name}_{suite}.json", _eval(outcome))
            runs.append({"policy": name, "suite": suite, "file": f"eval/{name}_{suite}.json", "command": f"flipper eval --policy {name} --suite {suite}",
                         "written": "2030-01-01 00:00 UTC"})
    _write(root / "policies.json", _env("policies", "flipper bench policies", {"suites": list(br.SUITES), "baselines": runs}))
    ceiling = []
    for name, outcome in (("baseline-belly-push", baseline), ("expert", [True] * 38 + [False] * 2)):
        for suite in br.SUITES:
            res = _eval(outcome)
            res["summary"].update(tip_overs=0, stuck=1, by_family={"step_up": {"episodes": 40, "success_rate": res["summary"]["success_rate"]}})
            _write(root / "eval" / f"ceiling_{name}_{suite}.json", res)
            ceiling.append({"label": name, "policy": name, "suite": suite, "file": f"eval/ceiling_{name}_{suite}.json",
                            "command": f"flipper eval --policy {name} --suite {suite}", "written": "2030-01-01 00:00 UTC"})
    _write(root / "ceiling.json", _env("ceiling", "flipper bench ceiling", {"suites": list(br.SUITES), "reference": "baseline-belly-push", "runs": ceiling}))
    shares = {"pybullet stepSimulation": 0.4, "everything else": 0.6}
    _write(root / "sim_throughput.json", _env("sim_throughput", "flipper bench sim", {
        "env_steps_per_s": 650.4, "raw_physics_steps_per_s": 8000.0, "physics_steps_per_env_step": 5, "ratio": 0.406,
        "real_time_factor": 32.5, "control_hz": 20.0, "time_shares": shares}))
    _write(root / "learner.json", _env("learner", "flipper bench learner", {
        "obs_dim": 224, "act_dim": 5, "width": 256, "batch": 256, "steps": 200, "repeats": 3,
        "rows": [{"width": 256, "threads": 1, "ms": [9.0, 9.5, 10.0], "ms_median": 9.5}]}))
    episode = {"seed": 20000, "terrain": "mixed", "difficulty": 0.5, "sim_success": True, "can_success": True, "can_safety_stopped": False}
    agreement = [{"suite": s, "policy": "shipped", "seeds": 1, "sim_success_rate": 1.0, "can_success_rate": 1.0, "difference_points": 0.0,
                  "sim_resampled_success_rate": 1.0, "noise_flips": 0, "disagreements": [], "episodes": [episode]} for s in ("nominal", "shifted")]
    _write(root / "agreement.json", _env("agreement", "flipper bench agreement --seeds 1", agreement))
    hal = {"scheduling": "SCHED_FIFO 50", "cycles": 6000, "jitter_p50_ms": 0.002, "jitter_p99_ms": 0.04, "jitter_max_ms": 0.4,
           "latency_p50_ms": 1.0, "latency_p99_ms": 1.7, "latency_max_ms": 2.4, "overruns": 0, "load_nominal": 0.179,
           "load_worst_case": 0.217, "meets_targets": True}
    _write(root / "hal_timing.json", _env("hal_timing", "flipper bench hardware --rt-priority 50", [hal], load=(3.5, 3.75)))
    scenario = {"scenario": "silence front_left drive", "expect": "stop", "message": "TPDO 0x181 stale [front_left]", "success": False,
                "reaction_s": 0.1, "checks": {"safe stop": True, "stop within 0.3 s": True}, "passed": True}
    _write(root / "fault_matrix.json", _env("fault_matrix", "flipper bench faults", {"policy": "baseline", "scheduling": "normal scheduling",
                                                                                     "onset_s": 2.0, "scenarios": [scenario]}))
    rows = [{"freeze_gc": True, "pause_ms_median": 4.0, "pause_ms_max": 6.0, "survived": 3, "runs": 3},
            {"freeze_gc": False, "pause_ms_median": 340.0, "pause_ms_max": 480.0, "survived": 3, "runs": 3}]
    _write(root / "gc_pause.json", _env("gc_pause", "flipper bench gc", {"ballast": 1000, "heap_objects": 5000, "rows": rows}))
    fitted = {"mass": {"truth": 1.3, "value": 1.31, "std": 0.01, "within": True}, "com_x": {"truth": 0.02, "value": 0.0, "std": 0.001, "within": False}}
    plant = {"plant": "shifted", "parameters": fitted, "gyro_bias_error": 0.001, "accel_bias_error": 0.01,
             "residual_nominal": {"angle": 0.02}, "residual_fitted": {"angle": 0.005}, "noise_floor": {"angle": 0.002},
             "identify_s": 40.0, "record_s": 30.0, "replays": 80}
    _write(root / "identification.json", _env("identification", "flipper bench identify", {
        "seed": 0, "tolerance": {"mass": ["relative", 0.1], "com_x": ["absolute", 0.005]}, "within": 1, "parameters": 2, "plants": [plant]}))
    return root, shipped


def test_renderer_shows_each_area_with_its_command_machine_date_and_load(results):
    root, shipped = results
    text = br.render(root, shipped)
    for title in ("Simulator throughput", "Training throughput", "Shipped policies against the baseline", "The expert's ceiling", "Simulator only against over CAN",
                  "Identification on the virtual robot", "Hardware loop timing", "Fault matrix", "Garbage-collection pause in the drive loop"):
        assert f"\n## {title}\n" in text
    assert "Command: `flipper bench hardware --rt-priority 50`" in text
    assert "Machine: 4 cores, x86_64, Python 3.11.0 (TestOS); 2030-01-02 03:04 UTC; load average 3.50 / 3.75 at start / end." in text
    assert "| env steps/s (20 Hz control) | 650 |" in text and "| ratio (env steps/s x 5 physics steps per env step / raw) | 0.41 |" in text
    assert "| shipped-td3 | td3_mixed | td3 | 2 | 100000 | 33 min | 50 | x86_64, 2 cores |" in text
    assert "| 256x256 | 1 | 9.5 |" in text
    assert "| SCHED_FIFO 50 | 6000 | 0.002 / 0.040 / 0.40 | 1.000 / 1.700 / 2.40 | 0 | 17.9% / 21.7% | yes |" in text
    assert "1 of 1 scenarios behaved as expected." in text and "| on (default) | 4 ms | 6 ms | 3 of 3 |" in text
    assert "| shifted | 1.310 (0.010), 1.300 | 0.000 (0.001), 0.020 ✗ | 40 s | 80 |" in text and "1 of 2 fitted values within tolerance" in text


def test_shipped_policies_sit_beside_the_baseline_they_stand_on_with_intervals_and_paired_outcomes(results):
    root, shipped = results
    text = br.render(root, shipped)
    row = next(line for line in text.splitlines() if line.startswith("| shipped-td3 | baseline-belly-push |"))
    # 31 of 40 (Wilson 62-88%) against the belly-push baseline's 30 of 40 (60-86%), paired by seed:
    # the policy wins seeds 4, 8, ... where the baseline fails, loses seeds 1, 5, ...
    assert "77.5% (62-88) | 75.0% (60-86) |" in row
    won = sum(p and not b for p, b in zip([i % 5 != 0 and i != 1 for i in range(40)], [i % 4 != 0 for i in range(40)]))
    lost = sum(b and not p for p, b in zip([i % 5 != 0 and i != 1 for i in range(40)], [i % 4 != 0 for i in range(40)]))
    assert f"| {won} / {lost} (" in row
    assert "| baseline | - | 50.0% (35-65) | - | - |" in text
    assert "- `flipper eval --policy baseline-belly-push --suite hard_mixed_200` (2030-01-01 00:00 UTC)" in text


def test_a_missing_result_names_the_file_and_the_command_that_writes_it(results):
    root, shipped = results
    (root / "gc_pause.json").unlink()
    with pytest.raises(br.MissingResult, match=r"gc_pause\.json is missing; `flipper bench gc` writes it"):
        br.render(root, shipped)
    (root / "eval" / "baseline_hard_mixed_200.json").unlink()
    with pytest.raises(br.MissingResult, match=r"baseline_hard_mixed_200\.json is missing; `flipper eval --policy baseline --suite hard_mixed_200`"):
        br.render_policies(json.loads((root / "policies.json").read_text()), br.shipped_policies(shipped), root)


def test_check_fails_where_the_file_differs_from_the_results(results, tmp_path):
    root, shipped = results
    out = tmp_path / "BENCHMARKS.md"
    assert br.report(out, root, check=True, shipped_dir=shipped) == 1  # not written yet
    assert br.report(out, root, shipped_dir=shipped) == 0
    assert br.report(out, root, check=True, shipped_dir=shipped) == 0
    out.write_text(out.read_text().replace("650", "651"))
    assert br.report(out, root, check=True, shipped_dir=shipped) == 1


def test_measure_records_the_command_machine_date_and_load_beside_the_results(tmp_path):
    out = tmp_path / "area.json"
    assert br.measure("area", "flipper bench area --x 1", lambda: {"figure": 3}, out) == {"figure": 3}
    rec = json.loads(out.read_text())
    assert rec["area"] == "area" and rec["command"] == "flipper bench area --x 1" and rec["results"] == {"figure": 3}
    assert rec["machine"]["cpus"] >= 1 and rec["machine"]["python"]
    assert set(rec["load_average"]) == {"start", "end"} and rec["date"].endswith("UTC")


def test_baseline_evaluations_cover_every_baseline_a_shipped_policy_stands_on_and_keep_existing_files(results, tmp_path, monkeypatch):
    from flipperctl.policies.learning import evaluation

    _, shipped = results
    root = tmp_path / "fresh"
    calls = []

    def fake_evaluate(policy, suite, workers=1, **kw):
        calls.append((policy, suite["name"]))
        return {"suite": suite["name"], "policy": policy, "episodes": [{"entry": "mixed", "seed": 1, "success": True, "trace": [1]}],
                "summary": {"episodes": 1, "success_rate": 1.0}}

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    br.evaluate_baselines(("nominal_mixed_200",), root=root, shipped_dir=shipped, command="flipper bench policies")
    assert calls == [("baseline", "nominal_mixed_200"), ("baseline-belly-push", "nominal_mixed_200")]
    written = json.loads((root / "eval" / "baseline-belly-push_nominal_mixed_200.json").read_text())
    assert "trace" not in written["episodes"][0]  # the `flipper eval --json` form
    rec = json.loads((root / "policies.json").read_text())
    assert [b["file"] for b in rec["results"]["baselines"]] == ["eval/baseline_nominal_mixed_200.json", "eval/baseline-belly-push_nominal_mixed_200.json"]
    br.evaluate_baselines(("nominal_mixed_200",), root=root, shipped_dir=shipped)
    assert len(calls) == 2  # deterministic by seed: the files already there are kept


def test_the_date_of_a_baseline_evaluation_is_the_one_stored_in_it_not_the_file_time(results, tmp_path, monkeypatch):
    import os

    from flipperctl.policies.learning import evaluation

    _, shipped = results
    root = tmp_path / "fresh"

    def fake_evaluate(policy, suite, workers=1, **kw):
        return {"suite": suite["name"], "policy": policy, "episodes": [{"entry": "mixed", "seed": 1, "success": True}],
                "summary": {"episodes": 1, "success_rate": 1.0}}

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    br.evaluate_baselines(("nominal_mixed_200",), root=root, shipped_dir=shipped)
    path = root / "eval" / "baseline_nominal_mixed_200.json"
    stored = json.loads(path.read_text())["written"]
    assert stored.endswith(" UTC") and len(stored) == len("2030-01-01 00:00 UTC")
    # A fresh checkout: the file's time is the checkout's, its content the evaluation's.
    path.write_text(json.dumps(dict(json.loads(path.read_text()), written="2030-01-01 00:00 UTC")))
    os.utime(path, (4102444800, 4102444800))  # 2100-01-01
    br.evaluate_baselines(("nominal_mixed_200",), root=root, shipped_dir=shipped)
    runs = json.loads((root / "policies.json").read_text())["results"]["baselines"]
    assert runs[0]["file"] == "eval/baseline_nominal_mixed_200.json" and runs[0]["written"] == "2030-01-01 00:00 UTC"


def test_the_ceiling_shows_the_expert_and_students_paired_with_the_rules_and_by_terrain(results, tmp_path, monkeypatch):
    from flipperctl.policies.learning import evaluation

    _, shipped = results
    root = tmp_path / "fresh"
    outcomes = {"baseline-belly-push": [i % 4 != 0 for i in range(40)], "expert": [i % 10 != 0 for i in range(40)],
                "student": [i % 5 != 0 for i in range(40)]}
    calls = []

    def fake_evaluate(policy, suite, workers=1, **kw):
        calls.append(policy)
        label = "student" if policy == "runs/student" else policy
        res = _eval(outcomes[label])
        fams = {"stairs": outcomes[label][:20], "rubble": outcomes[label][20:]}
        res["summary"].update(tip_overs=1, stuck=2, by_family={f: {"episodes": len(v), "success_rate": sum(v) / len(v)} for f, v in fams.items()})
        return res

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    br.evaluate_ceiling({"student": "runs/student"}, ("hard_mixed_200",), root=root, command="flipper bench ceiling --policy student=runs/student")
    assert calls == ["baseline-belly-push", "expert", "runs/student"]
    br.evaluate_ceiling({"student": "runs/student"}, ("hard_mixed_200",), root=root, force=True)
    assert calls[3:] == ["expert", "runs/student"]  # --force: the rules' file is the baselines' and stays
    lines = br.render_ceiling(json.loads((root / "ceiling.json").read_text()), root)
    expert = next(line for line in lines if line.startswith("| expert |"))
    won = sum(e and not b for e, b in zip(outcomes["expert"], outcomes["baseline-belly-push"]))
    lost = sum(b and not e for e, b in zip(outcomes["expert"], outcomes["baseline-belly-push"]))
    assert expert.startswith("| expert | 90.0% (77-96) | 1 | 2 | ") and f"| {won} / {lost} (" in expert
    assert next(line for line in lines if line.startswith("| baseline-belly-push |")).endswith("| 1 | 2 | - |")
    assert "| stairs | 75% / 90% / 80% (20) |" in lines
    assert "`student` = `runs/student`" in lines[2]
