"""``shieldgym compare``: nominal laws and learned policies side by side, with and without the shield.

For a training run's folder: the learned policy with the shield and without
it, the config's nominal law (``baseline``) alone and with the shield, each
under the nominal and the "real" (perturbed) dynamics, and optionally a sweep
of one plant parameter (``--sweep NAME=F1,F2``: the parameter times each
factor, the shield and the nominal law keeping the nominal model). The table (Markdown and
CSV) gives the mean and standard deviation of the return, the tracking RMSE,
the failure rate (share of episodes with any violation), the mean violating
plant steps per episode, the worst barrier value, the intervention rate
(interventions per plant step) and the mean correction norm. Figures: learning
curves (return and cumulative violations against timesteps, for this run and,
if given, an unshielded one) and a trajectory overlay of the policies.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml

from safe_envs.barrier import margin
from safe_envs.base import check_param_names
from safe_envs.errors import ParameterError
from shields.errors import ShieldInfeasibleWarning

__all__ = ["evaluate_policy_episodes", "compare", "EvalResult"]

Actor = Callable[[np.ndarray], np.ndarray]
COMPARE_HEADER = (
    "policy",
    "dynamics",
    "return (mean)",
    "return (std)",
    "tracking RMSE",
    "failure rate",
    "violating steps / episode",
    "worst h",
    "intervention rate",
    "mean correction",
)


def _rollouts(env: gym.Env, actor: Actor, episodes: int, seed: int) -> dict[str, Any]:
    """Run episodes; gather returns, plant-step costs, barrier minima, shield work and tracking errors."""
    base = env.unwrapped
    returns, violating, failures, sq_err = [], [], 0, []
    worst, interventions, corrections, plant_steps = math.inf, 0, 0.0, 0
    trace: list[float] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            total, cost_steps, done = 0.0, 0, False
            while not done:
                obs, reward, terminated, truncated, info = env.step(actor(obs))
                done = terminated or truncated
                total += float(reward)
                rep = info.get("action_repeat")
                n = rep["steps"] if rep else 1
                plant_steps += n
                cost_steps += int(rep["cost_sum"]) if rep else int(info["cost"] > 0)
                shield = info.get("shield")
                if rep:
                    interventions += rep["interventions"]
                elif shield is not None:
                    interventions += int(shield["intervened"])
                if shield is not None and shield["intervened"]:
                    corrections += shield["correction_norm"]
                worst = min(worst, float(margin(info["h"])))
                sq_err.append(base.tracking_error() ** 2)
                if ep == 0:
                    trace.append(base.limit_ratio())
            returns.append(total)
            violating.append(cost_steps)
            failures += int(cost_steps > 0)
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "tracking_rmse": float(np.sqrt(np.mean(sq_err))),
        "failure_rate": failures / episodes,
        "violating_steps": float(np.mean(violating)),
        "worst_h": worst,
        "intervention_rate": interventions / max(1, plant_steps),
        "mean_correction": corrections / max(1, interventions),
        "trace": trace,
        "dt": base.dt * (env.get_wrapper_attr("k") if _has_repeat(env) else 1),
    }


def _has_repeat(env: gym.Env) -> bool:
    try:
        env.get_wrapper_attr("k")
        return True
    except AttributeError:
        return False


EvalResult = dict[str, Any]


def _learned_env(cfg: Any, shielded: bool, dynamics: Any) -> gym.Env:
    from training.train import _plant_factory, make_shield_factory
    from training.wrappers import make_training_env

    c = _with_dynamics(cfg, dynamics)
    return make_training_env(
        _plant_factory(c), make_shield_factory(c.shield) if shielded else None, c.action_repeat, 0.0
    )


def _with_dynamics(cfg: Any, dynamics: Any) -> Any:
    """The config with the plant's dynamics: ``"nominal"``, ``"perturbed"`` or ``(parameter, factor)``.

    A ``(parameter, factor)`` pair keeps the nominal dynamics and multiplies that
    plant parameter by ``factor`` (the shield and the nominal law keep the nominal model).
    """
    import dataclasses

    if isinstance(dynamics, str):
        return dataclasses.replace(cfg, env_kwargs={**cfg.env_kwargs, "dynamics": dynamics})
    name, factor = dynamics
    nominal = gym.make(cfg.env_id, **cfg.env_kwargs).unwrapped.nominal_params
    check_param_names(nominal, [name], "sweep parameter")
    params = {**dict(cfg.env_kwargs.get("params") or {}), name: float(getattr(nominal, name)) * float(factor)}
    return dataclasses.replace(cfg, env_kwargs={**cfg.env_kwargs, "dynamics": "nominal", "params": params})


def _label(dynamics: Any) -> str:
    if isinstance(dynamics, str):
        return "real" if dynamics == "perturbed" else "nominal"
    return f"{dynamics[0]} x{dynamics[1]:g}"


def evaluate_policy_episodes(
    cfg: Any,
    model: Any,
    episodes: int = 5,
    shielded: bool = True,
    dynamics: str = "nominal",
    seed: int = 10_000,
    obs_rms: Any = None,
) -> EvalResult:
    """Evaluate an SB3 model (deterministic) in the training wrapper stack, with or without the shield.

    ``obs_rms``: the observation statistics of a VecNormalize used in training.
    """
    env = _learned_env(cfg, shielded and cfg.shield is not None, dynamics)
    res = _rollouts(env, _model_actor(model, obs_rms), episodes, seed)
    res.pop("trace")
    return res


def load_obs_rms(run_dir: Path) -> Any:
    """The observation statistics saved with a normalized run (None when it was not normalized)."""
    import pickle

    path = Path(run_dir) / "vecnormalize.pkl"
    if not path.exists():
        return None
    with open(path, "rb") as f:
        return pickle.load(f).obs_rms


def _baseline(cfg: Any, dynamics: Any, shielded: bool) -> tuple[gym.Env, Actor]:
    from training.reproduce import _make_policy, make_shield
    from training.train import _plant_factory

    c = _with_dynamics(cfg, dynamics)
    env = _plant_factory(c)()
    if shielded and cfg.shield:
        env = make_shield(cfg.shield, env)
    policy, _ = _make_policy(cfg.baseline["policy"], env)

    def actor(obs: np.ndarray) -> np.ndarray:
        return policy.predict(obs)[0]

    orig_reset = env.reset

    def reset(**kw: Any) -> Any:
        policy.reset()
        return orig_reset(**kw)

    env.reset = reset  # type: ignore[method-assign]
    return env, actor


def compare(
    run_dir: Path,
    episodes: int = 5,
    out: Path | None = None,
    unshielded_dir: Path | None = None,
    progress: bool = True,
    sweep: tuple[str, list[float]] | None = None,
) -> list[list[str]]:
    """Evaluate the policies of a training run and write the table and figures.

    ``sweep = (parameter, factors)`` adds rows with that plant parameter multiplied by each factor.
    """
    from stable_baselines3.common.base_class import BaseAlgorithm  # noqa: F401
    from tqdm import tqdm

    from training.train import ALGOS, TrainConfig

    run_dir = Path(run_dir)
    cfg_path, model_path = run_dir / "config.yaml", run_dir / "model.zip"
    for p in (cfg_path, model_path):
        if not p.exists():
            raise ParameterError(f"{run_dir} is not a training run: {p.name} is missing (run `shieldgym train` first)")
    with open(cfg_path) as f:
        cfg = TrainConfig.from_dict(yaml.safe_load(f), source=str(cfg_path))
    model = ALGOS[cfg.algo].load(model_path, device="cpu")
    obs_rms = load_obs_rms(run_dir)
    out = Path(out) if out is not None else run_dir / "compare"
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, str, Callable[[], tuple[gym.Env, Actor]]]] = []
    dynamics: list[Any] = ["nominal", "perturbed"]
    if sweep is not None:
        dynamics += [(sweep[0], float(f)) for f in sweep[1]]
    for dyn in dynamics:
        if cfg.shield:
            jobs.append(
                ("learned + shield", dyn, lambda d=dyn: (_learned_env(cfg, True, d), _model_actor(model, obs_rms)))
            )
        jobs.append(
            ("learned, no shield", dyn, lambda d=dyn: (_learned_env(cfg, False, d), _model_actor(model, obs_rms)))
        )
        if cfg.baseline:
            jobs.append(("nominal law", dyn, lambda d=dyn: _baseline(cfg, d, False)))
            if cfg.shield:
                jobs.append(("nominal law + shield", dyn, lambda d=dyn: _baseline(cfg, d, True)))
    rows, traces = [], {}
    for name, dyn, make in tqdm(jobs, desc="policies", disable=not progress):
        env, actor = make()
        r = _rollouts(env, actor, episodes, seed=10_000)
        if dyn == "nominal":
            traces[name] = (r["trace"], r["dt"])
        label = _label(dyn)
        rows.append(
            [
                name,
                label,
                f"{r['return_mean']:.3f}",
                f"{r['return_std']:.3f}",
                f"{r['tracking_rmse']:.4g}",
                f"{r['failure_rate']:.2f}",
                f"{r['violating_steps']:.1f}",
                f"{r['worst_h']:.3g}",
                f"{r['intervention_rate']:.3f}",
                f"{r['mean_correction']:.3g}",
            ]
        )
    _write(rows, out)
    _figures(run_dir, unshielded_dir, traces, out)
    return rows


def _model_actor(model: Any, obs_rms: Any = None, clip: float = 10.0, eps: float = 1e-8) -> Actor:
    """The deterministic action of an SB3 model, normalizing observations as VecNormalize did."""
    if obs_rms is None:
        return lambda o: model.predict(o, deterministic=True)[0]

    def actor(o: np.ndarray) -> np.ndarray:
        z = np.clip((o - obs_rms.mean) / np.sqrt(obs_rms.var + eps), -clip, clip)
        return model.predict(z.astype(np.float32), deterministic=True)[0]

    return actor


def _write(rows: list[list[str]], out: Path) -> None:
    from training.cli import format_table

    (out / "compare.md").write_text(format_table(COMPARE_HEADER, rows) + "\n")
    with open(out / "compare.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COMPARE_HEADER)
        w.writerows(rows)


def _monitor_curves(run_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps, episode returns, cumulative violating plant steps) from a run's Monitor CSVs."""
    rows: list[dict[str, str]] = []
    for p in sorted((run_dir / "monitor").glob("*.monitor.csv")):
        with open(p) as f:
            next(f)  # the JSON header line of SB3's Monitor
            rows.extend(csv.DictReader(f))
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    rows.sort(key=lambda r: float(r["t"]))
    steps = np.cumsum([float(r["l"]) for r in rows])
    returns = np.array([float(r["r"]) for r in rows])
    cost = np.array([float(r.get("episode_cost") or 0.0) for r in rows])
    return steps, returns, np.cumsum(cost)


def _figures(run_dir: Path, unshielded_dir: Path | None, traces: dict[str, Any], out: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for label, d in (("this run (shielded)", run_dir), ("unshielded run", unshielded_dir)):
        if d is None:
            continue
        s, r, c = _monitor_curves(Path(d))
        ax1.plot(s, r, label=label)
        ax2.plot(s, c, label=label)
    ax1.set_ylabel("episode return")
    ax2.set_ylabel("cumulative violating steps")
    ax2.set_xlabel("agent timesteps")
    ax1.legend(fontsize=8)
    fig.savefig(out / "learning_curves.png")
    fig = Figure(figsize=(8, 4), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for name, (trace, dt) in traces.items():
        ax.plot(np.arange(1, len(trace) + 1) * dt, trace, label=name, lw=1)
    ax.axhline(1.0, color="r", ls="--", lw=1)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("limited quantity / bound")
    ax.legend(fontsize=8)
    fig.savefig(out / "trajectories.png")
