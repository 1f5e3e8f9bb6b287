"""Safe export and the numpy inference runtime."""

import json
import pickle
import subprocess
import sys

import numpy as np
import pytest

from flipperctl.policies.learning.export import export_model
from flipperctl.policies.runtime.exported import PolicyLoadError, load_policy


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Tiny TD3 and A2C models (a few hundred steps) with VecNormalize statistics."""
    from stable_baselines3 import A2C, TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from flipperctl.sim.env import FlipperEnv

    out = {}
    root = tmp_path_factory.mktemp("models")
    for name, cls, kw in (
        ("td3", TD3, dict(learning_starts=50, batch_size=32, policy_kwargs={"net_arch": [32, 32]})),
        ("a2c", A2C, dict(n_steps=8, use_sde=True, policy_kwargs={"net_arch": [32, 32], "log_std_init": -2.0})),
    ):
        venv = VecNormalize(DummyVecEnv([lambda: FlipperEnv(terrain="flat")]), norm_obs=True, norm_reward=False)
        model = cls("MlpPolicy", venv, seed=0, device="cpu", **kw)
        model.learn(200)
        model.save(str(root / f"{name}.zip"))
        venv.save(str(root / f"{name}_vn.pkl"))
        (root / f"{name}_run.json").write_text(json.dumps({"algo": name}))
        out[name] = (model, venv, root)
        venv.close()
    return out


@pytest.mark.parametrize("algo", ["td3", "a2c"])
def test_runtime_matches_stable_baselines3_to_1e5(trained, algo, tmp_path):
    model, venv, root = trained[algo]
    path = export_model(root / f"{algo}.zip", tmp_path / algo, root / f"{algo}_vn.pkl", root / f"{algo}_run.json")
    policy = load_policy(path)
    rng = np.random.default_rng(0)
    worst, inside = 0.0, 0
    for _ in range(200):
        # Observations like the ones training saw: around the running statistics.
        rms = venv.obs_rms
        obs = (rms.mean + np.sqrt(rms.var) * rng.normal(0.0, 1.0, rms.mean.shape)).astype(np.float32)
        expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        got = policy(obs)
        worst = max(worst, float(np.abs(got - expected).max()))
        inside += int(np.any(np.abs(expected) < 0.99))
    assert worst < 1e-5
    assert inside > 100  # most actions are not clipped, so the comparison means something


def test_loader_refuses_a_pickle_with_a_payload_without_unpickling_it(tmp_path):
    marker = tmp_path / "payload_ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    bad = tmp_path / "policy.pkl"
    bad.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(PolicyLoadError, match="pickle"):
        load_policy(bad)
    # Also disguised as an export: a pickle renamed to policy.safetensors.
    folder = tmp_path / "disguised"
    folder.mkdir()
    (folder / "policy.safetensors").write_bytes(pickle.dumps(Payload()))
    (folder / "policy.json").write_text("{}")
    with pytest.raises(PolicyLoadError):
        load_policy(folder)
    assert not marker.exists()


def test_loader_refuses_a_stable_baselines3_zip(trained):
    _, _, root = trained["td3"]
    with pytest.raises(PolicyLoadError, match="zip"):
        load_policy(root / "td3.zip")


def test_loader_refuses_other_robots_and_other_layouts(trained, tmp_path):
    _, _, root = trained["td3"]
    path = export_model(root / "td3.zip", tmp_path / "p", root / "td3_vn.pkl")
    meta = json.loads((path / "policy.json").read_text())
    meta["robot_description_hash"] = "0123456789abcdef"
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="robot description"):
        load_policy(path)
    meta = json.loads(json.dumps(meta))
    from flipperctl.robot import DEFAULT_ROBOT

    meta["robot_description_hash"] = DEFAULT_ROBOT.description_hash()
    meta["observation"]["layout"][0]["size"] = 3
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="layout"):
        load_policy(path)


def test_runtime_imports_neither_sb3_nor_pybullet():
    code = (
        "import sys; import flipperctl.policies.runtime.exported as r; "
        "bad = [m for m in ('stable_baselines3', 'pybullet', 'flipperctl.sim', 'torch') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr


def test_residual_policy_exports_baseline_plus_scaled_network(trained, tmp_path):
    from flipperctl.policies.runtime.baseline import BaselineController
    from flipperctl.policies.learning.residual import combine

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    policy = load_policy(export_model(root / "td3.zip", tmp_path / "res", root / "td3_vn.pkl", root / "res_run.json"))
    base = BaselineController(policy.observation_builder(), policy.action_mapping())
    rng = np.random.default_rng(1)
    rms = venv.obs_rms
    for _ in range(50):
        obs = (rms.mean + np.sqrt(rms.var) * rng.normal(0.0, 1.0, rms.mean.shape)).astype(np.float32)
        net, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        np.testing.assert_allclose(policy(obs), combine(base(obs), net, 0.5), atol=1e-5)
    assert policy.residual_scale == 0.5


def test_mirror_averaged_policy_is_left_right_symmetric_and_matches_stable_baselines3(trained, tmp_path):
    """policy(o) = baseline(o) + scale * (net(o) + mirror(net(mirror(o)))) / 2, with net the SB3
    actor; so policy(mirror(o)) = mirror(policy(o)) exactly, while the plain export is not."""
    from flipperctl.policies.runtime.baseline import BaselineController
    from flipperctl.policies.learning.residual import combine
    from flipperctl.tools.cli import main

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    plain = load_policy(export_model(root / "td3.zip", tmp_path / "plain", root / "td3_vn.pkl", root / "res_run.json"))
    mirrored = load_policy(export_model(root / "td3.zip", tmp_path / "m", root / "td3_vn.pkl", root / "res_run.json", mirror_average=True))
    # Re-exporting the plain export gives the same policy (the weights are copied).
    assert main(["export", "--policy", str(tmp_path / "plain"), "--mirror-average", "--out", str(tmp_path / "again")]) == 0
    again = load_policy(tmp_path / "again")
    assert main(["export", "--policy", str(tmp_path / "again"), "--mirror-average", "--out", str(tmp_path / "twice")]) == 2
    assert not (tmp_path / "twice").exists()  # refused: mirror-averaged already
    b, mapping = mirrored.observation_builder(), mirrored.action_mapping()
    base = BaselineController(b, mapping)
    rng = np.random.default_rng(2)
    rms = venv.obs_rms
    asymmetry = 0.0
    for _ in range(50):
        obs = (rms.mean + np.sqrt(rms.var) * rng.normal(0.0, 1.0, rms.mean.shape)).astype(np.float32)
        net, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        net_m, _ = model.predict(venv.normalize_obs(b.mirror(obs)), deterministic=True)
        expected = combine(base(obs), 0.5 * (net + mapping.mirror(net_m)), 0.5)
        np.testing.assert_allclose(mirrored(obs), expected, atol=1e-5)
        np.testing.assert_array_equal(again(obs), mirrored(obs))
        np.testing.assert_allclose(mirrored(b.mirror(obs)), mapping.mirror(mirrored(obs)), atol=1e-6)
        asymmetry = max(asymmetry, float(np.abs(plain(b.mirror(obs)) - mapping.mirror(plain(obs))).max()))
    assert asymmetry > 1e-3  # the plain network is not symmetric: the check above means something


def test_gated_residual_policy_acts_as_the_baseline_on_stairs_up_and_as_before_elsewhere(trained, tmp_path):
    """`flipper export --policy P --residual-gate stairs_up`: the same weights, the correction shut off
    where the baseline sees a flight of stairs up (policies.runtime.gates), the plain policy's action elsewhere;
    a training run's gate (its config's residual_gate) is exported with it."""
    from flipperctl.policies.runtime.baseline import BaselineController
    from flipperctl.sim.env import FlipperEnv
    from flipperctl.tools.cli import main

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    export_model(root / "td3.zip", tmp_path / "plain", root / "td3_vn.pkl", root / "res_run.json")
    assert main(["export", "--policy", str(tmp_path / "plain"), "--residual-gate", "stairs_up", "--out", str(tmp_path / "gated")]) == 0
    plain, gated = load_policy(tmp_path / "plain"), load_policy(tmp_path / "gated")
    assert gated.residual_gate == "stairs_up" and plain.residual_gate is None
    net_calls = []  # where the gate is shut the network is not run at all
    gated.network = lambda obs, run=gated.network: net_calls.append(1) or run(obs)

    env = FlipperEnv(terrain="stairs_up", difficulty=0.5, randomize=False)
    try:
        baseline = BaselineController(env.builder, env.mapping)
        obs, _ = env.reset(seed=0)
        shut = opened = 0
        for _ in range(250):
            if baseline.stairs_up_ahead(obs):
                calls = len(net_calls)
                np.testing.assert_array_equal(gated(obs), np.clip(baseline(obs), -1.0, 1.0))
                np.testing.assert_array_equal(gated.correction(obs), np.zeros(5))  # what evaluation reports
                assert len(net_calls) == calls
                shut += int(np.abs(plain(obs) - gated(obs)).max() > 1e-3)  # the correction it shuts off
            else:
                np.testing.assert_array_equal(gated(obs), plain(obs))
                np.testing.assert_array_equal(gated.correction(obs), plain.network(obs))
                opened += 1
            obs, _, terminated, truncated, _ = env.step(gated(obs))
            if terminated or truncated:
                break
    finally:
        env.close()
    assert shut > 20 and opened > 20  # both branches seen, and the plain policy differs where it shuts

    # Refused: a second gate, an unknown gate, a gate on a plain (non-residual) policy, both re-exports at once.
    assert main(["export", "--policy", str(tmp_path / "gated"), "--residual-gate", "stairs_up", "--out", str(tmp_path / "twice")]) == 2
    assert main(["export", "--policy", str(tmp_path / "plain"), "--residual-gate", "ramps", "--out", str(tmp_path / "unknown")]) == 2
    export_model(root / "td3.zip", tmp_path / "nonres", root / "td3_vn.pkl", root / "td3_run.json")
    assert main(["export", "--policy", str(tmp_path / "nonres"), "--residual-gate", "stairs_up", "--out", str(tmp_path / "nonres_gated")]) == 2
    with pytest.raises(SystemExit, match="one of --mirror-average, --residual-gate or --belly-push"):
        main(["export", "--policy", str(tmp_path / "plain"), "--residual-gate", "stairs_up", "--mirror-average", "--out", str(tmp_path / "both")])
    for refused in ("twice", "unknown", "nonres_gated", "both"):
        assert not (tmp_path / refused).exists()
    meta = json.loads((tmp_path / "gated" / "policy.json").read_text())
    meta["residual_gate"] = "ramps"
    (tmp_path / "gated" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="residual gate must be one of stairs_up"):
        load_policy(tmp_path / "gated")

    (root / "gate_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5, "residual_gate": "stairs_up"}}))
    assert load_policy(export_model(root / "td3.zip", tmp_path / "trained_gated", root / "td3_vn.pkl", root / "gate_run.json")).residual_gate == "stairs_up"
    # Or given at export (policies.learning.shipping --residual-gate): the same metadata as the re-export's.
    direct = load_policy(export_model(root / "td3.zip", tmp_path / "direct", root / "td3_vn.pkl", root / "res_run.json", residual_gate="stairs_up"))
    assert direct.residual_gate == "stairs_up" and direct.meta["network"] == gated.meta["network"]
    with pytest.raises(ValueError, match="not a residual"):
        export_model(root / "td3.zip", tmp_path / "direct_plain", root / "td3_vn.pkl", root / "td3_run.json", residual_gate="stairs_up")


def test_residual_policy_re_exported_over_the_belly_push_baseline(trained, tmp_path):
    """`flipper export --policy P --belly-push`: the same weights over the baseline with its
    belly_push rule (policies.runtime.baseline): the plain policy's action plus the rule's change where
    the terrain reaches the belly, the same action elsewhere. A training run's setting is exported
    with it; a plain (non-residual) policy, a second re-export and a non-boolean are refused."""
    from flipperctl.policies.runtime.baseline import BaselineController
    from flipperctl.policies.learning.evaluation import make_eval_env
    from flipperctl.policies.learning.residual import combine
    from flipperctl.tools.cli import main

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    export_model(root / "td3.zip", tmp_path / "plain", root / "td3_vn.pkl", root / "res_run.json")
    assert main(["export", "--policy", str(tmp_path / "plain"), "--belly-push", "--out", str(tmp_path / "push")]) == 0
    plain, push = load_policy(tmp_path / "plain"), load_policy(tmp_path / "push")
    assert push.meta["baseline_belly_push"] is True and "baseline_belly_push" not in plain.meta
    env = make_eval_env("rough", (0.3, 1.0))
    try:
        u = env.unwrapped
        rule = BaselineController(u.builder, u.mapping, belly_push=True)
        touched = same = 0
        for seed in range(66033, 66038):  # episodes until the belly has met the terrain often enough
            obs, _ = env.reset(seed=seed)
            for _ in range(400):
                np.testing.assert_allclose(push(obs), combine(rule(obs), plain.network(obs), 0.5), atol=1e-6)
                if any(rule.belly_contact(obs)):
                    touched += int(np.abs(push(obs) - plain(obs)).max() > 1e-3)
                else:
                    np.testing.assert_array_equal(push(obs), plain(obs))
                    same += 1
                obs, _, terminated, truncated, _ = env.step(push(obs))
                if terminated or truncated:
                    break
            if touched > 10 and same > 10:
                break
    finally:
        env.close()
    assert touched > 10 and same > 10  # both seen, and the rule changes the action where it acts

    assert main(["export", "--policy", str(tmp_path / "push"), "--belly-push", "--out", str(tmp_path / "twice")]) == 2
    export_model(root / "td3.zip", tmp_path / "nonres", root / "td3_vn.pkl", root / "td3_run.json")
    assert main(["export", "--policy", str(tmp_path / "nonres"), "--belly-push", "--out", str(tmp_path / "nonres_push")]) == 2
    assert not (tmp_path / "twice").exists() and not (tmp_path / "nonres_push").exists()
    meta = json.loads((tmp_path / "push" / "policy.json").read_text())
    meta["baseline_belly_push"] = "yes"
    (tmp_path / "push" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="baseline_belly_push must be true or false"):
        load_policy(tmp_path / "push")
    (root / "push_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5, "baseline_belly_push": True}}))
    trained_push = load_policy(export_model(root / "td3.zip", tmp_path / "trained_push", root / "td3_vn.pkl", root / "push_run.json"))
    assert trained_push.meta["baseline_belly_push"] is True


def test_cli_export_of_a_checkpoint_keeps_the_runs_residual_scale(trained, tmp_path):
    """`flipper export` of a checkpoint, by --run --checkpoint or by --model inside a
    run's checkpoints/ folder, takes the run's run.json (a residual policy exported
    without it would run as a plain one)."""
    import shutil

    from flipperctl.tools.cli import main

    _, _, root = trained["td3"]
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copy(root / "td3.zip", run / "checkpoints" / "model_200_steps.zip")
    shutil.copy(root / "td3_vn.pkl", run / "checkpoints" / "vecnormalize_200_steps.pkl")
    (run / "run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.4}}))

    assert main(["export", "--run", str(run), "--checkpoint", "200", "--out", str(tmp_path / "a")]) == 0
    model = run / "checkpoints" / "model_200_steps.zip"
    assert main(["export", "--model", str(model), "--vecnormalize", str(run / "checkpoints" / "vecnormalize_200_steps.pkl"), "--out", str(tmp_path / "b")]) == 0
    for folder in ("a", "b"):
        meta = json.loads((tmp_path / folder / "policy.json").read_text())
        assert meta["residual_scale"] == 0.4 and meta["observation_normalization"] is not None
    with pytest.raises(SystemExit, match=r"checkpoints in .*: \[200\]"):
        main(["export", "--run", str(run), "--checkpoint", "300", "--out", str(tmp_path / "c")])


def test_shipping_takes_only_its_own_suite_results(tmp_path):
    # policies.learning.report writes NAME_SUITE.json for every policy into one folder;
    # td3_4envs_hard.json must not ship with td3 as a suite called "4envs_hard".
    from flipperctl.policies.learning.shipping import suite_results

    for name in ("td3_nominal", "td3_hard", "td3_4envs_hard", "td3_4envs_nominal", "a2c_nominal", "td3_notasuite"):
        (tmp_path / f"{name}.json").write_text("{}")
    found = suite_results(tmp_path, "td3")
    assert sorted(found) == ["hard", "nominal"]
    assert found["hard"].name == "td3_hard.json"
    assert sorted(suite_results(tmp_path, "td3_4envs")) == ["hard", "nominal"]


def test_shipped_readme_names_the_checkpoint_it_was_shipped_at():
    from flipperctl.policies.learning.shipping import readme

    meta = {"algo": "td3", "env": "Flipper-Mixed-v0", "reward": "dense", "seed": 0, "timesteps": 150000, "run_dir": "runs/x",
            "command": ["flipper", "train", "--seed", "0"], "baseline_held_out_success": 0.7}
    fixed = readme("td3_mixed", meta, 150000, {}, which="150000")
    assert "--name td3_mixed --checkpoint 150000\n" in fixed and "given with --checkpoint" in fixed
    best = readme("td3_mixed", meta, 150000, {})
    assert "--name td3_mixed\n" in best and "highest held-out success" in best
    mirrored = readme("td3_mixed", meta, 150000, {}, which="150000", mirror_average=True)
    assert "--checkpoint 150000 --mirror-average\n" in mirrored and "mirror-averaged" in mirrored
    assert "mirror" not in fixed
    assert "The baseline controller reaches 70%" in fixed
    belly = readme("td3_mixed", {**meta, "config": {"baseline_belly_push": True}}, 150000, {})
    assert "The baseline controller with its belly-push rule reaches 70%" in belly
    assert "--stop-at-step" not in best + fixed
    # A run's final model (the one its wall-time limit stopped at 942296 steps) reproduces by
    # stopping there, with no limit of its own to stop sooner.
    final = readme("a2c_mixed", {**meta, "timesteps": 942296}, 942296, {}, final_model=True)
    assert "flipper train --seed 0 --stop-at-step 942296 --max-minutes 0\n" in final and "the run's final model" in final


def test_evaluation_reports_how_far_a_residual_network_pulls(trained, tmp_path):
    """Per episode, the mean |network output| of a residual policy and the share pinned at
    its bound and the share in tanh's flat tails (the figures that show TD3's residuals saturate);
    absent for a plain controller."""
    from flipperctl.policies.learning.evaluation import RESIDUAL_SATURATED, TANH_FLAT, _stats, make_eval_env, markdown_table, resolve_policy, run_episode

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    export_model(root / "td3.zip", tmp_path / "res", root / "td3_vn.pkl", root / "res_run.json")
    env = make_eval_env("flat", [0.0, 0.2])
    try:
        policy = resolve_policy(str(tmp_path / "res"), env)
        rec = run_episode(env, policy, seed=3, max_steps=60)
        obs, _ = env.reset(seed=3)  # the same episode again, by hand (the simulator is deterministic by seed)
        outputs, pres = [], []
        for _ in range(rec["steps"]):
            outputs.append(np.abs(policy.network(obs)))
            pres.append(policy.pre_squash(obs))
            obs, *_ = env.step(policy(obs))
        outs, pres = np.array(outputs), np.array(pres)
        # pre_squash is the TD3 actor's output before its final tanh
        np.testing.assert_allclose(np.abs(np.tanh(pres)), outs, atol=1e-6)
        assert rec["residual_flat_share"] == pytest.approx((1 - np.tanh(pres) ** 2 < TANH_FLAT).mean())
        assert rec["residual_mean_abs"] == pytest.approx(outs.mean())
        assert rec["residual_saturated_share"] == pytest.approx((outs > RESIDUAL_SATURATED).mean())
        assert 0.0 < rec["residual_mean_abs"] <= 1.0
        plain = run_episode(env, resolve_policy("baseline", env), seed=3, max_steps=20)
        assert "residual_mean_abs" not in plain
        assert "mean_residual_abs" not in _stats([{**plain, "entry": "flat"}])
        summary = _stats([rec, rec])
        assert summary["mean_residual_abs"] == pytest.approx(rec["residual_mean_abs"])
        assert summary["residual_flat_share"] == pytest.approx(rec["residual_flat_share"])
        table = markdown_table({"suite": "s", "policy": "p", "summary": {**summary, "by_entry": {"flat": summary}}})
        assert "where tanh's gradient is below" in table
    finally:
        env.close()


def test_ensemble_averages_its_members_networks_as_stable_baselines3_computes_them(trained, tmp_path):
    """An ensemble's action is baseline + scale * mean of its members' networks, each as exported
    (here one plain, one mirror-averaged), matching the SB3 actors to 1e-5; its weights are its
    own copy, so it loads after the members are gone."""
    import shutil

    from stable_baselines3 import TD3
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from flipperctl.policies.runtime.baseline import BaselineController
    from flipperctl.policies.learning.residual import combine
    from flipperctl.sim.env import FlipperEnv
    from flipperctl.tools.cli import main

    model_a, venv_a, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    venv_b = VecNormalize(DummyVecEnv([lambda: FlipperEnv(terrain="flat")]), norm_obs=True, norm_reward=False)
    model_b = TD3("MlpPolicy", venv_b, seed=1, device="cpu", learning_starts=50, batch_size=32, policy_kwargs={"net_arch": [32, 32]})
    model_b.learn(200)
    model_b.save(str(tmp_path / "b.zip"))
    venv_b.save(str(tmp_path / "b_vn.pkl"))
    venv_b.close()
    export_model(root / "td3.zip", tmp_path / "a", root / "td3_vn.pkl", root / "res_run.json")
    export_model(tmp_path / "b.zip", tmp_path / "b", tmp_path / "b_vn.pkl", root / "res_run.json", mirror_average=True)
    assert main(["export", "--ensemble", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ens")]) == 0
    shutil.rmtree(tmp_path / "a")
    shutil.rmtree(tmp_path / "b")
    ens = load_policy(tmp_path / "ens")
    assert len(ens.networks) == 2 and ens.residual_scale == 0.5 and not ens.mirror_average
    assert ens.pre_squash(np.zeros(ens.obs_size, dtype=np.float32)) is None  # one network's diagnostic only
    b, mapping = ens.observation_builder(), ens.action_mapping()
    base = BaselineController(b, mapping)
    rng = np.random.default_rng(3)
    rms = venv_a.obs_rms
    spread = 0.0
    for _ in range(50):
        obs = (rms.mean + np.sqrt(rms.var) * rng.normal(0.0, 1.0, rms.mean.shape)).astype(np.float32)
        net_a, _ = model_a.predict(venv_a.normalize_obs(obs), deterministic=True)
        net_b, _ = model_b.predict(venv_b.normalize_obs(obs), deterministic=True)
        net_bm, _ = model_b.predict(venv_b.normalize_obs(b.mirror(obs)), deterministic=True)
        net_b = 0.5 * (net_b + mapping.mirror(net_bm))
        np.testing.assert_allclose(ens(obs), combine(base(obs), 0.5 * (net_a + net_b), 0.5), atol=1e-5)
        spread = max(spread, float(np.abs(net_a - net_b).max()))
    assert spread > 1e-2  # the members differ, so the mean is not either one of them


def test_ensemble_export_refuses_members_that_do_not_agree(trained, tmp_path):
    from flipperctl.policies.learning.export import export_ensemble
    from flipperctl.tools.cli import main

    model, venv, root = trained["td3"]
    (root / "res_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.5}}))
    (root / "res4_run.json").write_text(json.dumps({"algo": "td3", "config": {"residual_scale": 0.4}}))
    td3 = export_model(root / "td3.zip", tmp_path / "td3", root / "td3_vn.pkl", root / "res_run.json")
    td3_04 = export_model(root / "td3.zip", tmp_path / "td3_04", root / "td3_vn.pkl", root / "res4_run.json")
    a2c = export_model(root / "a2c.zip", tmp_path / "a2c", root / "a2c_vn.pkl", root / "a2c_run.json")
    with pytest.raises(ValueError, match="residual_scale"):
        export_ensemble([td3, td3_04], tmp_path / "e1")
    with pytest.raises(ValueError, match="algo"):
        export_ensemble([td3, a2c], tmp_path / "e2")
    with pytest.raises(ValueError, match="at least two"):
        export_ensemble([td3], tmp_path / "e3")
    ens = export_ensemble([td3, td3], tmp_path / "ens")
    with pytest.raises(ValueError, match="ensemble already"):
        export_ensemble([ens, td3], tmp_path / "e4")
    # A tampered ensemble that names a tensor its weights file lacks is refused with the name.
    meta = json.loads((ens / "policy.json").read_text())
    meta["ensemble"][1]["network"][0]["weight"] = "member9.actor.0.weight"
    (ens / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyLoadError, match="member9.actor.0.weight"):
        load_policy(ens)
    # The CLI reports a refusal as an error (exit 2) and writes nothing.
    assert main(["export", "--ensemble", str(td3), str(a2c), "--out", str(tmp_path / "cli")]) == 2
    assert not (tmp_path / "cli").exists()
    with pytest.raises(SystemExit):
        main(["export", "--ensemble", str(td3), str(td3), "--mirror-average", "--out", str(tmp_path / "cli2")])


def test_ship_ensemble_writes_a_loadable_ensemble_with_each_members_reproduce_command(trained, tmp_path, monkeypatch):
    import flipperctl.policies.learning.ship_ensemble as ship
    model, venv, root = trained["td3"]
    monkeypatch.setattr(ship, "SHIPPED_DIR", tmp_path / "shipped")
    members = []
    for seed in (4, 7):
        run = tmp_path / f"run_s{seed}"
        run.mkdir()
        cmd = ["flipper", "train", "--algo", "td3", "--config", "td3_ensemble", "--seed", str(seed), "--out", str(run)]
        (run / "run.json").write_text(json.dumps({"command": cmd, "algo": "td3", "env": "Flipper-Mixed-v0", "reward": "dense", "seed": seed,
                                                  "timesteps": 300, "wall_seconds": 60, "run_dir": str(run), "baseline_held_out_success": 0.5,
                                                  "config": {"residual_scale": 0.4}}))
        (run / "evaluations.json").write_text(json.dumps([{"timesteps": t, "success_rate": 0.1 * seed, "mean_return": 1.0} for t in (100, 200)]))
        export_model(root / "td3.zip", run / "export_200_mirror", root / "td3_vn.pkl", run / "run.json", mirror_average=True)
        members.append(f"{run}/export_200_mirror@200")
    assert ship.main(["--name", "ens", "--member", members[0], "--member", members[1]]) == 0
    out = tmp_path / "shipped" / "ens"
    policy = load_policy(out)
    assert len(policy.networks) == 2 and policy.mirror_average and policy.residual_scale == 0.4
    assert (out / "learning_curve.png").stat().st_size > 1000
    assert not (out / "config.toml").exists()  # the config is in each member's training.json, its source in policies/configs/
    text = (out / "README.md").read_text()
    for seed in (4, 7):
        training = json.loads((out / "members" / f"seed{seed}_200" / "training.json").read_text())
        assert training["shipped_checkpoint"] == 200 and training["seed"] == seed
        assert " ".join(training["command"]) in text
        assert f"--checkpoint 200 --mirror-average --out {tmp_path}/run_s{seed}/export_200_mirror" in text
    assert f"ship_ensemble --name ens --member {members[0]} --member {members[1]}" in text
    with pytest.raises(SystemExit, match="a member repeats"):
        ship.main(["--name", "ens2", "--member", members[0], "--member", members[0]])
    # Members trained with different configs are refused: an ensemble ships one config's seeds.
    other = tmp_path / "run_s9"
    other.mkdir()
    meta = json.loads((tmp_path / "run_s7" / "run.json").read_text())
    (other / "run.json").write_text(json.dumps(dict(meta, seed=9, run_dir=str(other), config={"residual_scale": 0.4, "n_envs": 1})))
    (other / "evaluations.json").write_text((tmp_path / "run_s7" / "evaluations.json").read_text())
    export_model(root / "td3.zip", other / "export_200_mirror", root / "td3_vn.pkl", other / "run.json", mirror_average=True)
    with pytest.raises(SystemExit, match="different configs"):
        ship.main(["--name", "ens3", "--member", members[0], "--member", f"{other}/export_200_mirror@200"])
    # Checkpoints of one run (a snapshot ensemble): the run is trained once, exported twice.
    run4 = tmp_path / "run_s4"
    export_model(root / "td3.zip", run4 / "export_100_mirror", root / "td3_vn.pkl", run4 / "run.json", mirror_average=True)
    assert ship.main(["--name", "snap", "--member", f"{run4}/export_100_mirror@100", "--member", members[0]]) == 0
    snap = (tmp_path / "shipped" / "snap" / "README.md").read_text()
    assert snap.count("flipper train") == 1 and snap.count("flipper export") == 2
    assert sorted(d.name for d in (tmp_path / "shipped" / "snap" / "members").iterdir()) == ["seed4_100", "seed4_200"]
    with pytest.raises(SystemExit, match="FOLDER@STEPS"):
        ship.main(["--name", "ens2", "--member", members[0].split("@")[0], "--member", members[1]])
    with pytest.raises(SystemExit, match="lives in"):
        ship.main(["--name", "ens", "--member", f"{out}@200", "--member", members[1]])
