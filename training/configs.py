"""The configs of the commands, typed, from YAML mappings: the env section and strict keys, once for every kind.

* :class:`Experiment`: a thesis experiment (``configs/thesis``, ``shieldgym reproduce``);
* :class:`TrainConfig`: a training run in rl-zoo3's shape (``configs/train``, ``shieldgym train``);
* :class:`VerifyConfig`: a verify campaign (``configs/verify``, ``shieldgym verify``).

Unknown keys, here and in the sections that :mod:`training.builders` reads, raise
:class:`safe_envs.errors.ParameterError` naming the valid ones.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import gymnasium as gym
import yaml

from safe_envs.errors import ParameterError, checked_factors, checked_number, closest, is_integer, unknown_names
from safe_envs.registration import env_spec
from training.sb3.algorithms import ALGOS
from training.sb3.lagrangian import LagrangeMultiplier
from training.sb3.residual import ResidualSpec

__all__ = [
    "Experiment",
    "TrainConfig",
    "VerifyConfig",
    "SweepConfig",
    "load_experiments",
    "load_train_config",
    "config_fields",
    "build",
    "check_env_kwargs",
    "shipped_configs",
    "resolve_config",
    "read_yaml",
    "OUTCOMES",
    "AGENTS",
]

#: the kinds of shipped configs (subfolders of configs/)
CONFIG_KINDS = ("thesis", "train", "verify", "sweep")


def shipped_configs(kind: str) -> Path:
    """The folder of the shipped configs of ``kind`` ("thesis", "train" or "verify"): the installed package
    ``shieldgym_configs``, or the source tree's ``configs/`` when it is not installed."""
    if kind not in CONFIG_KINDS:
        raise ParameterError(f"config kind must be one of {list(CONFIG_KINDS)}, got {kind!r}")
    try:
        from importlib.resources import files

        root = Path(str(files("shieldgym_configs")))
    except ModuleNotFoundError:
        root = Path(__file__).resolve().parents[1] / "configs"
    return root / kind


def resolve_config(arg: str | Path, kind: str) -> Path:
    """A config file from the command line: a path, or the name of a shipped config of ``kind``
    (``rwp_backup`` for ``configs/verify/rwp_backup.yaml``); otherwise a :class:`ParameterError` that lists
    the shipped names."""
    path = Path(arg)
    if path.is_file():
        return path
    folder = shipped_configs(kind)
    name = path.name[: -len(path.suffix)] if path.suffix in (".yaml", ".yml") else path.name
    candidate = folder / f"{name}.yaml"
    if candidate.is_file() and (path.parent == Path(".") or not path.parent.exists()):
        return candidate
    names = sorted(p.stem for p in folder.glob("*.yaml"))
    hint = closest([name], names)
    raise ParameterError(f"no config file at {arg}, and no shipped {kind} config of that name{hint}; shipped: {names}")


T = TypeVar("T")


def read_yaml(path: str | Path) -> Any:
    """The YAML document of a config file. A file that is not UTF-8 text (a binary file, UTF-16) or not YAML
    raises :class:`ParameterError` naming it, in one line."""
    raw = Path(path).read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ParameterError(f"{path}: not a UTF-8 text file (a YAML config): {e.reason} at byte {e.start}") from e
    if "\x00" in text:
        raise ParameterError(f"{path}: not a text file (it holds NUL bytes); a config is YAML text")
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ParameterError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from e


def config_fields(cls: type[T], d: dict[str, Any], source: str) -> dict[str, Any]:
    """The dataclass fields of ``cls`` from a mapping with an ``env: {id, kwargs}`` section.

    Unknown keys (top level or in ``env``) raise :class:`ParameterError` naming them and the valid ones.
    """
    if not isinstance(d, dict):
        raise ParameterError(f"{source}: a config must be a mapping, got {type(d).__name__}")
    raw = dict(d)
    env = raw.pop("env", None)
    if not isinstance(env, dict) or "id" not in env:
        raise ParameterError(f"{source}: 'env' must be a mapping with an 'id'")
    bad_env = set(env) - {"id", "kwargs"}
    if bad_env:
        raise ParameterError(f"{source}: unknown env keys {sorted(bad_env)}; valid keys are ['id', 'kwargs']")
    raw["env_id"], raw["env_kwargs"] = env["id"], dict(env.get("kwargs") or {})
    check_env_kwargs(raw["env_id"], raw["env_kwargs"], source)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    bad = set(raw) - names
    if bad:
        valid = sorted(names - {"env_id", "env_kwargs"} | {"env"})
        raise ParameterError(f"{source}: unknown keys {sorted(bad)}; valid keys are {valid}")
    return raw


#: keywords of ``gym.make`` itself, which an env section's kwargs may hold beside the env's own
MAKE_KEYWORDS = ("max_episode_steps", "disable_env_checker", "order_enforce", "autoreset")


def check_env_kwargs(env_id: str, kwargs: Mapping[str, Any], source: str) -> None:
    """Refuse kwargs the registered env's constructor does not take (a misspelt ``initial_stat``), naming
    the valid ones; an env id that is not registered, or whose entry point is not a class path, is left to
    ``gym.make``."""
    try:
        spec = env_spec(env_id)
    except ParameterError:
        return
    if not isinstance(spec.entry_point, str):
        return
    creator = gym.envs.registration.load_env_creator(spec.entry_point)
    params = inspect.signature(creator).parameters.values()
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return
    valid = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)] + list(MAKE_KEYWORDS)
    bad = set(kwargs) - set(valid)
    if bad:
        raise unknown_names(f"env kwargs of {env_id} in {source}:", bad, valid)


def build(factory: Callable[..., T], spec: Mapping[str, Any], what: str, *args: Any) -> T:
    """``factory(*args, **spec)`` from a config: keys of ``spec`` that ``factory`` does not take (after the
    positional ``args``) raise :class:`ParameterError` listing the valid ones, and a ``TypeError`` or
    ``ValueError`` of the factory (a value of the wrong kind) becomes a :class:`ParameterError` naming
    ``what``."""
    params = list(inspect.signature(factory).parameters.values())[len(args) :]
    if not any(p.kind is p.VAR_KEYWORD for p in params):
        valid = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        bad = set(spec) - set(valid)
        if bad:
            raise unknown_names(f"{what} key(s)", bad, valid)
    try:
        return factory(*args, **spec)
    except (TypeError, ValueError) as e:
        raise ParameterError(f"{what}: {e}") from e


# ------------------------------------------------------------------ the configs
#: the largest seed of a config (NumPy's seeds are unsigned 64-bit; episodes add their index to it)
MAX_SEED = 2**62

#: the outcomes of a thesis experiment
OUTCOMES = ("held", "violated")
#: the agents of a verify config
AGENTS = ("uniform", "bang_bang", "greedy", "policy")


@dataclass(frozen=True)
class Experiment:
    """One thesis experiment (a YAML file of ``configs/thesis``)."""

    name: str  # the experiment's name in the table (and its figure's file name)
    title: str  # the figure's title
    section: str  # the thesis section it reproduces
    env_id: str  # a registered env id (safe_envs/...)
    policy: dict[str, Any]  # the nominal law: {type: lqr, ...} (training.builders)
    horizon: float  # s
    thesis_outcome: str  # what the thesis reports: one of training.configs.OUTCOMES
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # keyword arguments of gym.make
    shield: dict[str, Any] | None = None  # {type: NAME, ...}: the shield section below; none: the law alone
    quick_horizon: float | None = None  # s, for tests
    evaluate_after: float = 0.0  # s, when the outcome starts to count (the shield's activation)
    checks: tuple[str, ...] = ()  # extra checks: "comfort" (|a_h*| <= 2), "tracks_cruise"
    finding: str | None = None  # why our outcome differs from the thesis's, if it does
    finding_outcome: str | None = None  # our outcome where a finding explains the difference
    notes: str = ""  # free text

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "") -> Experiment:
        raw = config_fields(cls, d, source)
        for key in ("thesis_outcome", "finding_outcome"):
            if raw.get(key) is not None and raw[key] not in OUTCOMES:
                raise ParameterError(f"{source}: {key} must be one of {list(OUTCOMES)}, got {raw[key]!r}")
        if (raw.get("finding") is None) != (raw.get("finding_outcome") is None):
            raise ParameterError(f"{source}: 'finding' and 'finding_outcome' go together")
        raw["checks"] = tuple(raw.get("checks") or ())
        try:
            return cls(**raw)
        except TypeError as e:
            raise ParameterError(f"{source}: {e}") from e

    @property
    def expected_outcome(self) -> str:
        return self.finding_outcome or self.thesis_outcome


@dataclass
class TrainConfig:
    """A training run (rl-zoo3 shape)."""

    env_id: str  # a registered env id (safe_envs/...)
    algo: str = "ppo"  # a Stable-Baselines3 algorithm: ppo, sac, td3, a2c, ...
    n_timesteps: int = 100_000  # agent steps of training
    seed: int = 0  # seeds the envs, the agent and torch
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # keyword arguments of gym.make
    shield: dict[str, Any] | None = None  # {type: NAME, ...}: the shield section below; none: unshielded
    policy: str = "MlpPolicy"  # the SB3 policy class
    policy_kwargs: dict[str, Any] = field(default_factory=dict)  # SB3 policy_kwargs (net_arch, ...)
    hyperparams: dict[str, Any] = field(default_factory=dict)  # the algorithm's keyword arguments (rl-zoo3's)
    n_envs: int = 1  # envs stepped together
    vec_env: str = "dummy"  # "dummy", "subproc" or "native" (the plants' NumPy vector env)
    normalize: bool = False  # VecNormalize the observations and rewards
    action_repeat: int = 1  # plant steps per agent action (the shield certifies every plant step)
    max_episode_seconds: float | None = None  # episode length (default: the env's registered one)
    intervention_penalty: float = 0.0  # reward minus this times the correction norm of each step
    replay_action: str = "agent"  # off-policy: store the "agent" action or the "certified" one
    eval_freq: int = 0  # agent steps between checkpoints (0: none)
    baseline: dict[str, Any] | None = None  # the nominal law to compare with (shieldgym compare)
    #: the Lagrangian baseline (PPO-Lagrangian): {cost_limit, lr, initial} of training.sb3.lagrangian
    lagrangian: dict[str, Any] | None = None
    #: a residual policy on the ``baseline`` law: {scale, log_std_init} of training.sb3.residual.ResidualSpec
    residual: dict[str, Any] | None = None
    notes: str = ""  # free text

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> TrainConfig:
        raw = config_fields(cls, d, source)
        cfg = cls(**raw)
        cfg.validate(source)
        return cfg

    def validate(self, source: str = "config") -> None:
        if self.algo not in ALGOS:
            raise ParameterError(f"{source}: algo must be one of {sorted(ALGOS)}, got {self.algo!r}")
        try:
            env_spec(self.env_id)
        except ParameterError as e:
            raise ParameterError(f"{source}: {e}") from e
        if self.vec_env not in ("dummy", "subproc", "native"):
            raise ParameterError(f"{source}: vec_env must be 'dummy', 'subproc' or 'native', got {self.vec_env!r}")
        if self.replay_action not in ("agent", "certified"):
            raise ParameterError(f"{source}: replay_action must be 'agent' or 'certified', got {self.replay_action!r}")
        for name in ("n_timesteps", "n_envs", "action_repeat"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ParameterError(f"{source}: {name} must be a positive integer, got {v!r}")
        for name in ("seed", "eval_freq"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ParameterError(f"{source}: {name} must be an integer >= 0, got {v!r}")
        if not isinstance(self.normalize, bool):
            raise ParameterError(f"{source}: normalize must be true or false, got {self.normalize!r}")
        s = self.max_episode_seconds
        if s is not None and (isinstance(s, bool) or not isinstance(s, (int, float)) or not 0 < s < math.inf):
            raise ParameterError(f"{source}: max_episode_seconds must be a positive number of seconds, got {s!r}")
        p = self.intervention_penalty
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p < math.inf:
            raise ParameterError(f"{source}: intervention_penalty must be a finite number >= 0, got {p!r}")
        for name in ("hyperparams", "policy_kwargs", "env_kwargs"):
            if not isinstance(getattr(self, name), dict):
                raise ParameterError(f"{source}: {name} must be a mapping, got {getattr(self, name)!r}")
        if self.lagrangian is not None:
            if not isinstance(self.lagrangian, dict):
                raise ParameterError(
                    f"{source}: lagrangian must be a mapping (cost_limit, lr, initial), got {self.lagrangian!r}"
                )
            build(LagrangeMultiplier, self.lagrangian, f"{source}: lagrangian")
        if self.residual is not None:
            ResidualSpec.from_dict(self.residual, source)
            if not self.baseline:
                raise ParameterError(
                    f"{source}: residual needs a 'baseline: {{policy: ...}}' section: the nominal law it corrects"
                )
            if self.replay_action != "agent":
                raise ParameterError(
                    f"{source}: replay_action 'certified' has no meaning for a residual (the certified action is "
                    "not a residual); use replay_action 'agent'"
                )

    @property
    def residual_spec(self) -> ResidualSpec | None:
        """The config's residual as a :class:`ResidualSpec` (None without one)."""
        return None if self.residual is None else ResidualSpec.from_dict(self.residual)

    def replace(self, source: str = "config", **changes: Any) -> TrainConfig:
        """A copy with ``changes`` (e.g. a command line's ``--seed``), validated again."""
        cfg = dataclasses.replace(self, **changes)
        cfg.validate(source)
        return cfg

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["env"] = {"id": d.pop("env_id"), "kwargs": d.pop("env_kwargs")}
        return d


@dataclass(frozen=True)
class VerifyConfig:
    """A verify config (see the module docstring); unknown keys are errors."""

    env_id: str  # a registered env id (safe_envs/...)
    env_kwargs: dict[str, Any]  # keyword arguments of gym.make
    shield: dict[str, Any]  # {type: NAME, ...}: the shield section below
    agents: tuple[str, ...] = ("uniform", "bang_bang")  # uniform, bang_bang, greedy, policy
    policy: dict[str, Any] | None = None  # the nominal law of the policy agent: {type: lqr, ...}
    #: factors drawn per episode: {parameter: [low, high]} of the plant's nominal parameters
    mismatch: dict[str, tuple[float, float]] = field(default_factory=dict)
    episodes: int = 10_000  # episodes per agent
    batch: int = 2048  # envs stepped together in the native vector env
    episode_seconds: float = 2.0  # s per episode
    hold: float = 0.1  # s: bang_bang redraws its bound, greedy its vertex, this often
    greedy_lookahead: float | None = None  # s the greedy agent looks ahead (default: one hold)
    seed: int = 0  # the first episode's seed: episode k uses seed + k
    notes: str = ""  # free text

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> VerifyConfig:
        raw = config_fields(cls, d, source)
        if "shield" not in raw or not isinstance(raw["shield"], dict) or "type" not in raw["shield"]:
            raise ParameterError(f"{source}: 'shield' must be a mapping with a 'type' (verify checks a shield)")
        given = raw.get("agents", cls.agents)
        if not isinstance(given, (list, tuple)):
            raise ParameterError(f"{source}: agents must be a list of agent names {list(AGENTS)}, got {given!r}")
        agents = tuple(given)
        bad = [a for a in agents if a not in AGENTS]
        if bad or not agents:
            raise ParameterError(f"{source}: unknown agents {bad}; valid agents are {list(AGENTS)}")
        if "policy" in agents and not raw.get("policy"):
            raise ParameterError(f"{source}: the 'policy' agent needs a 'policy:' section (a nominal law)")
        raw["agents"] = agents
        given = raw.get("mismatch") or {}
        if not isinstance(given, dict):
            raise ParameterError(f"{source}: mismatch must be a mapping {{parameter: [low, high]}}, got {given!r}")
        raw["mismatch"] = {name: checked_factors(rng, f"{source}: mismatch {name!r}") for name, rng in given.items()}
        for key in ("episodes", "batch"):
            if key in raw:
                raw[key] = checked_number(raw[key], f"{source}: {key}", integer=True, low=1)
        if "seed" in raw:
            raw["seed"] = checked_number(raw["seed"], f"{source}: seed", integer=True, low=0, high=MAX_SEED)
        for key in ("episode_seconds", "hold", "greedy_lookahead"):
            if key in raw and raw[key] is not None:
                raw[key] = checked_number(raw[key], f"{source}: {key} (s)", low=0.0, open_low=True)
        return cls(**raw)

    @classmethod
    def load(cls, path: str | Path) -> VerifyConfig:
        return cls.from_dict(read_yaml(path), source=str(path))

    def to_dict(self) -> dict[str, Any]:
        """The config as its YAML mapping."""
        d = dataclasses.asdict(self)
        d["env"] = {"id": d.pop("env_id"), "kwargs": d.pop("env_kwargs")}
        return d

    def replace(self, source: str = "config", **changes: Any) -> VerifyConfig:
        """A copy with ``changes`` (e.g. a command line's ``--agents``), checked again."""
        return VerifyConfig.from_dict({**self.to_dict(), **changes}, source=source)


@dataclass(frozen=True)
class SweepConfig:
    """A sweep (``configs/sweep``, ``shieldgym sweep``): training configs (shipped names or paths, relative
    to the sweep file) times seeds, each pair a trial; unknown keys are errors."""

    #: training configs: a name or path, or ``{config: NAME, name: METHOD, KEY: VALUE, ...}``, the config with
    #: its top-level keys replaced (``algo: sac``, ``hyperparams: {...}``), named METHOD in the tables
    configs: tuple[str | dict[str, Any], ...]
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # each config is trained once per seed
    n_timesteps: int | None = None  # every trial's budget (default: each config's own)
    #: reference laws, each ``{config: NAME, name: LABEL, policy: {type: ...}}``: the law evaluated in the
    #: config's env behind its shield, a row of the tables with no verdict (a redesign with the true model)
    references: tuple[dict[str, Any], ...] = ()
    notes: str = ""  # free text

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "sweep") -> SweepConfig:
        if not isinstance(d, dict):
            raise ParameterError(f"{source}: a sweep must be a mapping, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        if set(d) - names:
            raise unknown_names(f"keys of {source}:", set(d) - names, names)
        configs, seeds = d.get("configs"), d.get("seeds", cls.seeds)
        if not isinstance(configs, (list, tuple)) or not configs or not all(_is_entry(c) for c in configs):
            raise ParameterError(
                f"{source}: configs must be a list of training configs (names or paths, or mappings "
                f"{{config: NAME, name: METHOD, KEY: VALUE, ...}}), got {configs!r}"
            )
        if not isinstance(seeds, (list, tuple)) or not seeds or not all(is_integer(v) and v >= 0 for v in seeds):
            raise ParameterError(f"{source}: seeds must be a list of integers >= 0, got {seeds!r}")
        names = [sweep_entry(c)[1] for c in configs]
        if len(set(seeds)) != len(seeds) or len(set(names)) != len(names):
            raise ParameterError(f"{source}: the configs' names and the seeds must each be distinct")
        n = d.get("n_timesteps")
        if n is not None and not (is_integer(n) and n >= 1):
            raise ParameterError(f"{source}: n_timesteps must be a positive integer, got {n!r}")
        refs = d.get("references") or []
        keys = {"config", "name", "policy"}
        if not isinstance(refs, (list, tuple)) or not all(
            isinstance(r, dict) and set(r) == keys and isinstance(r["config"], str) and isinstance(r["policy"], dict)
            for r in refs
        ):
            raise ParameterError(
                f"{source}: references must be a list of mappings "
                f"{{config: NAME, name: LABEL, policy: {{type: ...}}}}, got {refs!r}"
            )
        return cls(tuple(configs), tuple(int(v) for v in seeds), n, tuple(refs), str(d.get("notes", "")))

    @classmethod
    def load(cls, path: str | Path) -> SweepConfig:
        return cls.from_dict(read_yaml(path), source=str(path))


def _is_entry(c: Any) -> bool:
    return isinstance(c, str) or (
        isinstance(c, dict) and isinstance(c.get("config"), str) and isinstance(c.get("name"), str)
    )


def sweep_entry(c: str | dict[str, Any]) -> tuple[str, str, dict[str, Any]]:
    """A sweep's config entry as (the config's name or path, the method's name, the keys it replaces)."""
    if isinstance(c, str):
        return c, Path(c).stem, {}
    changes = {k: v for k, v in c.items() if k not in ("config", "name")}
    return c["config"], c["name"], changes


def load_experiments(directory: Path | None = None, only: Sequence[str] | None = None) -> list[Experiment]:
    """Every experiment in ``directory`` (default: the shipped thesis configs; sorted), or those named in
    ``only``."""
    directory = shipped_configs("thesis") if directory is None else directory
    exps = []
    for path in sorted(Path(directory).glob("*.yaml")):
        exps.append(Experiment.from_dict(read_yaml(path), source=path.name))
    if not exps:
        raise ParameterError(f"no experiment configs (*.yaml) in {directory}")
    if only:
        known = {e.name for e in exps}
        missing = set(only) - known
        if missing:
            raise ParameterError(f"unknown experiment(s) {sorted(missing)}; known: {sorted(known)}")
        exps = [e for e in exps if e.name in set(only)]
    return exps


def load_train_config(path: str | Path) -> TrainConfig:
    """The training config at ``path``."""
    path = Path(path)
    if not path.exists():
        raise ParameterError(f"no config file at {path}")
    return TrainConfig.from_dict(read_yaml(path), source=path.name)
