"""``shieldgym sweep SPEC``: training configs times seeds, each pair a trial on Ray Tune, and the tables a
reviewer asks for.

A sweep config (``configs/sweep/*.yaml``) lists training configs (shipped names or paths) and seeds
(default five). Each trial is ``shieldgym train CONFIG --seed S``, run by Ray Tune (one CPU each; a local
Ray by default, an existing cluster with ``address``) and written to the usual run folder
``OUT/runs/<config>/seed<S>/``. The sweep then writes, per plant, ``OUT/<plant>.md`` and ``.csv``: for each
config (method) and each dynamics of its evaluation (nominal and perturbed, :data:`training.learning.EVALUATIONS`),
the training violations (sum and per seed: every plant step from the first), and the
evaluation return, tracking RMSE, failure rate and intervention rate, each as the interquartile mean over
the seeds with its stratified-bootstrap 95 % interval (:mod:`training.stats`); beside them, the configs'
nominal law (``baseline``) alone and behind each shield of the table, on the same evaluation episodes under
the same dynamics (deterministic: one value), the sweep's reference laws (``references``: a law redesigned
with the true model, say) behind their config's shield, and for each method whether its interval lies above
or below the nominal law with the same shield (without a shield: the law alone) under the same dynamics, on
return and on tracking; and
``OUT/<plant>_curves.png``, the learning curves (episode return and cumulative violations against agent
steps: the median over the seeds and the 25-75 % band). A trial that failed is reported with its error, not
dropped. A trial whose run folder in ``OUT`` is finished, with the same config, is not run again (a
stopped sweep continues where it was); ``tables_only`` rewrites the tables and figures from the run folders
already in ``OUT``, without training.
"""

from __future__ import annotations

import json
import math
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from safe_envs.errors import ParameterError
from training.configs import SweepConfig, TrainConfig, load_train_config, resolve_config, sweep_entry
from training.learning import EVALUATIONS, train
from training.parallel import ray_session, set_threads
from training.report import learning_curves_figure, monitor_curves, write_table
from training.rollout import evaluate_baseline_episodes
from training.stats import Interval, iqm_interval

__all__ = ["Trial", "Sweep", "sweep", "trial_table", "nominal_summaries", "SWEEP_HEADER"]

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


@dataclass
class Sweep:
    """The trials of a sweep and its tables (per plant, the rows of :data:`SWEEP_HEADER`)."""

    trials: list[Trial]
    tables: dict[str, list[list[str]]]


def sweep(
    spec_path: Path,
    out: Path,
    address: str | None = None,
    timesteps: int | None = None,
    tables_only: bool = False,
) -> Sweep:
    """Run the sweep of ``spec_path`` into ``out`` and write its tables and figures (module docstring)."""
    spec = SweepConfig.load(spec_path)
    trials = _trials(spec, Path(spec_path).parent)
    budget = timesteps if timesteps is not None else spec.n_timesteps
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    if tables_only:
        _read_trials(trials, out)
    else:
        todo = [t for t in trials if not _finished(t, out, budget)]
        if todo:
            _run_on_tune(todo, out, budget, address)
        (out / "trials.json").write_text(
            json.dumps([{"config": t.config, "seed": t.seed, "error": t.error, **t.summary} for t in trials], indent=2)
            + "\n"
        )
    tables = _tables(trials, out, _references(spec, Path(spec_path).parent))
    for plant, rows in tables.items():
        write_table(SWEEP_HEADER, rows, out, plant)
    return Sweep(trials, tables)


def trial_config(trial: Trial, timesteps: int | None) -> TrainConfig:
    """The training config of a trial: its config with the trial's seed (and the sweep's budget)."""
    cfg = load_train_config(trial.path)
    if trial.changes:
        cfg = TrainConfig.from_dict({**cfg.to_dict(), **trial.changes}, source=f"{trial.path.name} as {trial.config}")
    changes: dict[str, Any] = {"seed": trial.seed}
    if timesteps is not None:
        changes["n_timesteps"] = timesteps
    return cfg.replace(str(trial.path), **changes)


def _finished(trial: Trial, out: Path, timesteps: int | None) -> bool:
    """Whether ``out`` holds the trial's finished run, with the same config (then its summary is read into
    the trial and it is not run again: a sweep that was stopped continues where it was)."""
    run = out / trial.run_dir
    if not (run / "summary.json").is_file() or not (run / "config.yaml").is_file():
        return False
    wanted = yaml.safe_load(yaml.safe_dump(trial_config(trial, timesteps).to_dict(), sort_keys=False))
    if yaml.safe_load((run / "config.yaml").read_text()) != wanted:
        return False
    summary = json.loads((run / "summary.json").read_text())
    if summary.get("interrupted", False):
        return False
    trial.summary, trial.error = summary, None
    return True


def _read_trials(trials: list[Trial], out: Path) -> None:
    """The trials' summaries from their run folders in ``out`` (and a failed trial's error from
    ``trials.json``); a trial with neither is reported as not run."""
    path = out / "trials.json"
    recorded = json.loads(path.read_text()) if path.is_file() else []
    errors = {(r["config"], r["seed"]): r.get("error") for r in recorded}
    for t in trials:
        summary = out / t.run_dir / "summary.json"
        if summary.is_file():
            t.summary, t.error = json.loads(summary.read_text()), None
        else:
            t.error = errors.get((t.config, t.seed)) or f"no run folder {out / t.run_dir}"


def _trials(spec: SweepConfig, here: Path) -> list[Trial]:
    """The trials of a sweep config; the configs are loaded now, so that a bad one fails before Ray starts."""
    out = []
    for entry in spec.configs:
        name, method, changes = sweep_entry(entry)
        candidate = here / name
        path = candidate if candidate.is_file() else resolve_config(name, "train")
        env_id = trial_config(Trial(method, path, spec.seeds[0], "", changes=changes), None).env_id
        out += [Trial(method, path, seed, env_id, changes=changes) for seed in spec.seeds]
    return out


def run_trial(
    path: str, seed: int, out: str, timesteps: int | None, changes: dict[str, Any] | None = None
) -> dict[str, Any]:
    """One trial: ``shieldgym train`` of the config at ``path`` (with the keys ``changes`` replaced) with
    ``seed`` into ``out``; its summary, or ``{"error": ...}`` with the traceback (a failed trial is
    reported, not dropped)."""
    try:
        cfg = trial_config(Trial("", Path(path), seed, "", changes=dict(changes or {})), timesteps)
        return train(cfg, Path(out), progress_bar=False, overwrite=True)
    except Exception:  # noqa: BLE001  (a trial's failure is a result of the sweep)
        return {"error": traceback.format_exc(limit=6)}


#: the CPUs a Ray Tune trial is given, and the threads its compiled loops run on
TRIAL_CPUS = 1


def _run_on_tune(trials: list[Trial], out: Path, timesteps: int | None, address: str | None) -> None:
    """Every trial as a Ray Tune trial (one CPU each); their summaries into ``trials``."""
    try:
        from ray import tune
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ParameterError('shieldgym sweep needs Ray Tune: pip install "shieldgym[ray]"') from e

    def trainable(params: dict[str, Any]) -> None:
        set_threads(TRIAL_CPUS)  # (the trial's allotment: Numba would otherwise start a thread per core)
        trial = params["trial"]
        summary = run_trial(trial["path"], trial["seed"], trial["out"], timesteps, trial["changes"])
        tune.report({"summary": json.dumps(summary, default=float)})

    with ray_session(address):
        space = [
            {"path": str(t.path), "seed": t.seed, "out": str(out / t.run_dir), "changes": t.changes} for t in trials
        ]
        tuner = tune.Tuner(
            tune.with_resources(trainable, {"cpu": TRIAL_CPUS}),
            param_space={"trial": tune.grid_search(space)},
            run_config=tune.RunConfig(storage_path=str(out / "tune"), name="sweep", verbose=0),
        )
        grid = tuner.fit()
        by_dir = {str(out / t.run_dir): t for t in trials}
        for result in (grid[i] for i in range(len(grid))):
            trial = by_dir[(result.config or {})["trial"]["out"]]
            if result.error is not None or not result.metrics:
                error = result.error or RuntimeError("the trial reported nothing")
                trial.error = "".join(traceback.format_exception_only(type(error), error)).strip()
                continue
            summary = json.loads(result.metrics["summary"])
            trial.error = summary.pop("error", None)
            trial.summary = summary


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


def _references(spec: SweepConfig, here: Path) -> list[tuple[str, TrainConfig]]:
    """The sweep's reference laws: (label, the named config with the reference as its ``baseline``)."""
    out = []
    for ref in spec.references:
        candidate = here / ref["config"]
        path = candidate if candidate.is_file() else resolve_config(ref["config"], "train")
        cfg = load_train_config(path).replace(str(path), baseline={"policy": ref["policy"]})
        out.append((str(ref["name"]), cfg))
    return out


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


def _tables(
    trials: Sequence[Trial], out: Path, references: Sequence[tuple[str, TrainConfig]] = ()
) -> dict[str, list[list[str]]]:
    """The table of each plant (by env id, named by its last part), and its learning curves' figure."""
    tables = {}
    for env_id in dict.fromkeys(t.env_id for t in trials):
        plant = env_id.split("/")[-1].split(":")[-1]
        mine = [t for t in trials if t.env_id == env_id]
        refs = [(label, cfg) for label, cfg in references if cfg.env_id == env_id]
        tables[plant] = trial_table(mine, nominal_summaries(mine, refs))
        _curves(mine, out, out / f"{plant}_curves.png")
    return tables


def _curves(trials: Sequence[Trial], root: Path, path: Path) -> None:
    """Episode return and cumulative violating plant steps against agent steps, per method: the median over
    the seeds with the 25-75 % band (:func:`training.report.learning_curves_figure`)."""
    series = {
        config: [monitor_curves(root / t.run_dir) for t in trials if t.config == config and t.error is None]
        for config in dict.fromkeys(t.config for t in trials)
    }
    env = trials[0].env_id.split("/")[-1] if trials else ""
    title = f"{env}: learning curves (each method on its config's training dynamics), median over seeds, 25-75 % band"
    learning_curves_figure(series, title).savefig(path)
