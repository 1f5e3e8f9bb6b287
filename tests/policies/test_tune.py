"""Sweeps: the [search] table is checked like every config, a study continues after a stop or a kill,
held-out evaluations prune a trial, and the best values come out as a config that extends the base."""

import json
import tomllib

import optuna
import pytest
from optuna.trial import TrialState

from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning import tune
from flipperctl.policies.learning.training import TrainConfig
from flipperctl.tools.cli import main as flipper

BASE = """
algo = "td3"
env = "Flipper-Flat-v0"
n_envs = 1
vec_env = "dummy"
eval_every = 100
eval_episodes = 1
eval_seed = 10000
checkpoint_every = 100000
[hyperparams]
gamma = 0.98
learning_rate = 7e-4
batch_size = 32
buffer_size = 2000
learning_starts = 50
action_noise_sigma = 0.2
policy_kwargs = { net_arch = [16] }
"""

SWEEP = """
extends = "base.toml"
eval_every = 100

[search]
metric = "mean_return"
timesteps = 100
startup_trials = 1
pruner = "none"

[search.params]
"hyperparams.learning_rate" = { type = "float", low = 1e-4, high = 1e-2, log = true }
"hyperparams.policy_kwargs.net_arch" = { type = "categorical", choices = [[16], [16, 16]] }
"""


def _files(tmp_path, sweep: str = SWEEP):
    (tmp_path / "base.toml").write_text(BASE)
    (tmp_path / "sweep.toml").write_text(sweep)
    return tmp_path / "sweep.toml"


def _study(run):
    return optuna.load_study(study_name=tune.STUDY_NAME, storage=f"sqlite:///{run / 'study.db'}")


@pytest.mark.parametrize("line, field, allowed", [
    ('metric = "tip_overs"', "search.metric", "success_rate, mean_progress, mean_return"),
    ('pruner = "hyperband"', "search.pruner", "median, none"),
    ('[search.params.x]\ntype = "float"\nlow = 1\nhigh = 2\nbounds = 3', "search.params.x.bounds", "allowed: type, low, high, log, step, choices"),
    ('[search.params."hyperparams.gamma"]\ntype = "uniform"\nlow = 0.9\nhigh = 0.99', 'search.params.hyperparams.gamma.type', "float, int, categorical"),
    ('[search.params."hyperparams.gamma"]\ntype = "float"\nlow = 0.0\nhigh = 0.99\nlog = true', "search.params.hyperparams.gamma.low", "must be > 0 for a log-uniform"),
    ('[search.params."hyperparams.gamma"]\ntype = "float"\nlow = 0.99\nhigh = 0.9', "search.params.hyperparams.gamma.high", "must be >= low"),
    ('[search.params.n_envs]\ntype = "int"\nlow = 1.5\nhigh = 4', "search.params.n_envs.low", "must be an integer"),
    ('[search.params.n_envs]\ntype = "int"\nlow = 0\nhigh = 4', "search.params.n_envs.low", "n_envs: must be >= 1, got 0"),
    ('[search.params."hyperparams.gamma_typo"]\ntype = "float"\nlow = 0.9\nhigh = 0.99', "search.params.hyperparams.gamma_typo.low",
     "is no TD3 hyperparameter; allowed:"),
    ('[search.params.learning_rate]\ntype = "float"\nlow = 0.9\nhigh = 0.99', "search.params.learning_rate", "names no training config field; allowed: algo, env"),
    ('[search.params.reward]\ntype = "categorical"\nchoices = ["dense", "dense"]', "search.params.reward.choices", "must not repeat a value"),
    ('[search.params.reward]\ntype = "categorical"\nchoices = ["dense", "shiny"]', "search.params.reward.choices[1]", "must be one of sparse"),
])
def test_the_search_table_is_checked_and_errors_name_the_file_the_field_and_what_is_allowed(tmp_path, line, field, allowed):
    # A setting of [search] goes under its header; a parameter's table goes at the end, beside the valid ones.
    if line.startswith("["):
        text = SWEEP + "\n" + line + "\n"
    else:
        key = line.split("=")[0].strip()
        text = "\n".join(x for x in SWEEP.splitlines() if not x.startswith(f"{key} =")).replace("[search]\n", f"[search]\n{line}\n")
    path = _files(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        tune.Sweep.load(path)
    assert err.value.field == field
    assert allowed in str(err.value)
    assert str(err.value).startswith(f"{path}: {field}: ")


def test_a_sweep_without_a_search_table_or_with_a_bad_base_is_refused_naming_the_file(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    with pytest.raises(ConfigError, match=r"base\.toml: search: is missing"):
        tune.Sweep.load(tmp_path / "base.toml")
    (tmp_path / "base.toml").write_text(BASE.replace("n_envs = 1", "n_envs = 0"))
    (tmp_path / "sweep.toml").write_text(SWEEP)
    with pytest.raises(ConfigError) as err:
        tune.Sweep.load(tmp_path / "sweep.toml")
    assert err.value.field == "n_envs" and err.value.file == tmp_path / "base.toml"


def test_a_study_continues_with_its_trials_kept_and_the_best_values_extend_the_base(tmp_path, capsys):
    sweep = _files(tmp_path)
    run = tmp_path / "run"
    command = ["tune", str(sweep), "--trials", "2", "--out", str(run)]
    assert flipper(command) == 0
    first = [(t.number, t.state, t.value, t.params) for t in _study(run).trials]
    capsys.readouterr()
    assert [t[1] for t in first] == [TrialState.COMPLETE] * 2
    assert (run / "trials" / "0000" / "final_model.zip").exists() and (run / "trials" / "0001" / "evaluations.json").exists()

    # A kill leaves its trial running in the study: the next run marks it failed and runs its values again.
    study = _study(run)
    killed = study.ask({"hyperparams.learning_rate": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True),
                        "hyperparams.policy_kwargs.net_arch": optuna.distributions.CategoricalDistribution(["[16]", "[16, 16]"])})
    killed_params = dict(killed.params)
    assert flipper(command[:3] + ["1"] + command[4:]) == 0  # the same command again, one trial
    out = capsys.readouterr().out
    trials = _study(run).trials
    assert [(t.number, t.state, t.value, t.params) for t in trials[:2]] == first  # earlier trials kept as they were
    assert trials[2].state == TrialState.FAIL and trials[3].state == TrialState.COMPLETE
    assert trials[3].params == killed_params and trials[3].user_attrs["rerun_of"] == 2
    assert "interrupted trials: 2 (marked failed; their values run again)" in out

    table = out.split("best: trial")[0]
    assert "| trial | state | mean_return | last step | seconds | hyperparams.learning_rate | hyperparams.policy_kwargs.net_arch |" in table
    assert sum(line.startswith("| ") and "| complete |" in line for line in table.splitlines()) == 3
    best = max((t for t in trials if t.state == TrialState.COMPLETE), key=lambda t: t.value)
    assert f"best: trial {best.number}, mean_return {best.value:.4g}" in out

    written = tomllib.loads((run / "best.toml").read_text())
    net_arch = json.loads(best.params["hyperparams.policy_kwargs.net_arch"])
    # Only the chosen values, and what the sweep file set beside its [search] table, over the base.
    assert written == {"extends": str((tmp_path / "base.toml").resolve()), "eval_every": 100,
                       "hyperparams": {"learning_rate": best.params["hyperparams.learning_rate"], "policy_kwargs": {"net_arch": net_arch}}}
    chosen = TrainConfig.load(run / "best.toml")  # as `flipper train --config RUN/best.toml` reads it
    assert chosen.hyperparams["learning_rate"] == best.params["hyperparams.learning_rate"]
    assert chosen.hyperparams["policy_kwargs"]["net_arch"] == net_arch and chosen.hyperparams["batch_size"] == 32
    assert chosen.eval_every == 100

    (tmp_path / "sweep.toml").write_text(SWEEP.replace("timesteps = 100", "timesteps = 300"))
    assert flipper(command) == 2  # another sweep into the same study is refused
    assert "holds trials of another sweep (search differ)" in capsys.readouterr().err


def test_a_trial_below_the_median_of_earlier_trials_is_pruned_at_its_first_evaluation(tmp_path):
    sweep = tune.Sweep.load(_files(tmp_path, SWEEP.replace("timesteps = 100", "timesteps = 300")
                                              .replace('pruner = "none"', 'pruner = "median"')))
    run = tmp_path / "run"
    run.mkdir()
    study = tune.open_study(sweep, tune.default_storage(run))
    # An earlier trial far better at every evaluation than a 300-step run can be.
    study.add_trial(optuna.trial.create_trial(
        params={"hyperparams.learning_rate": 1e-3, "hyperparams.policy_kwargs.net_arch": "[16]"},
        distributions={"hyperparams.learning_rate": optuna.distributions.FloatDistribution(1e-4, 1e-2, log=True),
                       "hyperparams.policy_kwargs.net_arch": optuna.distributions.CategoricalDistribution(["[16]", "[16, 16]"])},
        value=1e9, intermediate_values={100: 1e9, 200: 1e9, 300: 1e9}))
    tune.tune(sweep, run, trials=1, log=lambda *_: None)
    trial = _study(run).trials[1]
    assert trial.state == TrialState.PRUNED
    assert list(trial.intermediate_values) == [100]
    records = json.loads((run / "trials" / "0001" / "evaluations.json").read_text())
    assert [r["timesteps"] for r in records] == [100]  # the run stopped there: no evaluation after it
    assert trial.intermediate_values[100] == records[0]["mean_return"]
    with pytest.raises(ValueError, match="no trial has completed"):
        tune.best_values(optuna.create_study(), sweep)


def test_tune_help_names_the_study_file_and_how_to_open_it_in_optuna_dashboard(capsys):
    with pytest.raises(SystemExit):
        flipper(["tune", "--help"])
    text = capsys.readouterr().out
    assert "optuna-dashboard sqlite:///RUN/study.db" in text and "--ray ADDRESS" in text and "[search.params]" in text


def test_the_written_config_reads_back_as_its_values():
    data = {"extends": "td3", "a": 1.5e-5, "b": "x \"q\" \\ é", "c": [[64, 64], [1]], "d": True,
            "hyperparams": {"lr": 3e-4, "policy_kwargs": {"net_arch": [8, 8], "ortho_init": False}, "odd.key": {}}}
    assert tomllib.loads(tune.to_toml(data)) == data


def test_the_shipped_sweep_loads_and_its_best_config_extends_the_td3_base_by_name(tmp_path):
    from flipperctl.policies.learning.training import CONFIG_DIR

    sweep = tune.Sweep.load(CONFIG_DIR / "sweeps" / "td3_learning.toml")
    assert sweep.search.metric == "success_rate" and set(sweep.search.params) == {
        "hyperparams.learning_rate", "hyperparams.batch_size", "hyperparams.gamma", "hyperparams.action_noise_sigma"}
    values = {"hyperparams.learning_rate": 3e-4, "hyperparams.batch_size": 512, "hyperparams.gamma": 0.97, "hyperparams.action_noise_sigma": 0.1}
    path = tmp_path / "best.toml"
    path.write_text(tune.best_config_text(sweep, values))
    assert tomllib.loads(path.read_text()) == {"extends": "td3", "hyperparams": {"learning_rate": 3e-4, "batch_size": 512, "gamma": 0.97,
                                                                                  "action_noise_sigma": 0.1}}
    config, base = TrainConfig.load(path), TrainConfig.load("td3")
    assert config.hyperparams == {**base.hyperparams, "learning_rate": 3e-4, "batch_size": 512, "gamma": 0.97, "action_noise_sigma": 0.1}
    assert {k: v for k, v in config.to_dict().items() if k != "hyperparams"} == {k: v for k, v in base.to_dict().items() if k != "hyperparams"}
