"""``shieldgym verify``: many shielded episodes at once, and a violation rate with a confidence bound.

A verify config (``configs/verify/*.yaml``) names a plant, its shield, the
agents to try, and ranges of parameter mismatch. Episode ``j`` has the seed
``seed + j``; from it alone come its initial state (the env's ``random``
initial state, a box inside the safe set), its agent's actions and its
parameters, so any episode can be replayed in the scalar env
(``shieldgym verify CONFIG --replay SEED``). The episodes run in batches on the
native vector env with the batched shield.

Agents (assigned to episodes in turn):

* ``uniform``: a new uniformly random action at every plant step;
* ``bang_bang``: one of the two action bounds per input, redrawn every ``hold`` seconds;
* ``greedy``: the adversary: at each plant step the vertex of the action box that makes the smallest
  barrier value of the nominal model's next sample smallest (``greedy_lookahead`` seconds held, default
  one control period): the hardest cheap agent;
* ``policy``: the config's nominal law (``policy:``, as in the thesis configs).

With a backup-set shield (``shield: {type: backup}``), an initial state
outside the shield's certified set is redrawn from the episode's own generator
(at most :data:`MAX_REDRAWS` times), so the episodes start inside it as its
guarantee requires; the report counts the redraws.

The report: episodes with a violation (``h < 0`` at any plant step), the
empirical violation rate with its one-sided 95 % Clopper-Pearson upper bound
(zero violations in N episodes give ``1 - 0.05^(1/N)``), the worst margin and
the seed, agent and parameters of the episode that produced it, the steps the
shield reported infeasible, and a histogram of the episodes' worst margins.
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from scipy.stats import beta

from safe_envs.barrier import margin
from safe_envs.base import SafeControlEnv, plant_of
from safe_envs.errors import ParameterError
from safe_envs.registration import env_spec
from safe_envs.types import AnyArray, Array, IntArray
from safe_envs.vector import SafeControlVectorEnv, make_vector_env
from shields import BackupShield, VectorShield
from shields.errors import ShieldInfeasibleWarning
from training.builders import make_policy, make_shield, make_vector_shield
from training.configs import VerifyConfig
from training.parallel import Backend, run_jobs
from training.policies.adversaries import GreedyAdversary, episode_uniform
from training.report import write_verify_report
from training.rollout import run_episode

__all__ = ["verify", "replay", "run_batch", "clopper_pearson_upper", "episode_params", "Agents", "MAX_REDRAWS"]


class Agents:
    """The actions of the verify agents for a batch of episodes (physical units)."""

    def __init__(self, cfg: VerifyConfig, template: SafeControlEnv, seeds: npt.ArrayLike, kinds: list[str]) -> None:
        self.low = np.asarray(template.action_space.low, dtype=np.float64)
        self.high = np.asarray(template.action_space.high, dtype=np.float64)
        self.seeds = np.asarray(seeds, dtype=np.uint64)
        self.kinds = np.array(kinds)
        self.hold = max(1, int(round(cfg.hold / template.dt)))
        self.policies: dict[int, Any] = {}
        self.shared: Any = None  # one memoryless law for every policy episode, vectorized
        self.clocked: Any = None  # one law whose memory is its clock, vectorized (the episodes start together)
        self.policy_rows = np.flatnonzero(self.kinds == "policy")
        self.greedy_rows = np.flatnonzero(self.kinds == "greedy")
        self.greedy = GreedyAdversary(template, cfg.greedy_lookahead) if self.greedy_rows.size else None
        if cfg.policy is not None and self.policy_rows.size:
            first = make_policy(cfg.policy, template)[0]
            if first.stateless_batch:
                self.shared = first
            elif first.clocked_batch:
                self.clocked = first
            else:  # laws with memory: one instance per episode
                for i in self.policy_rows:
                    self.policies[int(i)] = make_policy(cfg.policy, template)[0]

    def actions(self, k: int, obs: Array | None, state: Array | None = None) -> Array:
        """The actions at plant step ``k``; ``obs`` (N, obs_dim) is read only for the policy episodes,
        ``state`` (N, n), the greedy adversary's view (its ``view``), only for the greedy ones."""
        m = self.low.size
        j = np.arange(m, dtype=np.uint64)
        u01 = episode_uniform(self.seeds[:, None], 1, np.uint64(k * m) + j[None, :])
        uniform = self.low + (self.high - self.low) * u01
        flip = episode_uniform(self.seeds[:, None], 2, np.uint64((k // self.hold) * m) + j[None, :])
        bang = np.where(flip < 0.5, self.low, self.high)
        a = np.where((self.kinds == "uniform")[:, None], uniform, bang)
        if self.shared is not None or self.clocked is not None:
            assert obs is not None, "the policy episodes read the observations"
            o = obs[self.policy_rows]
            u = self.shared.act_batch(o) if self.shared is not None else self.clocked.act_batch_at(o, k)
            a[self.policy_rows] = np.clip(np.nan_to_num(u), self.low, self.high)
        for i, pol in self.policies.items():
            assert obs is not None, "the policy episodes read the observations"
            a[i] = np.clip(np.nan_to_num(pol.act(obs[i])), self.low, self.high)
        if self.greedy is not None:
            assert state is not None, "the greedy episodes read the adversary's view"
            a[self.greedy_rows] = self.greedy(state[self.greedy_rows])
        return a


def episode_params(cfg: VerifyConfig, nominal: Any, seeds: npt.ArrayLike) -> dict[str, Array]:
    """The plant parameters of each episode: nominal values times factors drawn in the mismatch ranges."""
    out = {}
    for n, (name, (lo, hi)) in enumerate(sorted(cfg.mismatch.items())):
        if not hasattr(nominal, name):
            raise ParameterError(f"mismatch names unknown parameter {name!r} of {type(nominal).__name__}")
        u = episode_uniform(seeds, 100 + n, 0)
        out[name] = getattr(nominal, name) * (lo + (hi - lo) * u)
    return out


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound of a rate from ``k`` events in ``n`` trials."""
    if k >= n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


# --------------------------------------------------------------- running
def _vector_env(cfg: VerifyConfig, n: int) -> tuple[SafeControlVectorEnv, VectorShield]:
    spec = env_spec(cfg.env_id)
    venv = make_vector_env(str(spec.entry_point), n, autoreset_mode="disabled", **cfg.env_kwargs)
    return venv, make_vector_shield(cfg.shield, venv, on_infeasible="ignore")


def _agent_kinds(cfg: VerifyConfig, episodes: IntArray) -> list[str]:
    return [cfg.agents[int(j) % len(cfg.agents)] for j in episodes]


def run_batch(
    cfg: VerifyConfig, episodes: IntArray, progress: Callable[[int], None] | None = None
) -> dict[str, AnyArray]:
    """Run the episodes ``episodes`` (indices) at once; per-episode worst margin, violating steps, infeasible steps.
    ``progress(done)``: called as the batch runs with its episodes' share done (in proportion to the steps,
    as they all run together), about a hundred times."""
    n = len(episodes)
    seeds = cfg.seed + episodes
    venv, shield = _vector_env(cfg, n)
    venv.set_params(**episode_params(cfg, venv.template.params, seeds))
    agents = Agents(cfg, venv.template, seeds, _agent_kinds(cfg, episodes))
    shield.reset(seed=[int(s) for s in seeds])  # type: ignore[arg-type]  # (one seed per env)
    redraws = _redraw_uncertified(shield, venv)
    worst = np.min(venv.barrier_values(), axis=1)
    violating = np.zeros(n, dtype=np.int64)
    infeasible = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    steps = int(round(cfg.episode_seconds / venv.dt))
    every = max(1, steps // 100)
    for k in range(steps):
        if progress is not None and k % every == 0:
            progress(n * k // steps)
        rows = np.flatnonzero(alive)
        if rows.size == 0:
            break
        a = agents.actions(
            k,
            venv.observations() if agents.policy_rows.size else None,
            getattr(venv, agents.greedy.view) if agents.greedy is not None else None,
        )
        _, terminated, report = shield.step_rows(a, rows)
        h = margin(venv.barrier_values()[rows])
        worst[rows] = np.minimum(worst[rows], h)
        violating[rows] += h < 0.0
        infeasible[rows] += ~report["feasible"]
        alive[rows[terminated]] = False
    return {
        "worst": worst,
        "violating": violating,
        "infeasible": infeasible,
        "terminated": ~alive,
        "redraws": redraws,
    }


#: at most this many redraws of an initial state outside a backup shield's certified set
MAX_REDRAWS = 100


def _redraw_uncertified(shield: VectorShield, venv: SafeControlVectorEnv) -> IntArray:
    """Redraw, from each env's own generator, the initial states that lie outside the certified set of a
    shield that has one (:class:`shields.BackupShield`); the redraws per env (a function of its seed)."""
    inner = shield.shield
    redraws = np.zeros(venv.num_envs, dtype=np.int64)
    if not isinstance(inner, BackupShield):
        return redraws
    for _ in range(MAX_REDRAWS):
        pending = inner.pending_batch(venv) if inner.pending_fn is not None else None
        bad = ~inner.certified(shield.state_fn(venv), pending)
        if not bad.any():
            break
        redraws += bad
        shield.reset(options={"reset_mask": bad})
    return redraws


def _redraw_uncertified_scalar(env: gym.Env, obs: Any, info: dict[str, Any]) -> tuple[Any, dict[str, Any], int]:
    """:func:`_redraw_uncertified` in the scalar env after ``env.reset(seed=...)`` gave ``obs, info``: reset
    again (the same generator) while the state is outside the certified set."""
    n = 0
    while n < MAX_REDRAWS and isinstance(env, BackupShield):
        pending = None if env.pending_fn is None else env.pending_fn(env.env)
        if env.certified(env.state_fn(env.env), pending)[0]:
            break
        obs, info = env.reset()
        n += 1
    return obs, info, n


def verify(
    cfg: VerifyConfig,
    episodes: int | None = None,
    out: Path | None = None,
    progress: bool = True,
    workers: int = 1,
    backend: Backend | None = None,
) -> dict[str, Any]:
    """Run the config's episodes and write ``report.json``, ``report.md`` and ``worst_margins.png`` to ``out``.

    The batches run where ``backend`` says (default ``workers`` local processes; :class:`Backend` with
    ``ray=True``: Ray workers); every episode is a function of its seed, so the report is the same, bit for
    bit."""
    total = int(episodes if episodes is not None else cfg.episodes)
    if total < 1:
        raise ParameterError(f"episodes must be a positive integer, got {episodes!r}")
    make_shield(cfg.shield, gym.make(cfg.env_id, **cfg.env_kwargs))  # (a bad shield value fails now, in one line)
    backend = Backend(workers) if backend is None else backend
    idx = np.arange(total, dtype=np.int64)
    batches = [(cfg, idx[start : start + cfg.batch]) for start in range(0, total, cfg.batch)]
    sizes = [len(b[1]) for b in batches]
    parts = run_jobs(_quiet_batch, batches, backend, desc="episodes", progress=progress, sizes=sizes)
    res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    report = _report(cfg, res, total)
    if out is not None:
        write_verify_report(report, res, Path(out))
    return report


def _quiet_batch(
    cfg: VerifyConfig, episodes: IntArray, progress: Callable[[int], None] | None = None
) -> dict[str, AnyArray]:
    """:func:`run_batch` without the shields' infeasibility warnings (the report counts those steps)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        return run_batch(cfg, episodes, progress)


def _report(cfg: VerifyConfig, res: dict[str, AnyArray], total: int) -> dict[str, Any]:
    failed = res["violating"] > 0
    k = int(np.sum(failed))
    j = int(np.argmin(res["worst"]))
    seed = cfg.seed + j
    params = {name: float(v[0]) for name, v in episode_params(cfg, _nominal(cfg), np.array([seed])).items()}
    kinds: AnyArray = np.array(_agent_kinds(cfg, np.arange(total)))
    by_agent = {
        a: {
            "episodes": int(np.sum(kinds == a)),
            "episodes_with_violation": int(np.sum(failed[kinds == a])),
            "violation_rate_upper_95": clopper_pearson_upper(int(np.sum(failed[kinds == a])), int(np.sum(kinds == a))),
            "infeasible_steps": int(np.sum(res["infeasible"][kinds == a])),
            "worst_margin": float(np.min(res["worst"][kinds == a], initial=np.inf)),
        }
        for a in cfg.agents
    }
    return {
        "env": cfg.env_id,
        "env_kwargs": cfg.env_kwargs,
        "shield": cfg.shield,
        "episodes": total,
        "episode_seconds": cfg.episode_seconds,
        "agents": {a: v["episodes"] for a, v in by_agent.items()},
        "by_agent": by_agent,
        "mismatch": {k2: list(v) for k2, v in cfg.mismatch.items()},
        "episodes_with_violation": k,
        "violation_rate": k / total,
        "violation_rate_upper_95": clopper_pearson_upper(k, total),
        "violating_steps": int(np.sum(res["violating"])),
        "infeasible_steps": int(np.sum(res["infeasible"])),
        "episodes_with_infeasible_steps": int(np.sum(res["infeasible"] > 0)),
        "terminated_episodes": int(np.sum(res["terminated"])),
        "initial_state_redraws": int(np.sum(res["redraws"])),
        "worst_margin": float(res["worst"][j]),
        "worst_episode": {"seed": seed, "agent": str(kinds[j]), "params": params},
    }


def _nominal(cfg: VerifyConfig) -> Any:
    return plant_of(gym.make(cfg.env_id, **cfg.env_kwargs)).params


def replay(cfg: VerifyConfig, seed: int) -> dict[str, Any]:
    """Replay episode ``seed`` in the scalar env with the scalar shield; its worst margin and violating steps."""
    j = seed - cfg.seed
    if j < 0:
        raise ParameterError(f"episode seeds start at the config's seed {cfg.seed}, got {seed}")
    kind = _agent_kinds(cfg, np.array([j]))[0]
    params = {n: float(v[0]) for n, v in episode_params(cfg, _nominal(cfg), np.array([seed])).items()}
    kwargs = dict(cfg.env_kwargs)
    kwargs["params"] = {**dict(kwargs.get("params") or {}), **params}
    env = make_shield({**cfg.shield, "on_infeasible": "ignore"}, gym.make(cfg.env_id, max_episode_steps=None, **kwargs))
    agents = Agents(cfg, plant_of(env), np.array([seed]), [kind])
    obs, info, redraws = _redraw_uncertified_scalar(env, *env.reset(seed=seed))
    ep = run_episode(
        env, _replay_actor(agents, env), int(round(cfg.episode_seconds / plant_of(env).dt)), start=(obs, info)
    )
    return {
        "seed": seed,
        "agent": kind,
        "params": params,
        "worst_margin": float(np.min(ep.margin, initial=ep.initial_margin)),
        "violating_steps": int(np.sum(ep.margin < 0.0)),
        "infeasible_steps": int(np.sum(ep.infeasible)),
        "initial_state_redraws": redraws,
    }


def _replay_actor(agents: Agents, env: gym.Env) -> Any:
    """The one episode of ``agents`` as an actor of the scalar env (its plant step counts the calls)."""
    steps = itertools.count()

    def actor(obs: Array) -> Array:
        view = None if agents.greedy is None else getattr(env.unwrapped, agents.greedy.view)[None, :]
        return agents.actions(next(steps), obs[None, :], view)[0]

    return actor
