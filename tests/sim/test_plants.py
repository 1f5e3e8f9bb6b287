"""Plant files: one robot's dynamics and sensors as EnvConfig overrides, read and checked one
way, taken by suite entries and by eval, drive and train with --plant."""

from __future__ import annotations

import pytest

from flipperctl.onboard.schema import ConfigError
from flipperctl.policies.learning.suites import load_suite, on_plant
from flipperctl.sim.config import PLANTS_DIR, EnvConfig, load_plant
from flipperctl.tools.cli import main


def test_every_shipped_plant_loads_by_name_and_is_one_robot():
    names = sorted(p.stem for p in PLANTS_DIR.glob("*.toml"))
    assert {"nominal", "shifted", "heavy_slippery", "light_weak_slow"} <= set(names)
    for name in names:
        cfg = EnvConfig.from_dict(load_plant(name))
        for term, (low, high) in cfg.randomization.terms.items():
            assert low == high, f"{name}: {term} is a range, a plant is one robot"


def test_a_bad_plant_file_names_its_field_and_an_unknown_name_lists_the_shipped_plants(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[randomization.terms]\nmass = [0.0, 1.0]\n")
    with pytest.raises(ConfigError, match=r"bad.toml.*mass"):
        load_plant(bad)
    with pytest.raises(FileNotFoundError, match="heavy_slippery"):
        load_plant("no_such_plant")


def test_a_suite_entry_runs_on_its_plant_with_its_own_overrides_on_top(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[[entry]]\nterrain = "flat"\nplant = "shifted"\n[entry.config.randomization.terms]\nlatency = [0.1, 0.1]\n')
    config = load_suite(path)["entry"][0]["config"]
    terms = config["randomization"]["terms"]
    assert terms["latency"] == [0.1, 0.1]  # the entry's own
    assert terms["mass"] == load_plant("shifted")["randomization"]["terms"]["mass"]  # the plant's
    path.write_text('[[entry]]\nterrain = "flat"\nplant = "nope"\n')
    with pytest.raises(ConfigError, match=r"entry\[0\]\.plant: no plant nope"):
        load_suite(path)


def test_the_plant_suites_are_the_shifted_suites_seeds_on_their_plants():
    shifted = load_suite("shifted")
    for name in ("heavy_slippery", "light_weak_slow"):
        suite = load_suite(name)
        assert (suite["seed"], suite["episodes"]) == (shifted["seed"], shifted["episodes"])
        assert suite["entry"][0]["config"] == load_plant(name)


def test_on_plant_lays_the_plant_over_every_entry_and_names_the_suite():
    suite = on_plant(load_suite("nominal"), "light_weak_slow")
    assert suite["name"] == "nominal@light_weak_slow"
    strength = load_plant("light_weak_slow")["randomization"]["terms"]["flipper_strength"]
    assert all(e["config"]["randomization"]["terms"]["flipper_strength"] == strength for e in suite["entry"])


@pytest.mark.parametrize("command", [["eval", "--policy", "baseline", "--suite", "nominal_mixed"], ["drive"], ["train", "--algo", "td3", "--out", "unused"]])
def test_each_command_that_takes_a_plant_stops_on_a_bad_one_naming_it(command, capsys):
    with pytest.raises(SystemExit, match="--plant nope: no plant nope"):
        main([*command, "--plant", "nope"])


def test_train_on_a_plant_trains_and_picks_checkpoints_on_its_config(monkeypatch, tmp_path):
    from flipperctl.policies.learning import training

    seen = {}
    monkeypatch.setattr(training, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and {})
    main(["train", "--algo", "td3", "--out", str(tmp_path), "--plant", "heavy_slippery", "--no-progress"])
    config = seen["cfg"].env_kwargs["config"]
    assert config["randomization"] == load_plant("heavy_slippery")["randomization"]
    training.check_env_kwargs(seen["cfg"].env_kwargs)
