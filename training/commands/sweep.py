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

This module runs the trials (Ray Tune, the run folders, resuming); :mod:`training.sweep_tables` makes the
tables and the figures from them.
"""

from __future__ import annotations

import json
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from safe_envs.errors import ParameterError
from training.configs import SweepConfig, TrainConfig, load_train_config, resolve_config, sweep_entry
from training.learning import train
from training.parallel import ray_session, set_threads
from training.report import write_table
from training.sweep_tables import SWEEP_HEADER, Trial, nominal_summaries, plant_tables, trial_config, trial_table

__all__ = ["Trial", "Sweep", "sweep", "run_trial", "trial_table", "nominal_summaries", "SWEEP_HEADER"]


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
    tables = plant_tables(trials, out, _references(spec, Path(spec_path).parent))
    for plant, rows in tables.items():
        write_table(SWEEP_HEADER, rows, out, plant)
    return Sweep(trials, tables)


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


def _references(spec: SweepConfig, here: Path) -> list[tuple[str, TrainConfig]]:
    """The sweep's reference laws: (label, the named config with the reference as its ``baseline``)."""
    out = []
    for ref in spec.references:
        candidate = here / ref["config"]
        path = candidate if candidate.is_file() else resolve_config(ref["config"], "train")
        cfg = load_train_config(path).replace(str(path), baseline={"policy": ref["policy"]})
        out.append((str(ref["name"]), cfg))
    return out
