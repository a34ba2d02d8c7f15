"""The tables and figures of a sweep (:mod:`training.commands.sweep` runs its trials): per plant, each method's
training violations and evaluation metrics as interquartile means over the seeds with their 95 % intervals
(:mod:`training.stats`), beside the configs' nominal law alone and behind each shield, and the learning
curves."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from training.configs import TrainConfig, load_train_config
from training.learning import EVALUATIONS
from training.report import learning_curves_figure, monitor_curves
from training.rollout import evaluate_baseline_episodes
from training.stats import Interval, iqm_interval

__all__ = ["Trial", "trial_config", "trial_table", "nominal_summaries", "plant_tables", "SWEEP_HEADER", "Nominal"]

SWEEP_HEADER = (
    "method",
    "dynamics",
    "seeds",
    "training violations (sum; per seed)",
    "evaluation return, IQM [95 % CI]",
    "tracking RMSE",
    "failure rate",
    "intervention rate",
    "against the nominal law (same shield)",
    "failed trials",
)

METRICS = ("return_mean", "tracking_rmse", "failure_rate", "intervention_rate")

#: the label of the nominal law's rows: alone, or behind a shield (its ``type``)
NOMINAL = "nominal law"


@dataclass
class Trial:
    """One (config, seed) of a sweep and what came of it."""

    config: str  # the method's name (the config file's stem, or the name the sweep gives it)
    path: Path
    seed: int
    env_id: str
    summary: dict[str, Any] = field(default_factory=dict)
    error: str | None = None
    changes: dict[str, Any] = field(default_factory=dict)  # the config's keys the sweep replaces

    @property
    def run_dir(self) -> Path:
        return Path("runs") / self.config / f"seed{self.seed}"


def trial_config(trial: Trial, timesteps: int | None) -> TrainConfig:
    """The training config of a trial: its config with the trial's seed (and the sweep's budget)."""
    cfg = load_train_config(trial.path)
    if trial.changes:
        cfg = TrainConfig.from_dict({**cfg.to_dict(), **trial.changes}, source=f"{trial.path.name} as {trial.config}")
    changes: dict[str, Any] = {"seed": trial.seed}
    if timesteps is not None:
        changes["n_timesteps"] = timesteps
    return cfg.replace(str(trial.path), **changes)


def _nominal_label(shield: dict[str, Any] | None) -> str:
    return f"{NOMINAL} + {shield['type']} shield" if shield else NOMINAL


def _nominal_key(cfg: TrainConfig, shielded: bool) -> str:
    """What the nominal law's evaluation depends on, as text: the plant, its episodes, the law and the
    shield (none unless ``shielded``)."""
    parts = [cfg.env_id, cfg.env_kwargs, cfg.max_episode_seconds, cfg.baseline, cfg.shield if shielded else None]
    return json.dumps(parts, sort_keys=True, default=str)


def _nominal_rows(trials: Sequence[Trial]) -> dict[str, tuple[str, TrainConfig, bool]]:
    """For each config of a plant's trials and each of its nominal-law evaluations (alone, behind its
    shield), keyed by :func:`_nominal_key`: the row's label and what to evaluate. Two evaluations that share
    a label (the same shield type with other parameters, another law) are told apart by their first
    config's name."""
    rows: dict[str, tuple[str, TrainConfig, bool]] = {}
    for config in dict.fromkeys(t.config for t in trials):
        cfg = trial_config(next(t for t in trials if t.config == config), None)
        if not cfg.baseline:
            continue
        for shielded in (False, True) if cfg.shield else (False,):
            key = _nominal_key(cfg, shielded)
            if key not in rows:
                label = _nominal_label(cfg.shield if shielded else None)
                taken = {r[0] for r in rows.values()}
                rows[key] = (label if label not in taken else f"{label} ({config})", cfg, shielded)
    return rows


#: a nominal law's evaluations by row label, then by dynamics ("nominal", "perturbed")
Nominal = dict[str, dict[str, dict[str, float]]]


def nominal_summaries(trials: Sequence[Trial], references: Sequence[tuple[str, TrainConfig]] = ()) -> Nominal:
    """The evaluation of the nominal law (``baseline``) of a plant's configs, alone and behind each of their
    shields, and of the ``references`` (a label and a config whose ``baseline`` is the reference law, behind
    its shield), on the episodes of a trial's evaluation under each dynamics of :data:`EVALUATIONS`, by row
    label (``nominal law``, ``nominal law + backup shield``, ...; see :func:`_nominal_rows`). Configs without a
    ``baseline`` add nothing."""
    rows = list(_nominal_rows(trials).values()) + [(label, cfg, True) for label, cfg in references]
    return {
        label: {dyn: evaluate_baseline_episodes(cfg, shielded, dynamics=dyn) for _, dyn in EVALUATIONS}
        for label, cfg, shielded in rows
    }


def _nominal_of(rows: dict[str, tuple[str, TrainConfig, bool]], cfg: TrainConfig) -> str | None:
    """The label, among :func:`_nominal_rows` ``rows``, of the nominal law behind the same shield as ``cfg``'s
    (None: no baseline)."""
    row = rows.get(_nominal_key(cfg, True)) if cfg.baseline else None
    return None if row is None else row[0]


def _against(learned: list[Interval], nominal: dict[str, float] | None) -> str:
    """Whether the learned return's interval lies above the nominal law's value (better) or below (worse),
    and the tracking RMSE's below (better) or above (worse); else "within"."""
    if nominal is None or math.isnan(learned[0].point):
        return "n/a"
    words = []
    for name, interval, value, higher_is_better in (
        ("return", learned[0], nominal["return_mean"], True),
        ("tracking", learned[1], nominal["tracking_rmse"], False),
    ):
        if interval.low > value:
            verdict = "better" if higher_is_better else "worse"
        elif interval.high < value:
            verdict = "worse" if higher_is_better else "better"
        else:
            verdict = "within"
        words.append(f"{name} {verdict}")
    return ", ".join(words)


def trial_table(trials: Sequence[Trial], nominal: Nominal | None = None) -> list[list[str]]:
    """Per method (config) of a plant's trials one row per dynamics of :data:`EVALUATIONS`, then one per
    nominal-law evaluation of ``nominal`` (:func:`nominal_summaries`) and dynamics; see :data:`SWEEP_HEADER`."""
    nominal = nominal or {}
    labels = _nominal_rows(trials)  # (once: it reads every config)
    rows = []
    for config in dict.fromkeys(t.config for t in trials):
        mine = [t for t in trials if t.config == config]
        done = [t for t in mine if t.error is None and "training" in t.summary]
        violations = [int(t.summary["training"]["violations"]) for t in done]
        failed = [f"seed {t.seed}: {(t.error or 'no summary').splitlines()[-1]}" for t in mine if t not in done]
        label = _nominal_of(labels, trial_config(mine[0], None))
        for key, dynamics in EVALUATIONS:
            evals = [t.summary.get(key) for t in done]
            evals = [e for e in evals if isinstance(e, dict)]
            cells = [iqm_interval([e[m] for e in evals]) for m in METRICS]
            law = nominal.get(label, {}).get(dynamics) if label is not None else None
            rows.append(
                [
                    config,
                    dynamics,
                    str(len(evals)),
                    f"{sum(violations)}; {violations}" if done else "n/a",
                    *map(str, cells),
                    _against(cells, law),
                    "; ".join(failed) or "0",
                ]
            )
    for label, by_dynamics in nominal.items():
        for dynamics, r in by_dynamics.items():
            rows.append([label, dynamics, "-", "-", *(f"{r[m]:.4g}" for m in METRICS), "-", "0"])
    return rows


def plant_tables(
    trials: Sequence[Trial], out: Path, references: Sequence[tuple[str, TrainConfig]] = ()
) -> dict[str, list[list[str]]]:
    """The table of each plant (by env id, named by its last part), and its learning curves' figure."""
    tables = {}
    for env_id in dict.fromkeys(t.env_id for t in trials):
        plant = env_id.split("/")[-1].split(":")[-1]
        mine = [t for t in trials if t.env_id == env_id]
        refs = [(label, cfg) for label, cfg in references if cfg.env_id == env_id]
        tables[plant] = trial_table(mine, nominal_summaries(mine, refs))
        plant_curves(mine, out, out / f"{plant}_curves.png")
    return tables


def plant_curves(trials: Sequence[Trial], root: Path, path: Path) -> None:
    """Episode return and cumulative violating plant steps against agent steps, per method: the median over
    the seeds with the 25-75 % band (:func:`training.report.learning_curves_figure`)."""
    series = {
        config: [monitor_curves(root / t.run_dir) for t in trials if t.config == config and t.error is None]
        for config in dict.fromkeys(t.config for t in trials)
    }
    env = trials[0].env_id.split("/")[-1] if trials else ""
    title = f"{env}: learning curves (each method on its config's training dynamics), median over seeds, 25-75 % band"
    learning_curves_figure(series, title).savefig(path)
