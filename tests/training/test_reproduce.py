"""Every thesis experiment keeps its outcome (quick horizons): a regression in a plant, law or shield fails here."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from safe_envs import ParameterError
from training.commands.reproduce import VIOLATION_TOL, reproduce, run_experiment
from training.configs import Experiment, load_experiments

EXPERIMENTS = {e.name: e for e in load_experiments()}


def test_every_thesis_row_has_a_config() -> None:
    expected = {
        "rwp-lqr",
        "rwp-lqr-cbf",
        "rwp-lqr-cbf-realistic",
        "rwp-lqr-ecbf",
        "rwp-dlqr",
        "rwp-dlqr-dcbf",
        "furuta-lqr-nominal",
        "furuta-lqr-real",
        "furuta-ecbf-nominal",
        "furuta-ecbf-real",
        "furuta-smcbf-nominal",
        "furuta-smcbf-real",
        "maglev-smc",
        "maglev-ecbf-nominal",
        "maglev-ecbf-real",
        "maglev-recbf-real",
        "maglev-smcbf-real",
        "acc2-upper",
        "acc2-upper-lower",
        *(f"acc1-{k}-sim{i}" for k in ("clf-cbf", "pi-dcbf") for i in (1, 2, 3)),
    }
    assert set(EXPERIMENTS) == expected


#: the experiments whose check takes over a minute (run by `make test-slow`)
SLOW_EXPERIMENTS = ("maglev-smcbf-real",)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_EXPERIMENTS else n for n in sorted(EXPERIMENTS)]
)
def test_experiment_outcome(name: str) -> None:
    exp = EXPERIMENTS[name]
    r = run_experiment(exp, quick=True)
    assert r.outcome == exp.expected_outcome, (r.peak_ratio, r.worst_margin)
    if exp.finding is None:
        assert r.agrees, r.checks
    # the outcome is judged on the peak of the limited quantity after activation, or an episode that ended
    # before its (quick) horizon
    # (checked on the env's own barrier values, not on the ratio the outcome was judged by)
    horizon = exp.quick_horizon or exp.horizon
    ended_early = r.t.size < int(round(horizon / (r.t[1] - r.t[0]))) if r.t.size > 1 else True
    h = r.h[r.t >= exp.evaluate_after - 1e-12]
    if r.outcome == "violated" and not ended_early:
        assert np.min(h) < 0.0, "a violation the barriers do not show"
    if r.outcome == "held":
        assert not ended_early and np.min(h) >= -10 * VIOLATION_TOL * np.max(np.abs(h)), np.min(h)


@pytest.mark.slow
def test_reproduce_writes_table_and_figures(tmp_path: Path) -> None:
    code = reproduce(only=["rwp-lqr", "rwp-lqr-cbf"], out=tmp_path, quick=True, progress=False)
    assert code == 0
    assert (tmp_path / "reproduce.md").read_text().count("| rwp-lqr") == 2
    assert (tmp_path / "reproduce.csv").exists()
    assert (tmp_path / "rwp-lqr.png").stat().st_size > 1000


@pytest.mark.slow
def test_reproduce_in_worker_processes_gives_the_same_table(tmp_path: Path) -> None:
    names = ["rwp-lqr", "rwp-lqr-cbf", "furuta-lqr-nominal"]
    assert reproduce(only=names, out=tmp_path / "one", quick=True, progress=False, workers=1) == 0
    assert reproduce(only=names, out=tmp_path / "two", quick=True, progress=False, workers=2) == 0
    one, two = ((tmp_path / d / "reproduce.md").read_text() for d in ("one", "two"))
    assert one == two and one.index("furuta-lqr-nominal") < one.index("| rwp-lqr ")  # the configs' order


def test_config_errors_name_the_bad_key() -> None:
    base = {
        "name": "x",
        "title": "t",
        "section": "s",
        "env": {"id": "safe_envs/FurutaPendulum-v0"},
        "policy": {"type": "lqr", "K": [0, 0, 0, 0]},
        "horizon": 1.0,
        "thesis_outcome": "held",
    }
    Experiment.from_dict(base)
    with pytest.raises(ParameterError, match=r"unknown keys \['horizn'\]"):
        Experiment.from_dict({**base, "horizn": 2})
    with pytest.raises(ParameterError, match="thesis_outcome must be one of"):
        Experiment.from_dict({**base, "thesis_outcome": "ok"})
    with pytest.raises(ParameterError, match="unknown experiment"):
        load_experiments(only=["no-such-row"])


@pytest.mark.parametrize("name", ["rwp-lqr-cbf", "maglev-ecbf-nominal", "acc2-upper-lower"])
def test_every_panel_names_its_quantity_with_units_and_draws_the_bounds(name: str) -> None:
    """The figures made the reader guess: an unnamed "limited quantity / bound", no units, no input bounds,
    no legend for the maglev's three inputs and barriers, an unlabelled activation line."""
    from training.commands.reproduce import result_figure

    exp = load_experiments(only=[name])[0]
    r = run_experiment(exp, quick=True)
    fig = result_figure(r)
    axes = fig.axes
    assert len(axes) == 3
    for ax in axes:
        label = ax.get_ylabel()
        assert label.endswith(")") and "(" in label, label  # a name and its unit
        assert ax.get_legend() is not None
    env = gym.make(exp.env_id).unwrapped
    assert env.limit_label in axes[0].get_ylabel()
    lines = {line.get_label() for line in axes[1].get_lines()}
    assert set(env.action_labels) <= lines and "action bounds" in lines
    levels = {float(line.get_ydata()[0]) for line in axes[1].get_lines() if line.get_linestyle() == "--"}
    # (a bound far outside the signal, the maglev's 10 000 V^2, is named in the legend instead of drawn)
    named = " ".join(t.get_text() for t in axes[1].get_legend().get_texts() if "off the scale" in t.get_text())
    for bound in set(env.action_space.low.tolist()) | set(env.action_space.high.tolist()):
        assert bound in levels or f"{bound:g}" in named, bound
    assert {b.name for b in env.barriers} <= {line.get_label() for line in axes[2].get_lines()}
    if exp.evaluate_after > 0:
        assert any("shield on" in line.get_label() for line in axes[0].get_lines())


@pytest.mark.slow
def test_a_thesis_shield_in_front_of_the_backup_shield_runs_as_the_thesis_shield() -> None:
    """``run_experiment(exp, env=...)`` runs the experiment on another env: here the Furuta SMCBF experiment with
    the SMCBF in front of the backup-set shield (the backup shield acts last, so its guarantee holds). Under
    the nominal law the backup shield never acts: the run is the thesis shield's, step for step."""
    import dataclasses

    import numpy as np

    from training.builders import experiment_env, make_shield

    exp = EXPERIMENTS["furuta-smcbf-nominal"]
    behind = experiment_env(dataclasses.replace(exp, shield={"type": "backup"}))
    both = run_experiment(exp, quick=True, env=make_shield(exp.shield, behind))
    alone = run_experiment(exp, quick=True)
    assert behind.total_interventions == 0 and behind.total_infeasible == 0
    assert both.outcome == alone.outcome == "held"
    np.testing.assert_array_equal(both.u, alone.u)
    np.testing.assert_array_equal(both.h, alone.h)
    assert both.tracking_rmse == alone.tracking_rmse


@pytest.mark.slow
def test_the_backup_shield_with_a_margin_in_place_of_the_smcbf_tracks_within_ten_percent() -> None:
    """In place of the Furuta's robust thesis shield (SMCBF, which keeps its peak at 0.86 of the bound), the
    backup-set shield with a margin that keeps ``|theta_1| <= 0.95 theta_1,max`` holds that peak and tracks
    within 10 % of the SMCBF's row; without the margin it acts only at the bound and tracks as the LQR does
    (about 1.1x: the issue's 10 % is not met by the shield alone, docs/shields.md)."""
    import dataclasses

    exp = EXPERIMENTS["furuta-smcbf-nominal"]
    theta_max = gym.make(exp.env_id).unwrapped.nominal_params.theta1_max
    spare = {"type": "backup", "margin": theta_max**2 * (1.0 - 0.95**2)}  # h = theta_max^2 - theta_1^2 (rad^2)
    thesis = run_experiment(exp, quick=True)
    ours = run_experiment(dataclasses.replace(exp, shield=spare), quick=True)
    assert ours.outcome == "held" and ours.peak_ratio <= 0.95 + 1e-9
    assert ours.tracking_rmse <= 1.10 * thesis.tracking_rmse
