"""The one scalar episode loop, with the safety metrics every command reports.

:func:`run_episode` plays an actor in an env (a plant, a shielded plant or the
training wrapper stack) and records, after each step, what the commands read:
the time, the reward, the violating plant steps, the barrier values and their
margin, the limited quantity over its bound, the tracking error, the applied
action and what the shield did. ``shieldgym reproduce`` judges a thesis
experiment from one :class:`Episode`, ``compare`` and ``train``'s evaluation
summarize several (:func:`summarize`), and ``verify --replay`` replays one.
The vector runs (``verify``'s batches, the native vector env) step many envs
at once and keep their own loops.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from safe_envs.barrier import margin
from safe_envs.base import plant_of
from safe_envs.types import Array
from shields.errors import ShieldInfeasibleWarning
from training.builders import baseline_env, learned_env
from training.configs import TrainConfig
from training.policies.base import policy_actor
from training.sb3.wrappers import step_cost

__all__ = [
    "Episode",
    "run_episode",
    "policy_actor",
    "model_actor",
    "summarize",
    "EVALUATION_EPISODES",
    "EVALUATION_SEED",
    "evaluate_policy_episodes",
    "evaluate_baseline_episodes",
]

#: a training run's evaluation: this many deterministic episodes, from the initial states of these seeds
#: (the same states for every run, so that runs and nominal laws are compared on the same episodes)
EVALUATION_EPISODES = 3
EVALUATION_SEED = 10_000

#: an agent: the action for an observation
Actor = Callable[[Array], Any]


@dataclass
class Episode:
    """What one episode did, one entry per agent step (after the step)."""

    t: Array  # s, the plant's time
    reward: Array
    total_reward: float  # the rewards summed in order
    cost_steps: Array  # violating plant steps in the agent step (int)
    plant_steps: Array  # plant steps in the agent step (the action repeat)
    interventions: Array  # plant steps the shield changed the action
    infeasible: Array  # plant steps the shield reported infeasible
    correction: Array  # the shield's correction norm (action units) when it intervened, else 0
    h: Array  # (steps, barriers) the barrier values (the plant's units)
    margin: Array  # the smallest barrier value (negative: violated)
    limit_ratio: Array  # the limited quantity over its bound (at most 1 is safe)
    tracking_error: Array  # the env's tracking error
    action: Array  # (steps, m) the applied action: the shield's output, else the actor's, within the bounds
    state: Array  # (steps, n) the plant's state (``info["state"]``), empty when the env reports none
    terminated: bool
    initial_margin: float

    @property
    def steps(self) -> int:
        return int(self.t.size)


def run_episode(
    env: gym.Env,
    actor: Actor,
    max_steps: int | None = None,
    seed: int | None = None,
    start: tuple[Any, dict[str, Any]] | None = None,
) -> Episode:
    """Play ``actor`` in ``env`` until termination, truncation or ``max_steps`` agent steps.

    The episode starts with ``env.reset(seed=seed)``, or from ``start`` (an ``(obs, info)`` the caller's
    own reset gave). The actor's ``reset()`` is called first when it has one (a nominal law's memory).
    The shields' infeasibility warnings are silenced: :attr:`Episode.infeasible` counts those steps.
    """
    base = plant_of(env)
    low, high = base.action_space.low, base.action_space.high
    obs, info = env.reset(seed=seed) if start is None else start
    if hasattr(actor, "reset"):
        actor.reset()
    rows: dict[str, list[Any]] = {k: [] for k in _STEP_FIELDS}
    total, terminated, truncated, k = 0.0, False, False, 0
    initial = float(margin(info["h"])) if "h" in info else math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        while not (terminated or truncated) and (max_steps is None or k < max_steps):
            u = actor(obs)
            obs, reward, terminated, truncated, info = env.step(u)
            k += 1
            total += float(reward)
            shield, rep = info.get("shield"), info.get("action_repeat")
            if shield is not None and "action_out" in shield:
                u = shield["action_out"]
            intervened = shield is not None and bool(shield["intervened"])
            rows["t"].append(base.t)
            rows["reward"].append(float(reward))
            rows["cost_steps"].append(int(step_cost(info)))
            rows["plant_steps"].append(rep["steps"] if rep else 1)
            rows["interventions"].append(rep["interventions"] if rep else int(intervened))
            rows["infeasible"].append(rep["infeasible"] if rep else int(shield is not None and not shield["feasible"]))
            rows["correction"].append(float(shield["correction_norm"]) if shield is not None and intervened else 0.0)
            rows["h"].append(info["h"])
            rows["limit_ratio"].append(base.limit_ratio())
            rows["tracking_error"].append(base.tracking_error())
            rows["action"].append(np.clip(np.asarray(u, dtype=float).reshape(-1), low, high))
            if "state" in info:
                rows["state"].append(np.asarray(info["state"], dtype=float))
    arrays = {key: np.array(v) for key, v in rows.items()}
    h = arrays["h"]
    arrays["margin"] = margin(h.reshape(h.shape[0], -1)) if h.size else np.zeros(0)  # (one call, not one a step)
    return Episode(**arrays, total_reward=total, terminated=bool(terminated), initial_margin=initial)


_STEP_FIELDS = (
    "t", "reward", "cost_steps", "plant_steps", "interventions", "infeasible", "correction", "h",
    "limit_ratio", "tracking_error", "action", "state",
)  # fmt: skip


def model_actor(model: Any, obs_rms: Any = None, clip: float = 10.0, eps: float = 1e-8) -> Actor:
    """The deterministic action of an SB3 model, normalizing observations as VecNormalize did."""
    if obs_rms is None:
        return lambda o: model.predict(o, deterministic=True)[0]

    def actor(o: Array) -> Any:
        z = np.clip((o - obs_rms.mean) / np.sqrt(obs_rms.var + eps), -clip, clip)
        return model.predict(z.astype(np.float32), deterministic=True)[0]

    return actor


def _ordered_sum(x: Array) -> float:
    """The sum of ``x`` in order (the same float as a running total)."""
    return float(np.cumsum(x)[-1]) if x.size else 0.0


def summarize(episodes: Sequence[Episode]) -> dict[str, float]:
    """The safety and performance metrics of a set of episodes.

    ``return_mean``/``return_std``; ``tracking_rmse`` over every agent step; ``failure_rate`` (share of
    episodes with a violating plant step); ``violating_steps`` (mean per episode); ``worst_h`` (the smallest
    barrier value seen); ``intervention_rate`` (interventions per plant step); ``mean_correction`` (mean
    correction norm per intervention, action units).
    """
    returns = [e.total_reward for e in episodes]
    violating = [int(np.sum(e.cost_steps)) for e in episodes]
    err = np.concatenate([e.tracking_error for e in episodes])
    interventions = int(sum(int(np.sum(e.interventions)) for e in episodes))
    plant_steps = int(sum(int(np.sum(e.plant_steps)) for e in episodes))
    corrections = _ordered_sum(np.concatenate([e.correction for e in episodes]))
    return {
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "tracking_rmse": float(np.sqrt(np.mean(err**2))),
        "failure_rate": sum(v > 0 for v in violating) / len(episodes),
        "violating_steps": float(np.mean(violating)),
        "worst_h": min((float(np.min(e.margin)) for e in episodes if e.steps), default=math.inf),
        "intervention_rate": interventions / max(1, plant_steps),
        "mean_correction": corrections / max(1, interventions),
    }


def run_episodes(env: gym.Env, actor: Actor, episodes: int, seed: int) -> list[Episode]:
    """``episodes`` episodes of ``actor`` in ``env``, with the seeds ``seed``, ``seed + 1``, ..."""
    return [run_episode(env, actor, seed=seed + i) for i in range(episodes)]


def evaluate_policy_episodes(
    cfg: TrainConfig,
    model: Any,
    episodes: int = EVALUATION_EPISODES,
    shielded: bool = True,
    dynamics: str = "nominal",
    seed: int = EVALUATION_SEED,
    obs_rms: Any = None,
) -> dict[str, float]:
    """Evaluate an SB3 model (deterministic) in the training wrapper stack, with or without the shield:
    :func:`summarize` of its episodes. ``obs_rms``: the observation statistics of a VecNormalize used in
    training."""
    env = learned_env(cfg, shielded and cfg.shield is not None, dynamics)
    return summarize(run_episodes(env, model_actor(model, obs_rms), episodes, seed))


def evaluate_baseline_episodes(
    cfg: TrainConfig,
    shielded: bool,
    episodes: int = EVALUATION_EPISODES,
    dynamics: str = "nominal",
    seed: int = EVALUATION_SEED,
) -> dict[str, float]:
    """The config's nominal law (``baseline``) alone or behind the config's shield, at the plant's rate, on
    the episodes of :func:`evaluate_policy_episodes`: :func:`summarize` of its episodes."""
    env, policy = baseline_env(cfg, dynamics, shielded)
    return summarize(run_episodes(env, policy_actor(policy), episodes, seed))
