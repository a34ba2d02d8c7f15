"""``shieldgym compare``: nominal laws and learned policies side by side, with and without the shield.

For a training run's folder: the learned policy with the shield and without
it, the config's nominal law (``baseline``) alone and with the shield, each
under the nominal and the "real" (perturbed) dynamics, and optionally a sweep
of one plant parameter (``--sweep NAME=F1,F2``: the parameter times each
factor, the shield and the nominal law keeping the nominal model). The table (Markdown and
CSV) gives the mean and standard deviation of the return, the tracking RMSE,
the failure rate (share of episodes with any violation), the mean violating
plant steps per episode, the worst barrier value, the intervention rate
(interventions per plant step), the mean correction norm, and whether the
shield's model holds the plant (its nominal parameters or its ``robust`` box;
when not, a note under the table names the robust option). Figures: learning
curves (return and cumulative violations against timesteps, for this run and,
if given, an unshielded one) and a trajectory overlay of the policies.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

from safe_envs.base import plant_of
from safe_envs.errors import ParameterError
from training.builders import baseline_env, learned_env
from training.configs import TrainConfig, read_yaml
from training.report import comparison_figures, write_table
from training.rollout import Actor, model_actor, policy_actor, run_episodes, summarize
from training.sb3.algorithms import ALGOS, load_obs_rms

__all__ = ["compare", "compare_dir", "model_holds", "model_notice", "COMPARE_HEADER"]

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
    "shield's model holds the plant",
)

#: the last column's values: the shield's model (its nominal parameters, or its robust box) holds the plant's
#: parameters, or not (the shield's guarantee is then not for this plant), or no shield
HOLDS, DIFFERS, UNSHIELDED = "yes", "no: use robust", "-"


def _label(dynamics: Any) -> str:
    if isinstance(dynamics, str):
        return "real" if dynamics == "perturbed" else "nominal"
    return f"{dynamics[0]} x{dynamics[1]:g}"


def _baseline(cfg: TrainConfig, dynamics: Any, shielded: bool) -> tuple[gym.Env, Actor]:
    env, policy = baseline_env(cfg, dynamics, shielded)
    return env, policy_actor(policy)


def _learned(cfg: TrainConfig, model: Any, obs_rms: Any, shielded: bool, dynamics: Any) -> tuple[gym.Env, Actor]:
    return learned_env(cfg, shielded, dynamics), model_actor(model, obs_rms)


def model_holds(env: gym.Env, robust: dict[str, Any] | None) -> bool:
    """Whether the shield's model holds the plant under ``env``: every parameter of the plant is the nominal
    one, or its factor of the nominal lies in the shield's ``robust`` box (``{name: [low, high]}``)."""
    plant = plant_of(env)
    box = robust or {}
    for f in dataclasses.fields(plant.params):
        true, nominal = getattr(plant.params, f.name), getattr(plant.nominal_params, f.name)
        if true == nominal:
            continue
        if not isinstance(true, (int, float)) or f.name not in box or nominal == 0:
            return False
        lo, hi = (float(v) for v in box[f.name])
        if not lo - 1e-12 <= true / nominal <= hi + 1e-12:
            return False
    return True


def model_notice(rows: list[list[str]]) -> str | None:
    """The one line under the table when a shield's model does not hold the plant in some rows."""
    bad = sorted({r[1] for r in rows if r[-1] == DIFFERS})
    if not bad:
        return None
    return (
        f"note: under the {', '.join(bad)} dynamics the shield's model is not the plant's, so its guarantee is "
        "not for that plant; give the shield `robust: {parameter: [low, high]}` (factors of the nominal) over a "
        "box that holds them"
    )


def _repeat(env: gym.Env) -> int:
    """The env's action repeat (1 without an ActionRepeat wrapper)."""
    try:
        return int(env.get_wrapper_attr("k"))
    except AttributeError:
        return 1


def compare_videos(run_dir: Path, out: Path, fmt: str = "gif", frames: int = 60, seed: int = 10_000) -> list[Path]:
    """One animation per dynamics (nominal, perturbed) in ``out``: the learned policy behind the run's shield
    beside the same policy without it, from the first evaluation episode's seed (:mod:`training.video`)."""
    from training.video import FORMATS, side_by_side_episode, write_animation

    if fmt not in FORMATS:
        raise ParameterError(f"the video format must be one of {list(FORMATS)}, got {fmt!r}")
    run_dir = Path(run_dir)
    cfg = TrainConfig.from_dict(read_yaml(run_dir / "config.yaml"), source=str(run_dir / "config.yaml"))
    if not cfg.shield:
        raise ParameterError(f"{run_dir} trained without a shield: there is no shielded policy to show")
    labels = (f"learned + {cfg.shield['type']} shield", "learned")
    model = ALGOS[cfg.algo].load(run_dir / "model.zip", device="cpu")
    obs_rms = load_obs_rms(run_dir)
    cfg = cfg.replace(env_kwargs={**cfg.env_kwargs, "render_mode": "rgb_array"})
    probe = learned_env(cfg, False)
    limit = probe.spec.max_episode_steps if probe.spec is not None else None
    steps = -(-int(limit or round(10.0 / plant_of(probe).dt)) // cfg.action_repeat)
    probe.close()
    every = max(1, -(-steps // frames))
    written = []
    for dyn in ("nominal", "perturbed"):
        runs = [
            (functools.partial(learned_env, cfg, shielded, dyn), functools.partial(model_actor, model, obs_rms))
            for shielded in (True, False)
        ]
        pairs = side_by_side_episode(runs, steps, every, seed, labels)
        written.append(write_animation(Path(out) / f"episode_{dyn}.{fmt}", pairs))
    return written


def compare_dir(run_dir: Path, out: Path | None = None) -> Path:
    """Where :func:`compare` writes its table and figures: ``out``, by default ``<run>/compare``."""
    return Path(out) if out is not None else Path(run_dir) / "compare"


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
    run_dir = Path(run_dir)
    cfg_path, model_path = run_dir / "config.yaml", run_dir / "model.zip"
    for p in (cfg_path, model_path):
        if not p.exists():
            raise ParameterError(f"{run_dir} is not a training run: {p.name} is missing (run `shieldgym train` first)")
    cfg = TrainConfig.from_dict(read_yaml(cfg_path), source=str(cfg_path))
    model = ALGOS[cfg.algo].load(model_path, device="cpu")
    obs_rms = load_obs_rms(run_dir)
    out = compare_dir(run_dir, out)
    out.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, str, Callable[[], tuple[gym.Env, Actor]]]] = []
    dynamics: list[Any] = ["nominal", "perturbed"]
    if sweep is not None:
        dynamics += [(sweep[0], float(f)) for f in sweep[1]]
    for dyn in dynamics:
        if cfg.shield:
            jobs.append(("learned + shield", dyn, functools.partial(_learned, cfg, model, obs_rms, True, dyn)))
        jobs.append(("learned, no shield", dyn, functools.partial(_learned, cfg, model, obs_rms, False, dyn)))
        if cfg.baseline:
            jobs.append(("nominal law", dyn, functools.partial(_baseline, cfg, dyn, False)))
            if cfg.shield:
                jobs.append(("nominal law + shield", dyn, functools.partial(_baseline, cfg, dyn, True)))
    rows: list[list[str]] = []
    traces: dict[str, dict[str, tuple[list[float], float]]] = {}
    limit_label = "limited quantity / bound (-)"
    for name, dyn, make in tqdm(jobs, desc="policies", disable=not progress):
        env, actor = make()
        runs = run_episodes(env, actor, episodes, seed=10_000)
        r = summarize(runs)
        if dyn in ("nominal", "perturbed"):
            traces.setdefault(dyn, {})[name] = (runs[0].limit_ratio.tolist(), plant_of(env).dt * _repeat(env))
            limit_label = plant_of(env).limit_label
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
                (HOLDS if model_holds(env, (cfg.shield or {}).get("robust")) else DIFFERS)
                if name.endswith("+ shield")
                else UNSHIELDED,
            ]
        )
    notice = model_notice(rows)
    write_table(COMPARE_HEADER, rows, out, "compare", notes=[notice] if notice else ())
    trained_on = str(cfg.env_kwargs.get("dynamics", "nominal"))
    comparison_figures(run_dir, unshielded_dir, traces, out, cfg.env_id, limit_label, trained_on)
    return rows
