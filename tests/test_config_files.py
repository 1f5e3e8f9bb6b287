"""Every config and suite file kind is read and checked one way (onboard.schema): the shipped
files validate, the shipped policies' configs resolve to exactly what they trained with, and a
bad field names the file, the field and what is allowed."""

from __future__ import annotations

import dataclasses
import json
import shlex

import pytest

from flipperctl.hardware import HardwareConfig, HardwareConfigError
from flipperctl.onboard.schema import Checked, ConfigError, load, origin, setting
from flipperctl.policies.learning.evaluation import SUITE_DIR, load_suite, suite_seeds
from flipperctl.policies.learning.recipe import RECIPE_DIR, Recipe
from flipperctl.policies.learning.training import CONFIG_DIR, TrainConfig
from flipperctl.policies.runtime.exported import SHIPPED_DIR
from flipperctl.sim.config import TERRAIN_FAMILIES, EnvConfig

BASES = {"td3", "a2c"}
# Each config that is not a base, and the training records of the shipped runs it reproduces.
SHIPPED_CONFIGS = {
    "td3_mixed": ["td3_mixed/training.json"],
    "a2c_mixed": ["a2c_mixed/training.json"],
    "td3_ensemble": sorted(str(p.relative_to(SHIPPED_DIR)) for p in SHIPPED_DIR.glob("td3_ensemble/members/*/training.json")),
}


def _plain(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _recipe_configs() -> set[str]:
    return {Recipe.load(p.stem).config for p in RECIPE_DIR.glob("*.toml")}


def test_the_configs_are_one_base_per_algorithm_the_shipped_policies_and_the_recipes():
    assert _recipe_configs(), "at least one recipe (policies/recipes/)"
    assert {p.stem for p in CONFIG_DIR.glob("*.toml")} == BASES | set(SHIPPED_CONFIGS) | _recipe_configs()
    assert len(SHIPPED_CONFIGS["td3_ensemble"]) == 5
    for name in set(SHIPPED_CONFIGS) | _recipe_configs():
        text = (CONFIG_DIR / f"{name}.toml").read_text()
        assert "\nextends = " in text, f"{name} states only what it changes from another config"


@pytest.mark.parametrize("name, record", [(n, r) for n, records in SHIPPED_CONFIGS.items() for r in records])
def test_each_shipped_config_resolves_to_exactly_the_config_its_run_recorded(name, record):
    recorded = json.loads((SHIPPED_DIR / record).read_text())["config"]
    resolved = _plain(TrainConfig.load(name))
    defaults = _plain(TrainConfig(algo=recorded["algo"]))
    for key, value in resolved.items():
        # A field the record lacks was added after that run; its default is what the run did.
        assert value == recorded.get(key, defaults[key]), f"{name}: {key} is {value!r}, the run had {recorded.get(key)!r}"
    assert set(recorded) <= set(resolved), f"the record has fields no config has: {set(recorded) - set(resolved)}"


@pytest.mark.parametrize("card, config", [("td3_mixed", "td3_mixed"), ("a2c_mixed", "a2c_mixed"), ("td3_ensemble", "td3_ensemble")])
def test_each_cards_train_commands_are_the_recorded_ones_with_the_config_by_its_name(card, config):
    lines = [ln for ln in (SHIPPED_DIR / card / "README.md").read_text().splitlines() if ln.startswith("flipper train ")]
    records = [SHIPPED_DIR / card / "training.json"] if (SHIPPED_DIR / card / "training.json").exists() else sorted((SHIPPED_DIR / card).glob("members/*/training.json"))
    assert len(lines) == len(records)
    for line, record in zip(lines, records):
        words = shlex.split(line)
        recorded = json.loads(record.read_text())["command"]
        assert words[words.index("--config") + 1] == config
        i = recorded.index("--config")
        assert words[: len(recorded)] == recorded[: i + 1] + [config] + recorded[i + 2 :]
        assert words[len(recorded):] in ([], ["--stop-at-step", str(json.loads(record.read_text())["timesteps"]), "--max-minutes", "0"])


def test_a_config_extends_a_chain_merging_tables_key_by_key(tmp_path):
    (tmp_path / "mid.toml").write_text('extends = "td3_mixed"\nn_envs = 1\n[hyperparams]\nbatch_size = 64\n')
    (tmp_path / "top.toml").write_text('extends = "mid"\neval_episodes = 5\n')
    top, base = TrainConfig.load(tmp_path / "top.toml"), TrainConfig.load("td3_mixed")
    assert (top.n_envs, top.eval_episodes, top.hyperparams["batch_size"]) == (1, 5, 64)
    assert top.baseline_belly_push and top.hyperparams["gamma"] == 0.99  # from td3_mixed and td3_ensemble
    assert {k: v for k, v in top.hyperparams.items() if k != "batch_size"} == {k: v for k, v in base.hyperparams.items() if k != "batch_size"}


def test_an_extends_cycle_is_refused_with_the_cycle_named(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b"\nn_envs = 1\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\nalgo = "td3"\n')
    with pytest.raises(ConfigError, match=r"extends: makes a cycle: a.toml -> b.toml -> a.toml"):
        TrainConfig.load(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('extends = "no_such_config"\n')
    with pytest.raises(ConfigError, match="c.toml: extends: no config file no_such_config"):
        TrainConfig.load(tmp_path / "c.toml")


def test_an_error_names_the_file_that_set_the_bad_field(tmp_path):
    (tmp_path / "parent.toml").write_text('algo = "td3"\nvec_env = "threads"\n')
    (tmp_path / "child.toml").write_text('extends = "parent"\nn_envs = 1\n')
    with pytest.raises(ConfigError) as err:
        TrainConfig.load(tmp_path / "child.toml")
    assert err.value.file == tmp_path / "parent.toml" and err.value.field == "vec_env"
    assert str(err.value) == f"{tmp_path / 'parent.toml'}: vec_env: must be one of subproc, dummy; got 'threads'"


@dataclasses.dataclass
class _Inner(Checked):
    a: int = setting(0, low=0)
    b: int = setting(0, low=0)


@dataclasses.dataclass
class _Outer(Checked):
    inner: _Inner = dataclasses.field(default_factory=_Inner)
    n: int = 0


def test_an_error_in_a_table_names_the_file_that_set_the_bad_key_not_the_last_to_touch_the_table(tmp_path):
    (tmp_path / "base.toml").write_text("n = 1\n[inner]\na = -1\n")
    (tmp_path / "child.toml").write_text('extends = "base.toml"\n[inner]\nb = 2\n')
    with pytest.raises(ConfigError) as err:
        load(_Outer, tmp_path / "child.toml")
    assert err.value.field == "inner.a" and err.value.file == tmp_path / "base.toml"
    (tmp_path / "fixed.toml").write_text('extends = "child.toml"\n[inner]\na = 3\nb = -2\n')
    with pytest.raises(ConfigError) as err:
        load(_Outer, tmp_path / "fixed.toml")
    assert err.value.field == "inner.b" and err.value.file == tmp_path / "fixed.toml"


def test_a_suite_error_in_a_nested_table_names_the_file_that_set_it(tmp_path):
    (tmp_path / "base.toml").write_text('[[entry]]\nterrain = "flat"\n[entry.config.terrain]\nfamily = "lava"\n')
    (tmp_path / "child.toml").write_text('extends = "base.toml"\nseed = 5\n')
    with pytest.raises(ConfigError) as err:
        load_suite(tmp_path / "child.toml")
    assert err.value.field.startswith("entry[0].config") and err.value.file == tmp_path / "base.toml"


def test_the_origin_of_a_field_is_that_of_its_longest_recorded_prefix(tmp_path):
    base, child = tmp_path / "base.toml", tmp_path / "child.toml"
    origins = {"inner": child, "inner.a": base, "inner.b": child, "entry": base}
    assert origin(origins, "inner.a", child) == base and origin(origins, "inner.b", child) == child
    assert origin(origins, "inner.c.d", base) == child  # the file that last set a key of the table
    assert origin(origins, "entry[2].difficulty", child) == base
    assert origin(origins, "other", child) == child


# A bad field in each file kind: the error names the file, the field and what is allowed there.
BAD_FILES = [
    ("train", 'extends = "td3"\nn_envs = 0\n', "n_envs", "must be >= 1, got 0"),
    ("train", 'extends = "td3"\n[hyperparams]\nlearnig_rate = 1e-3\n', "hyperparams.learnig_rate", "allowed: learning_rate, buffer_size"),
    ("train", 'extends = "td3"\nenv_kwargs = { config = { terrain = { family = "lava" } } }\n', "env_kwargs.config.terrain.family", "one of flat, step_up"),
    ("train", 'extends = "td3"\nmax_minutes = "an hour"\n', "max_minutes", "must be a finite number"),
    ("suite", 'seed = 3\n[[entry]]\nterrain = "lava"\n', "entry[0].terrain", "one of flat, step_up"),
    ("suite", 'episodes = 0\n[[entry]]\nterrain = "flat"\n', "episodes", "must be >= 1, got 0"),
    ("suite", '[[entry]]\nterrain = "flat"\ndifficulty = [0.5, 2.0]\n', "entry[0].difficulty[1]", "must be in [0.0, 1.0], got 2.0"),
    ("suite", '[[entry]]\nterrain = "flat"\n[entry.config.randomization.terms]\nmas = [1.0, 1.0]\n', "entry[0].config.randomization.terms.mas", "allowed: mass, com"),
    ("suite", 'name = "nothing"\n', "entry", "at least 1 entry"),
    ("suite", '[[entry]]\ndifficulty = [0.0, 1.0]\n', "entry[0].terrain", "is required"),
    ("env", '[task]\nspeed = [0.2, 0.9]\n', "task.speed[1]", "must be in [0.0, 0.4]"),
    ("env", '[physics]\nsolver_iterations = 2.5\n', "physics.solver_iterations", "must be an integer"),
    ("hardware", '[bus]\nbitrate = 5\n', "bus.bitrate", "must be in [10000, 1000000]"),
    ("hardware", '[timing]\npolicy_runner = "gpu"\n', "timing.policy_runner", "one of process, thread"),
    ("hardware", '[nodes]\nimu = 200\n', "nodes.imu", "must be in [1, 127]"),
    ("recipe", 'timesteps = 0\n', "timesteps", "must be >= 1, got 0"),
    ("recipe", '[imitation]\ndifficulty = [0.9, 0.2]\n', "imitation.difficulty", "must have low <= high"),
    ("recipe", 'config = "td3_nothing"\n', "config", "td3_nothing"),
]
READERS = {"train": TrainConfig.load, "suite": load_suite, "env": EnvConfig.load, "hardware": HardwareConfig.load, "recipe": Recipe.load}


@pytest.mark.parametrize("kind, text, field, allowed", BAD_FILES)
def test_a_bad_field_names_the_file_the_field_and_what_is_allowed(tmp_path, kind, text, field, allowed):
    path = tmp_path / f"bad_{kind}.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        READERS[kind](path)
    assert err.value.field == field and allowed in err.value.message
    assert str(err.value).startswith(f"{path}: {field}: ")
    if kind == "hardware":
        assert isinstance(err.value, HardwareConfigError)


@pytest.mark.parametrize("kind", sorted(READERS))
def test_an_unknown_field_lists_the_allowed_ones_and_bad_toml_is_named(tmp_path, kind):
    path = tmp_path / "typo.toml"
    head = {"train": 'algo = "td3"\n', "suite": '[[entry]]\nterrain = "flat"\n', "env": "", "hardware": "", "recipe": ""}[kind]
    path.write_text('colour = "red"\n' + head)
    with pytest.raises(ConfigError, match=rf"typo.toml: colour: unknown field; allowed: \w+"):
        READERS[kind](path)
    path.write_text("this is = = not toml\n")
    with pytest.raises(ConfigError, match="typo.toml: is not valid TOML"):
        READERS[kind](path)


def test_the_error_types_are_one_family():
    from flipperctl.sim.config import ConfigError as SimConfigError

    assert SimConfigError is ConfigError and issubclass(HardwareConfigError, ConfigError) and issubclass(ConfigError, ValueError)
    with pytest.raises(HardwareConfigError, match="^timing.policy_nice: must be in \\[0, 19\\], got 30$"):
        HardwareConfig.from_dict({"timing": {"policy_nice": 30}})


def test_env_and_hardware_files_set_what_they_name_and_keep_the_rest(tmp_path):
    env = tmp_path / "env.toml"
    env.write_text('blind = true\n[randomization.terms]\nmass = [1.2, 1.2]\n')
    cfg = EnvConfig.load(env)
    assert cfg.blind and cfg.randomization.terms["mass"] == (1.2, 1.2)
    assert cfg.randomization.terms["latency"] == EnvConfig().randomization.terms["latency"]
    hw = tmp_path / "robot.toml"
    hw.write_text('[bus]\ninterface = "socketcan"\nchannel = "can0"\n[nodes]\nflippers = [11, 12, 13, 14]\n')
    h = HardwareConfig.load(hw)
    assert (h.bus.interface, h.bus.channel, h.nodes.flippers, h.nodes.tracks) == ("socketcan", "can0", (11, 12, 13, 14), (5, 6))


@pytest.mark.parametrize("name", sorted(p.stem for p in SUITE_DIR.glob("*.toml")))
def test_every_shipped_suite_validates_and_names_itself(name):
    suite = load_suite(name)
    assert suite["name"] == name and suite["description"] and suite["entry"]


def test_a_suite_extends_another_but_its_name_and_description_are_its_own(tmp_path):
    (tmp_path / "mine.toml").write_text('extends = "hard"\nseed = 90000\n')
    mine, hard = load_suite(tmp_path / "mine.toml"), load_suite("hard")
    assert mine["name"] == "mine" and "description" not in mine and mine["seed"] == 90000
    assert mine["entry"] == hard["entry"] and all(e["difficulty"] == [0.8, 1.0] for e in mine["entry"])


def _shipped_evaluations():
    for path in sorted(SHIPPED_DIR.glob("*/eval_*.json")):
        suite = path.stem[len("eval_"):]
        if (SUITE_DIR / f"{suite}.toml").exists():
            yield pytest.param(path, suite, id=f"{path.parent.name}-{suite}")


@pytest.mark.parametrize("path, suite_name", list(_shipped_evaluations()))
def test_each_shipped_evaluation_is_the_episodes_its_suite_file_names(path, suite_name):
    """The suite files still name exactly the episodes the shipped figures were measured on."""
    suite = load_suite(suite_name)
    episodes = json.loads(path.read_text())["episodes"]
    expected = [(e["name"], seed) for k, e in enumerate(suite["entry"]) for seed in suite_seeds(suite, k)]
    assert [(r["entry"], r["seed"]) for r in episodes] == expected
    ranges = {e["name"]: e["difficulty"] for e in suite["entry"]}
    terrains = {e["name"]: e["terrain"] for e in suite["entry"]}
    for r in episodes:
        low, high = ranges[r["entry"]]
        assert low <= r["difficulty"] <= high
        terrain = terrains[r["entry"]]  # a mixed course records its segments' families
        assert r["terrain"] == terrain or (terrain == "mixed" and set(r["terrain"].split("+")) <= set(TERRAIN_FAMILIES) - {"mixed"})
