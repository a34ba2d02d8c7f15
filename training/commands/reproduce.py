"""``shieldgym reproduce``: every thesis experiment, end to end, with its table and figures.

One YAML file per experiment in ``configs/thesis/``: the env and its
arguments, the nominal law, the shield, the horizon and the thesis's outcome.
Each run records, after the shield's activation time, the peak of the limited
quantity over its bound (``limit_ratio``: at most 1 is safe) and the worst
barrier value. The outcome is "violated" when the peak ratio exceeds
``1 + 1e-6`` (the quantity passed its bound by more than one part in a
million), else "held".

A row agrees when our outcome is the thesis's (and its extra checks pass). A
config may record a ``finding``: a documented case where our simulation does
not reproduce the thesis, with the outcome we observe; such a row is reported
as a finding and does not fail the command. Any other disagreement makes the
command exit non-zero.
"""

from __future__ import annotations

import inspect
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.base import plant_of
from safe_envs.cruise_common import CruiseEnv
from safe_envs.errors import ParameterError
from safe_envs.kernels import compiled_cache_is_warm
from safe_envs.registration import env_spec
from safe_envs.types import Array
from training.builders import experiment_env, make_policy
from training.configs import Experiment, load_experiments, shipped_configs
from training.parallel import Backend, run_jobs
from training.report import experiment_figure, format_table, write_table
from training.rollout import policy_actor, run_episode

__all__ = ["Result", "run_experiment", "reproduce", "result_figure", "table_rows", "CONFIG_DIR"]

CONFIG_DIR = shipped_configs("thesis")
VIOLATION_TOL = 1e-6


# ---------------------------------------------------------------- running
@dataclass
class Result:
    """One run: its traces and outcome."""

    experiment: Experiment
    t: Array
    ratio: Array
    u: Array
    h: Array
    outcome: str
    peak_ratio: float
    worst_margin: float
    checks: dict[str, bool]
    infeasible_steps: int
    labels: dict[str, Any] = field(default_factory=dict)  # the plant's names and units, bounds (figures)
    tracking_rmse: float = math.nan  # root mean square of the env's tracking error after evaluate_after
    intervention_rate: float = math.nan  # fraction of the steps after evaluate_after the shield changed
    mean_correction: float = math.nan  # mean correction norm over those interventions (action units)

    @property
    def agrees(self) -> bool:
        return self.outcome == self.experiment.thesis_outcome and all(self.checks.values())

    @property
    def status(self) -> str:
        if self.agrees:
            return "yes"
        if self.experiment.finding and self.outcome == self.experiment.finding_outcome:
            return "no (documented finding)"
        return "NO"

    @property
    def ok(self) -> bool:
        return self.status != "NO"


def run_experiment(exp: Experiment, quick: bool = False, env: gym.Env | None = None) -> Result:
    """Run one experiment (its quick horizon with ``quick``) and judge the outcome; ``env``: run it on this env
    instead of the experiment's own (:func:`training.builders.experiment_env`), e.g. its plant behind
    another shield or behind two."""
    env = experiment_env(exp) if env is None else env
    base = plant_of(env)
    actor = policy_actor(*make_policy(exp.policy, env))
    horizon = exp.quick_horizon if (quick and exp.quick_horizon) else exp.horizon
    steps = int(round(horizon / base.dt))
    ep = run_episode(env, actor, max_steps=steps, seed=0)
    t, ratio, h = ep.t, ep.limit_ratio, ep.h
    after = t >= exp.evaluate_after - 1e-12
    peak = float(np.max(ratio[after])) if after.any() else math.nan
    worst = float(np.min(h[after])) if after.any() else math.nan
    outcome = "violated" if (peak > 1 + VIOLATION_TOL or ep.steps < steps) else "held"
    checks: dict[str, bool] = {}
    if "comfort" in exp.checks:
        checks["comfort"] = bool(np.max(np.abs(actor.accelerations)) <= 2.0 + 1e-9)
    if "tracks_cruise" in exp.checks:
        if not isinstance(base, CruiseEnv):
            raise ParameterError(f"{exp.name}: the check 'tracks_cruise' needs a cruise plant, not {exp.env_id}")
        checks["tracks_cruise"] = bool(np.max(ep.state[:, 0]) >= 0.95 * base.scenario.cruise_speed)
    err = ep.tracking_error[after]
    corr = ep.correction[after] if exp.shield else np.zeros(0)
    touched = corr[corr > 0.0]
    labels = {
        "limit": base.limit_label,
        "actions": list(base.action_labels or base.model.input_names),
        "barriers": [b.name for b in base.barriers],
        "barrier_unit": base.barrier_unit,
        "low": base.action_space.low.tolist(),
        "high": base.action_space.high.tolist(),
    }
    return Result(
        exp, t, ratio, ep.action, h, outcome, peak, worst, checks, int(np.sum(ep.infeasible)), labels,
        tracking_rmse=float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
        intervention_rate=float(touched.size / corr.size) if corr.size else math.nan,
        mean_correction=float(touched.mean()) if touched.size else 0.0,
    )  # fmt: skip


# ---------------------------------------------------------------- reporting
TABLE_HEADER = ("experiment", "dynamics", "thesis", "ours", "peak / bound", "worst h", "infeasible steps", "agrees")


def table_rows(results: Sequence[Result]) -> list[list[str]]:
    rows = []
    for r in results:
        e = r.experiment
        dyn = "real" if e.env_kwargs.get("dynamics") == "perturbed" else "nominal"
        extra = "".join(f", {k} {'ok' if v else 'FAILED'}" for k, v in r.checks.items())
        rows.append(
            [
                e.name,
                dyn,
                e.thesis_outcome,
                r.outcome + extra,
                f"{r.peak_ratio:.4f}",
                f"{r.worst_margin:.3g}",
                str(r.infeasible_steps),
                r.status,
            ]
        )
    return rows


def write_tables(results: Sequence[Result], out: Path) -> tuple[Path, Path]:
    """``reproduce.md`` (the table, then the documented findings) and ``reproduce.csv`` in ``out``."""
    notes = [f"**{r.experiment.name}**: {r.experiment.finding.strip()}" for r in results if r.experiment.finding]
    return write_table(TABLE_HEADER, table_rows(results), out, "reproduce", notes)


def plot_result(r: Result, path: Path) -> None:
    """Save :func:`result_figure` of ``r`` at ``path``."""
    result_figure(r).savefig(path)


def result_figure(r: Result) -> Any:
    """The thesis-style figure of a run (:func:`training.report.experiment_figure`)."""
    return experiment_figure(r)


def _plant_steps(exp: Experiment, quick: bool) -> float:
    """The integration steps an experiment takes (horizon / dt x substeps): the workers start with the
    longest, so that none is left alone at the end."""
    entry = env_spec(exp.env_id).entry_point
    creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    params = inspect.signature(creator).parameters if creator is not None else {}

    def arg(name: str, fallback: float) -> float:
        default = params[name].default if name in params else fallback
        return float(exp.env_kwargs.get(name, default))

    horizon = exp.quick_horizon if (quick and exp.quick_horizon) else exp.horizon
    return horizon / arg("dt", 1.0) * arg("substeps", 1.0)


def _run_and_plot(exp: Experiment, quick: bool, out: Path) -> Result:
    """One experiment and its figure (a worker's job)."""
    r = run_experiment(exp, quick=quick)
    plot_result(r, out / f"{exp.name}.png")
    return r


def reproduce(
    only: Sequence[str] | None = None,
    out: Path = Path("results/reproduce"),
    quick: bool = False,
    progress: bool = True,
    config_dir: Path = CONFIG_DIR,
    workers: int | None = None,
) -> int:
    """Run the experiments, print and write the table and figures; 0 when every row agrees (or is a finding).

    ``workers`` processes run the experiments side by side (default: one per core); each experiment is the
    same computation wherever it runs, and the table keeps the configs' order.
    """
    exps = load_experiments(config_dir, only=only)
    out.mkdir(parents=True, exist_ok=True)
    if progress and not compiled_cache_is_warm():
        print("first run: compiling the plants' and shields' loops in the workers (Numba; cached afterwards)")
    backend = Backend(min(len(exps), workers or os.cpu_count() or 1))
    longest_first = sorted(range(len(exps)), key=lambda i: -_plant_steps(exps[i], quick))
    jobs = [(exp, quick, out) for exp in exps]
    results = run_jobs(_run_and_plot, jobs, backend, desc="experiments", progress=progress, order=longest_first)
    done = list(results)
    md, csv_path = write_tables(done, out)
    print(format_table(TABLE_HEADER, table_rows(done)))
    print(f"\ntable: {md}, {csv_path}; figures: {out}/<experiment>.png")
    failed = [r.experiment.name for r in done if not r.ok]
    if failed:
        print(f"disagreeing with the thesis: {failed}")
        return 1
    return 0
