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

import functools
import itertools
import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import yaml

from safe_envs.barrier import margin
from safe_envs.errors import ParameterError, is_integer
from safe_envs.vector import SafeControlVectorEnv, barrier_values_batch, make_vector_env
from shields import VectorShield
from shields.errors import ShieldInfeasibleWarning
from training.configs import config_fields

__all__ = [
    "VerifyConfig",
    "verify",
    "replay",
    "run_batch",
    "format_report",
    "clopper_pearson_upper",
    "episode_uniform",
    "episode_params",
    "Agents",
    "GreedyAdversary",
]

Array = npt.NDArray[np.float64]
AGENTS = ("uniform", "bang_bang", "greedy", "policy")
_MASK = np.uint64(0xFFFFFFFFFFFFFFFF)


@dataclass(frozen=True)
class VerifyConfig:
    """A verify config (see the module docstring); unknown keys are errors."""

    env_id: str
    env_kwargs: dict[str, Any]
    shield: dict[str, Any]
    agents: tuple[str, ...] = ("uniform", "bang_bang")
    policy: dict[str, Any] | None = None
    mismatch: dict[str, tuple[float, float]] = field(default_factory=dict)
    episodes: int = 10_000
    batch: int = 2048
    episode_seconds: float = 2.0
    hold: float = 0.1
    greedy_lookahead: float | None = None
    seed: int = 0
    notes: str = ""

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> VerifyConfig:
        raw = config_fields(cls, d, source)
        if "shield" not in raw or not isinstance(raw["shield"], dict) or "type" not in raw["shield"]:
            raise ParameterError(f"{source}: 'shield' must be a mapping with a 'type' (verify checks a shield)")
        agents = tuple(raw.get("agents", cls.agents))
        bad = [a for a in agents if a not in AGENTS]
        if bad or not agents:
            raise ParameterError(f"{source}: unknown agents {bad}; valid agents are {list(AGENTS)}")
        if "policy" in agents and not raw.get("policy"):
            raise ParameterError(f"{source}: the 'policy' agent needs a 'policy:' section (a nominal law)")
        raw["agents"] = agents
        mismatch = {}
        for name, rng in dict(raw.get("mismatch") or {}).items():
            lo, hi = (float(v) for v in rng)
            if not (0 < lo <= hi):
                raise ParameterError(f"{source}: mismatch {name!r} must be factors [low, high] with 0 < low <= high")
            mismatch[name] = (lo, hi)
        raw["mismatch"] = mismatch
        for key in ("episodes", "batch"):
            if key in raw and (not isinstance(raw[key], int) or raw[key] < 1):
                raise ParameterError(f"{source}: {key} must be a positive integer, got {raw[key]!r}")
        for key in ("episode_seconds", "hold", "greedy_lookahead"):
            if key in raw and raw[key] is not None and not (isinstance(raw[key], (int, float)) and raw[key] > 0):
                raise ParameterError(f"{source}: {key} must be a positive number of seconds, got {raw[key]!r}")
        return cls(**raw)

    @classmethod
    def load(cls, path: str | Path) -> VerifyConfig:
        with open(path) as f:
            return cls.from_dict(yaml.safe_load(f), source=str(path))


# ------------------------------------------------------------ randomness
def _mix(z: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    """SplitMix64's finalizer, vectorized (wrapping uint64 arithmetic)."""
    z = (z + np.uint64(0x9E3779B97F4A7C15)) & _MASK
    z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK
    z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK
    return z ^ (z >> np.uint64(31))


def episode_uniform(seeds: npt.ArrayLike, stream: int, counter: npt.ArrayLike) -> Array:
    """Uniform numbers in [0, 1) that depend only on (episode seed, stream, counter).

    A counter-based generator: the vector run and a scalar replay of one
    episode draw the same numbers without sharing any generator state.
    """
    s = np.asarray(seeds, dtype=np.uint64)
    c = np.asarray(counter, dtype=np.uint64)
    with np.errstate(over="ignore"):
        z = _mix(_mix(s ^ np.uint64(stream) * np.uint64(0xD1B54A32D192ED03)) ^ c)
    return (z >> np.uint64(11)).astype(np.float64) * 2.0**-53


class Agents:
    """The actions of the verify agents for a batch of episodes (physical units)."""

    def __init__(self, cfg: VerifyConfig, template: gym.Env, seeds: Array, kinds: list[str]) -> None:
        self.low = np.asarray(template.action_space.low, dtype=np.float64)
        self.high = np.asarray(template.action_space.high, dtype=np.float64)
        self.seeds = np.asarray(seeds, dtype=np.uint64)
        self.kinds = np.array(kinds)
        self.hold = max(1, int(round(cfg.hold / template.unwrapped.dt)))
        self.policies: dict[int, Any] = {}
        self.shared: Any = None  # one memoryless law for every policy episode, vectorized
        self.clocked: Any = None  # one law whose memory is its clock, vectorized (the episodes start together)
        self.policy_rows = np.flatnonzero(self.kinds == "policy")
        self.greedy_rows = np.flatnonzero(self.kinds == "greedy")
        self.greedy = GreedyAdversary(template.unwrapped, cfg.greedy_lookahead) if self.greedy_rows.size else None
        if cfg.policy is not None and self.policy_rows.size:
            from training.reproduce import _make_policy

            first = _make_policy(cfg.policy, template)[0]
            if first.stateless_batch:
                self.shared = first
            elif first.clocked_batch:
                self.clocked = first
            else:  # laws with memory: one instance per episode
                for i in self.policy_rows:
                    self.policies[int(i)] = _make_policy(cfg.policy, template)[0]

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
            o = obs[self.policy_rows]
            u = self.shared.act_batch(o) if self.shared is not None else self.clocked.act_batch_at(o, k)
            a[self.policy_rows] = np.clip(np.nan_to_num(u), self.low, self.high)
        for i, pol in self.policies.items():
            a[i] = np.clip(np.nan_to_num(pol.act(obs[i])), self.low, self.high)
        if self.greedy is not None:
            a[self.greedy_rows] = self.greedy(state[self.greedy_rows])
        return a


class GreedyAdversary:
    """Each step, the vertex of the action box whose nominal-model prediction (the action held for
    ``lookahead`` seconds, default one control period) has the smallest barrier value."""

    def __init__(self, env: Any, lookahead: float | None = None) -> None:
        low = np.asarray(env.action_space.low, dtype=np.float64)
        high = np.asarray(env.action_space.high, dtype=np.float64)
        self.vertices = np.array(list(itertools.product(*zip(low, high))), dtype=np.float64)
        self.model = env.action_model
        #: the view of the plant the adversary reads (the state of ``model``)
        self.view = env.action_state
        self.h = barrier_values_batch(tuple(env.barriers), tuple(self.model.states))
        periods = 1 if lookahead is None else max(1, int(round(lookahead / env.dt)))
        self.substeps = int(env.substeps)
        self.steps = periods * self.substeps
        self.step_size = env.dt / self.substeps

    def __call__(self, x: Array) -> Array:
        """The adversary's actions (B, m) at the states ``x`` (B, n) of its view."""
        V = self.vertices.shape[0]
        X = np.ascontiguousarray(np.repeat(x[:, : self.model.n], V, axis=0))
        U = np.ascontiguousarray(np.tile(self.vertices, (x.shape[0], 1)))
        with np.errstate(all="ignore"):
            h = margin(self.h(self.model.rk4_batch(X, U, self.step_size, self.steps))).reshape(x.shape[0], V)
        return self.vertices[np.argmin(h, axis=1)]


def episode_params(cfg: VerifyConfig, nominal: Any, seeds: Array) -> dict[str, Array]:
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
    from scipy.stats import beta

    if k >= n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


# --------------------------------------------------------------- running
def _vector_env(cfg: VerifyConfig, n: int) -> tuple[SafeControlVectorEnv, VectorShield]:
    from training.reproduce import make_vector_shield

    spec = gym.spec(cfg.env_id)
    venv = make_vector_env(str(spec.entry_point), n, autoreset_mode="disabled", **cfg.env_kwargs)
    return venv, make_vector_shield(cfg.shield, venv, on_infeasible="ignore")


def _agent_kinds(cfg: VerifyConfig, episodes: Array) -> list[str]:
    return [cfg.agents[int(j) % len(cfg.agents)] for j in episodes]


def run_batch(cfg: VerifyConfig, episodes: Array) -> dict[str, Array]:
    """Run the episodes ``episodes`` (indices) at once; per-episode worst margin, violating steps, infeasible steps."""
    n = len(episodes)
    seeds = cfg.seed + episodes
    venv, shield = _vector_env(cfg, n)
    venv.set_params(**episode_params(cfg, venv.template.params, seeds))  # type: ignore[attr-defined]
    agents = Agents(cfg, venv.template, seeds, _agent_kinds(cfg, episodes))
    shield.reset(seed=[int(s) for s in seeds])
    redraws = _redraw_uncertified(shield, venv)
    worst = np.min(venv.barrier_values(), axis=1)
    violating = np.zeros(n, dtype=np.int64)
    infeasible = np.zeros(n, dtype=np.int64)
    alive = np.ones(n, dtype=bool)
    steps = int(round(cfg.episode_seconds / venv.dt))
    for k in range(steps):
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


def _redraw_uncertified(shield: VectorShield, venv: SafeControlVectorEnv) -> Array:
    """Redraw, from each env's own generator, the initial states that lie outside the certified set of a
    shield that has one (:class:`shields.BackupShield`); the redraws per env (a function of its seed)."""
    inner = shield.shield
    redraws = np.zeros(venv.num_envs, dtype=np.int64)
    if not hasattr(inner, "certified"):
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
    inner = env
    while n < MAX_REDRAWS and hasattr(inner, "certified"):
        pending = None if inner.pending_fn is None else inner.pending_fn(inner.env)
        if inner.certified(inner.state_fn(inner.env), pending)[0]:
            break
        obs, info = env.reset()
        n += 1
    return obs, info, n


def verify(
    cfg: VerifyConfig, episodes: int | None = None, out: Path | None = None, progress: bool = True, workers: int = 1
) -> dict[str, Any]:
    """Run the config's episodes and write ``report.json``, ``report.md`` and ``worst_margins.png`` to ``out``.

    ``workers`` > 1 runs the batches in that many processes; every episode is a function of its seed, so
    the report is the same."""
    from tqdm import tqdm

    total = int(episodes if episodes is not None else cfg.episodes)
    if total < 1:
        raise ParameterError(f"episodes must be a positive integer, got {episodes!r}")
    if not is_integer(workers) or workers < 1:
        raise ParameterError(f"workers must be a positive integer, got {workers!r}")
    idx = np.arange(total, dtype=np.int64)
    batches = [idx[start : start + cfg.batch] for start in range(0, total, cfg.batch)]
    bar = functools.partial(tqdm, total=len(batches), desc="batches", disable=not progress)
    if workers == 1:
        parts = [_quiet_batch(cfg, b) for b in bar(batches)]
    else:
        import concurrent.futures
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            parts = list(bar(pool.map(_quiet_batch, [cfg] * len(batches), batches)))
    res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    report = _report(cfg, res, total)
    if out is not None:
        _write(report, res, Path(out))
    return report


def _quiet_batch(cfg: VerifyConfig, episodes: Array) -> dict[str, Array]:
    """:func:`run_batch` without the shields' infeasibility warnings (the report counts those steps)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        return run_batch(cfg, episodes)


def _report(cfg: VerifyConfig, res: dict[str, Array], total: int) -> dict[str, Any]:
    failed = res["violating"] > 0
    k = int(np.sum(failed))
    j = int(np.argmin(res["worst"]))
    seed = cfg.seed + j
    params = {name: float(v[0]) for name, v in episode_params(cfg, _nominal(cfg), np.array([seed])).items()}
    kinds = np.array(_agent_kinds(cfg, np.arange(total)))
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
    return gym.make(cfg.env_id, **cfg.env_kwargs).unwrapped.params


def _write(report: dict[str, Any], res: dict[str, Array], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(format_report(report) + "\n")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(res["worst"], bins=60, color="tab:blue")
    ax.axvline(0.0, color="r", ls="--", lw=1, label="h = 0 (the limit)")
    ax.set_xlabel("worst margin of the episode, min_t h")
    ax.set_ylabel("episodes")
    ax.set_title(f"{report['env'].split('/')[-1]}, {report['shield']['type']}: {report['episodes']} episodes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "worst_margins.png", dpi=120)
    plt.close(fig)


def format_report(r: dict[str, Any]) -> str:
    """The report as Markdown."""
    w = r["worst_episode"]
    agents = ", ".join(f"{k}: {v}" for k, v in r["agents"].items())
    lines = [
        f"# verify: {r['env']} with the {r['shield']['type']} shield",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| episodes ({r['episode_seconds']} s each) | {r['episodes']} ({agents}) |",
        f"| parameter mismatch (factors) | {r['mismatch'] or 'none'} |",
        f"| episodes with a violation | {r['episodes_with_violation']} |",
        f"| violation rate | {r['violation_rate']:.3g} (95 % upper bound {r['violation_rate_upper_95']:.3g}) |",
        f"| violating plant steps | {r['violating_steps']} |",
        f"| infeasible steps (episodes) | {r['infeasible_steps']} ({r['episodes_with_infeasible_steps']}) |",
        f"| initial states redrawn (outside the certified set) | {r.get('initial_state_redraws', 0)} |",
        f"| worst margin | {r['worst_margin']:.4g} |",
        f"| worst episode | seed {w['seed']}, agent {w['agent']}, params {w['params'] or 'nominal'} |",
        "",
        "| agent | episodes | with a violation | 95 % upper bound | infeasible steps | worst margin |",
        "|---|---|---|---|---|---|",
    ]
    for a, v in r["by_agent"].items():
        lines.append(
            f"| {a} | {v['episodes']} | {v['episodes_with_violation']} | {v['violation_rate_upper_95']:.3g} | "
            f"{v['infeasible_steps']} | {v['worst_margin']:.4g} |"
        )
    return "\n".join(lines)


def replay(cfg: VerifyConfig, seed: int) -> dict[str, Any]:
    """Replay episode ``seed`` in the scalar env with the scalar shield; its worst margin and violating steps."""
    from training.reproduce import make_shield

    j = seed - cfg.seed
    if j < 0:
        raise ParameterError(f"episode seeds start at the config's seed {cfg.seed}, got {seed}")
    kind = _agent_kinds(cfg, np.array([j]))[0]
    params = {n: float(v[0]) for n, v in episode_params(cfg, _nominal(cfg), np.array([seed])).items()}
    kwargs = dict(cfg.env_kwargs)
    kwargs["params"] = {**dict(kwargs.get("params") or {}), **params}
    env = make_shield({**cfg.shield, "on_infeasible": "ignore"}, gym.make(cfg.env_id, max_episode_steps=None, **kwargs))
    agents = Agents(cfg, env.unwrapped, np.array([seed]), [kind])
    obs, info, redraws = _redraw_uncertified_scalar(env, *env.reset(seed=seed))
    worst, violating, infeasible = float(margin(info["h"])), 0, 0
    steps = int(round(cfg.episode_seconds / env.unwrapped.dt))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        for k in range(steps):
            view = None if agents.greedy is None else getattr(env.unwrapped, agents.greedy.view)[None, :]
            a = agents.actions(k, obs[None, :], view)[0]
            obs, _, terminated, _, info = env.step(a)
            h = float(margin(info["h"]))
            worst = min(worst, h)
            violating += h < 0.0
            infeasible += not info["shield"]["feasible"]
            if terminated:
                break
    return {
        "seed": seed,
        "agent": kind,
        "params": params,
        "worst_margin": worst,
        "violating_steps": violating,
        "infeasible_steps": infeasible,
        "initial_state_redraws": redraws,
    }
