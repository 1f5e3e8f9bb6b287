"""Scale-out on Ray: episodes spread over Ray tasks give the records of a local run, trials run as
Ray tasks share one study, a local Ray instance listens on loopback only, and Ray is imported only
when asked for. The tests share one local Ray instance (2 CPUs) per module (conftest.local_ray); they
are `slow` (Ray's start and its workers' first imports take 15-30 s on two cores), except the import check."""

import json
import subprocess
import sys

import optuna
import pytest
from optuna.trial import TrialState

from flipperctl.policies.learning import ray_cluster, tune
from flipperctl.policies.learning.evaluation import evaluate, load_suite
from flipperctl.tools.cli import main as flipper

SUITE = """
name = "two_entries"
seed = 30000
episodes = 2
difficulty = [0.0, 0.3]
[[entry]]
terrain = "flat"
[[entry]]
terrain = "step_up"
episodes = 1
"""


def test_ray_is_imported_only_when_a_command_asks_for_it():
    code = ("import sys; from flipperctl.tools.cli import build_parser; build_parser(); "
            "import flipperctl.policies.learning.evaluation, flipperctl.policies.learning.tune, flipperctl.policies.learning.ray_cluster; "
            "print(sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout
    assert out.strip() == "[]"


def test_a_bad_ray_address_or_cpu_count_is_refused_before_ray_starts():
    for address, cpus, message in (("", None, "needs an address"), ("head:6379", 2, "num_cpus goes with --ray local only"),
                                   ("local", 0, "num_cpus must be >= 1")):
        with pytest.raises(ray_cluster.RayError, match=message):
            with ray_cluster.connect(address, cpus):
                pass
    # A cluster on this machine keeps the driver on loopback too; another machine's address does not.
    assert [ray_cluster.on_loopback(a) for a in ("127.0.0.1:6379", "ray://localhost:10001", "ray://[::1]:10001", "head:6379", "ray://10.0.0.2:10001")] \
        == [True, True, True, False, False]


@pytest.mark.slow
def test_episodes_on_ray_give_the_records_of_a_local_run(local_ray, tmp_path, monkeypatch):
    suite_path = tmp_path / "suite.toml"
    suite_path.write_text(SUITE)
    local = evaluate("baseline", load_suite(suite_path))
    chunks = []
    real = ray_cluster.run_tasks

    def spy(ray, fn, items, **kw):
        items = list(items)
        chunks.append(len(items))
        return real(ray, fn, items, **kw)

    monkeypatch.setattr(ray_cluster, "run_tasks", spy)
    out = tmp_path / "ray.json"
    assert flipper(["eval", "--policy", "baseline", "--suite", str(suite_path), "--ray", "local", "--json", str(out)]) == 0
    assert chunks == [3]  # flat's two episodes in two chunks (the cluster's 2 CPUs), step_up's one
    on_ray = json.loads(out.read_text())
    assert on_ray["episodes"] == [{k: v for k, v in r.items() if k != "trace"} for r in local["episodes"]]
    assert on_ray["summary"] == json.loads(json.dumps(local["summary"]))
    assert ray_cluster.episode_cluster() is None  # the switch is off again after the command


@pytest.mark.slow
def test_a_local_ray_instance_listens_on_loopback_only(local_ray):
    sockets = ray_cluster.listening_sockets()
    names = {s["process"] for s in sockets}
    assert {"gcs_server", "raylet"} <= names, sockets
    assert [s for s in sockets if not s["loopback"]] == []


@pytest.mark.slow
def test_trials_as_ray_tasks_share_the_study_and_a_storage_the_nodes_cannot_see_is_refused(local_ray, tmp_path):
    from test_tune import BASE, SWEEP

    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "sweep.toml").write_text(SWEEP)
    sweep = tune.Sweep.load(tmp_path / "sweep.toml")
    run = tmp_path / "run"
    lines = []
    tune.tune(sweep, run, trials=2, ray_address="local", log=lines.append)
    study = optuna.load_study(study_name=tune.STUDY_NAME, storage=tune.default_storage(run))
    assert sorted(t.number for t in study.trials) == [0, 1]
    assert all(t.state == TrialState.COMPLETE for t in study.trials)
    assert {t.user_attrs["run_dir"] for t in study.trials} == {str((run / "trials" / n).resolve()) for n in ("0000", "0001")}
    assert sorted(line.split(":")[0] for line in lines if line.startswith("trial ")) == ["trial 0", "trial 1"]
    with pytest.raises(ValueError, match="no study at"):
        tune.check_storage_reachable(local_ray, f"sqlite:///{tmp_path / 'elsewhere.db'}")
    assert not (tmp_path / "elsewhere.db").exists()  # the probe creates no file
