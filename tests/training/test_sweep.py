"""``shieldgym sweep``: a small sweep on a local Ray, its table, its run folders, a failed trial reported."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from training.cli import main
from training.commands.sweep import _trials
from training.configs import SweepConfig, load_train_config, resolve_config, shipped_configs
from training.rollout import evaluate_baseline_episodes
from training.sweep_tables import Trial, _nominal_of, _nominal_rows, trial_config, trial_table

ray = pytest.importorskip("ray")  # a dev dependency ("shieldgym[ray]")


def _small(name: str, folder: Path, **changes: object) -> str:
    """A shipped training config with a smoke budget (2 envs, short rollouts), written to ``folder``."""
    cfg = yaml.safe_load(resolve_config(name, "train").read_text())
    cfg.update({"n_envs": 2, "eval_freq": 0, "hyperparams": {"n_steps": 64, "batch_size": 64}}, **changes)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path.name


@pytest.mark.slow
def test_a_sweep_on_a_local_ray_writes_the_table_the_runs_and_reports_a_failed_trial(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    configs = [
        _small("rwp_ppo_ecbf", tmp_path),
        _small("rwp_ppo_noshield", tmp_path),
        _small("rwp_ppo_lagrangian", tmp_path, hyperparams={"n_stepz": 64}),  # PPO refuses it, in the trial
    ]
    td3 = {"learning_starts": 64, "batch_size": 32, "noise_type": "normal", "noise_std": 0.2}
    configs.append({"config": configs[1], "name": "rwp_td3_noshield", "algo": "td3", "hyperparams": td3})
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"configs": configs, "seeds": [0], "n_timesteps": 128}))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out)]) == 1  # (one trial failed)
    printed = capsys.readouterr().out
    assert "3 of 4 trials finished" in printed and not ray.is_initialized()
    table = (out / "ReactionWheelPendulum-v0.md").read_text()
    cells = [line.split("|") for line in table.splitlines()[2:]]
    assert {c[2].strip() for c in cells} == {"nominal", "perturbed"}  # every row under both dynamics
    rows = {c[1].strip(): line for c, line in zip(cells, table.splitlines()[2:]) if c[2].strip() == "nominal"}
    perturbed = {c[1].strip(): line for c, line in zip(cells, table.splitlines()[2:]) if c[2].strip() == "perturbed"}
    assert set(perturbed) == set(rows)
    assert set(rows) == {
        "rwp_ppo_ecbf",
        "rwp_ppo_noshield",
        "rwp_ppo_lagrangian",
        "rwp_td3_noshield",
        "nominal law",
        "nominal law + ecbf shield",
    }
    trials = {t["config"]: t for t in json.loads((out / "trials.json").read_text())}
    for name in ("rwp_ppo_ecbf", "rwp_ppo_noshield"):
        summary = json.loads((out / "runs" / name / "seed0" / "summary.json").read_text())
        violations = summary["training"]["violations"]
        assert trials[name]["training"]["violations"] == violations
        assert f"| {violations}; [{violations}]" in rows[name]
        assert f"{summary['evaluation']['return_mean']:.4g} [" in rows[name]
        assert f"{summary['evaluation_perturbed']['return_mean']:.4g} [" in perturbed[name]
    # a sweep entry that replaces keys of a config: TD3 with rl-zoo3's exploration noise
    run = yaml.safe_load((out / "runs" / "rwp_td3_noshield" / "seed0" / "config.yaml").read_text())
    assert run["algo"] == "td3" and run["hyperparams"] == td3 and run["n_timesteps"] == 128
    assert trials["rwp_td3_noshield"]["error"] is None and trials["rwp_td3_noshield"]["timesteps"] >= 128
    assert trials["rwp_ppo_ecbf"]["training"]["violations"] == 0  # behind the shield from the first step
    assert trials["rwp_ppo_noshield"]["training"]["violations"] > 0
    assert trials["rwp_ppo_lagrangian"]["error"] and "seed 0: " in rows["rwp_ppo_lagrangian"]
    assert (out / "ReactionWheelPendulum-v0_curves.png").stat().st_size > 0
    # the nominal law alone and behind the ECBF, on the same evaluation episodes as the trials
    cfg = load_train_config(tmp_path / configs[0])
    for label, shielded in (("nominal law", False), ("nominal law + ecbf shield", True)):
        r = evaluate_baseline_episodes(cfg, shielded)
        assert rows[label].split("|")[5].strip() == f"{r['return_mean']:.4g}"
        r = evaluate_baseline_episodes(cfg, shielded, dynamics="perturbed")
        assert perturbed[label].split("|")[5].strip() == f"{r['return_mean']:.4g}"
    assert rows["nominal law + ecbf shield"].split("|")[7].strip() == "0"  # the shield holds the law
    # the tables again from the run folders, without training: the same table
    assert main(["sweep", str(spec), "--out", str(out), "--tables-only"]) == 1
    assert (out / "ReactionWheelPendulum-v0.md").read_text() == table
    # the sweep again: the finished trials with the same config are read, not run again
    done = out / "runs" / "rwp_ppo_ecbf" / "seed0" / "summary.json"
    stamp = done.stat().st_mtime_ns
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"configs": configs[:2], "seeds": [0], "n_timesteps": 128}))
    assert main(["sweep", str(good), "--out", str(out)]) == 0
    assert done.stat().st_mtime_ns == stamp
    assert "2 of 2 trials finished" in capsys.readouterr().out
    # another budget is another trial: run again
    assert main(["sweep", str(good), "--out", str(out), "--timesteps", "64"]) == 0
    assert done.stat().st_mtime_ns != stamp
    assert json.loads(done.read_text())["budget"] == 64


def _trial(returns: list[float], rmse: list[float]) -> list[Trial]:
    path = resolve_config("rwp_ppo_ecbf", "train")
    evaluation = {"failure_rate": 0.0, "intervention_rate": 0.1}
    return [
        Trial(
            "rwp_ppo_ecbf",
            path,
            seed,
            "env",
            {
                "training": {"violations": 0},
                "evaluation": {**evaluation, "return_mean": r, "tracking_rmse": e},
                "evaluation_perturbed": {**evaluation, "return_mean": r, "tracking_rmse": e},
            },
        )
        for seed, (r, e) in enumerate(zip(returns, rmse, strict=True))
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("returns", "rmse", "verdict"),
    [
        ([-10.0, -11.0, -12.0, -10.5], [0.01, 0.012, 0.011, 0.01], "return better, tracking better"),
        ([-30.0, -31.0, -32.0, -30.5], [0.05, 0.052, 0.051, 0.05], "return worse, tracking worse"),
        ([-10.0, -30.0, -25.0, -12.0], [0.01, 0.05, 0.03, 0.011], "return within, tracking within"),
    ],
)
def test_the_table_says_whether_the_learned_interval_beats_the_nominal_law_behind_the_same_shield(
    returns: list[float], rmse: list[float], verdict: str
) -> None:
    nominal = {"return_mean": -20.0, "tracking_rmse": 0.02, "failure_rate": 0.0, "intervention_rate": 0.05}
    other = {**nominal, "return_mean": -100.0, "tracking_rmse": 1.0}  # the law alone: not the comparison
    far = {**nominal, "return_mean": 100.0}  # under the other dynamics: another law's value
    laws = {"nominal law": {"nominal": other}, "nominal law + ecbf shield": {"nominal": nominal, "perturbed": far}}
    rows = trial_table(_trial(returns, rmse), laws)
    assert rows[0][:2] == ["rwp_ppo_ecbf", "nominal"] and rows[0][8] == verdict
    assert rows[1][:2] == ["rwp_ppo_ecbf", "perturbed"]  # against the law under the same (perturbed) dynamics
    assert rows[1][8].startswith("return worse")
    assert [r[:2] for r in rows[2:]] == [
        ["nominal law", "nominal"],
        ["nominal law + ecbf shield", "nominal"],
        ["nominal law + ecbf shield", "perturbed"],
    ]
    assert rows[3][4] == "-20"


def test_two_configs_with_the_same_shield_type_get_their_own_nominal_rows() -> None:
    """The nominal law behind a shield depends on the shield's parameters: two configs of one plant with the
    same shield type and other parameters get two rows, the second named after its config, and each learned
    row is compared with the law behind its own shield."""
    path = resolve_config("rwp_ppo_backup", "train")
    wide = {"shield": {"type": "backup", "horizon": 0.5}}
    summary = {"training": {"violations": 0}, "evaluation": {"failure_rate": 0.0, "intervention_rate": 0.1}}
    trials = [
        Trial("rwp_ppo_backup", path, 0, "env", {**summary}),
        Trial("rwp_ppo_backup_short", path, 0, "env", {**summary}, changes=wide),
        Trial("rwp_ppo_backup_again", path, 0, "env", {**summary}),  # the first one's shield: its row
    ]
    rows = _nominal_rows(trials)
    labels = [label for label, _, _ in rows.values()]
    assert labels == [
        "nominal law",
        "nominal law + backup shield",
        "nominal law + backup shield (rwp_ppo_backup_short)",
    ]
    assert [_nominal_of(rows, trial_config(t, None)) for t in trials] == [labels[1], labels[2], labels[1]]
    assert next(cfg for label, cfg, on in rows.values() if label == labels[2]).shield == wide["shield"]


@pytest.mark.parametrize("path", sorted(shipped_configs("sweep").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_sweep_config_gives_valid_trials_with_one_name_per_method(path: Path) -> None:
    """A shipped sweep's entries resolve to training configs that validate with the sweep's budget and each
    seed (before any Ray starts), and no two methods share a name (their run folders would collide)."""
    spec = SweepConfig.load(path)
    trials = _trials(spec, path.parent)
    assert len(trials) == len(spec.configs) * len(spec.seeds)
    methods = [t.config for t in trials[:: len(spec.seeds)]]
    assert len(set(methods)) == len(methods), methods
    for t in trials:
        cfg = trial_config(t, spec.n_timesteps)
        assert cfg.seed == t.seed and cfg.env_id == t.env_id
        assert cfg.n_timesteps == (spec.n_timesteps or load_train_config(t.path).n_timesteps)
        for key, value in t.changes.items():  # what the entry replaces is what the trial runs
            assert getattr(cfg, key) == value, key


@pytest.mark.parametrize("path", sorted(shipped_configs("sweep").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_sweep_reference_builds_its_law(path: Path) -> None:
    """A reference row's law builds for its config's plant (a bad key or value fails here, not after the
    sweep's trials)."""
    import gymnasium as gym

    from training.builders import make_policy
    from training.commands.sweep import _references

    for label, cfg in _references(SweepConfig.load(path), path.parent):
        policy, _ = make_policy(cfg.baseline["policy"], gym.make(cfg.env_id, **cfg.env_kwargs))
        assert label and hasattr(policy, "predict")


def test_lqr_design_gives_the_thesis_gain_on_the_nominal_model_and_another_on_the_plant() -> None:
    """(6.38) -> (6.39) on the nominal Furuta model; the same weights on the perturbed plant's model (arm mass
    +65.14 %) give another gain."""
    import gymnasium as gym
    import numpy as np

    from training.builders import make_policy

    spec = {"type": "lqr_design", "Q": [32.8281, 131.3123, 1.3131, 8.2070], "R": [1000.0], "reference_states": [0, 1]}
    env = gym.make("safe_envs/FurutaPendulum-v0", dynamics="perturbed")
    nominal, _ = make_policy(spec, env)
    np.testing.assert_allclose(nominal.K[0], [-0.1812, -8.8716, -0.2146, -0.9226], atol=6e-5)
    plant, _ = make_policy({**spec, "model": "plant"}, env)
    assert np.max(np.abs(plant.K - nominal.K)) > 0.1
    with pytest.raises(Exception, match="model must be 'nominal' or 'plant'"):
        make_policy({**spec, "model": True}, env)
