"""From a config to the objects it describes: the plant, the nominal law, the shield, the vector env.

Every command builds through these functions, so a config section means the
same thing everywhere and its unknown keys fail the same way
(:class:`safe_envs.errors.ParameterError`, naming the valid keys):

* :func:`make_policy`: a ``policy: {type: ..., ...}`` section (one of :data:`POLICY_TYPES`);
* :func:`make_shield`, :func:`make_vector_shield`: a ``shield: {type: ..., ...}`` section around a
  scalar env or a native vector env;
* :func:`plant_factory`, :func:`make_vec_env`, :func:`learned_env`: a :class:`TrainConfig`'s plant, its
  training (or evaluation) VecEnv, and its evaluation env under given dynamics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.base import check_param_names, plant_of
from safe_envs.errors import ParameterError
from safe_envs.registration import env_spec
from safe_envs.vector import SafeControlVectorEnv, make_vector_env
from shields import VectorShield
from shields.registry import SHIELDS
from training.configs import Experiment, TrainConfig, build
from training.policies.base import NominalPolicy, policy_actor
from training.policies.cruise import (
    AccUpperLevel,
    ClfCbfPolicy,
    SmithPIPolicy,
    smith_state_fn,
    smith_state_fn_batch,
)
from training.policies.lqr import LQRPolicy
from training.policies.model_free import PedalLowerLevel
from training.policies.smc import MaglevSMCPolicy
from training.sb3.native_vec import NativeVecEnv
from training.sb3.residual import LawBatch, ResidualAction
from training.sb3.wrappers import make_training_env

__all__ = [
    "POLICY_TYPES",
    "make_policy",
    "shield_kwargs",
    "make_shield",
    "make_vector_shield",
    "shielded",
    "shield_factory",
    "experiment_env",
    "plant_factory",
    "make_vec_env",
    "law_actor",
    "residual_factory",
    "with_dynamics",
    "learned_env",
    "baseline_env",
]


# ------------------------------------------------------------------ nominal laws
def _lqr(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    return build(LQRPolicy, spec, what), None


def _lqr_design(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    """``lqr_design: {Q, R, model, reference_states}``: the continuous-time LQR (E.1)-(E.5) with the weights
    ``Q`` (a matrix, or its diagonal) and ``R`` on the linearization at the origin of the nominal model
    (``model: nominal``, the thesis's design) or of the plant's own model (``model: plant``, its true
    dynamics: a redesign with the true dynamics known, the reference of a residual policy under mismatch)."""
    kw = dict(spec)
    which = kw.pop("model", "nominal")
    if which not in ("nominal", "plant"):
        raise ParameterError(f"{what}: model must be 'nominal' or 'plant', got {which!r}")
    model = base.model if which == "nominal" else base.true_model
    if "Q" not in kw or "R" not in kw:
        raise ParameterError(f"{what}: needs the weights Q and R (matrices, or their diagonals)")
    Q, R = (np.atleast_1d(np.asarray(kw.pop(k), dtype=np.float64)) for k in ("Q", "R"))
    Q, R = (np.diag(w) if w.ndim == 1 else w for w in (Q, R))
    if (
        Q.shape != (model.n, model.n)
        or R.shape != (model.m, model.m)
        or not (np.isfinite(Q).all() and np.isfinite(R).all())
    ):
        raise ParameterError(
            f"{what}: Q must be {model.n}x{model.n} and R {model.m}x{model.m}, got {Q.shape}, {R.shape}"
        )
    A, B = model.linearize(np.zeros(model.n))
    return build(LQRPolicy.from_weights, {**kw, "A": A, "B": B, "Q": Q, "R": R}, what), None


def _maglev_smc(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    return build(MaglevSMCPolicy, spec, what, base.reference_derivatives, base.dt), None


def _smith_pi(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    return build(SmithPIPolicy, spec, what, base.model, base.dt, base.nominal_delay_steps), None


def _clf_cbf_delay(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    if "throttle_range" in spec:
        spec["throttle_range"] = tuple(spec["throttle_range"])
    args = (base.model, base.dt, base.nominal_delay_steps, base.scenario.cruise_speed)
    return build(ClfCbfPolicy, spec, what, *args), None


def _acc_upper(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    return build(AccUpperLevel, spec, what, base), None


def _acc_upper_lower(spec: dict[str, Any], base: Any, what: str) -> tuple[NominalPolicy, Any]:
    lower = build(PedalLowerLevel, spec.pop("lower", {}), "lower level", base.dt)
    return build(AccUpperLevel, spec, what, base), lower


#: a config's ``policy: {type: ...}`` -> its builder (spec without ``type``, the unwrapped env, a name for errors)
POLICY_BUILDERS: dict[str, Callable[[dict[str, Any], Any, str], tuple[NominalPolicy, Any]]] = {
    "lqr": _lqr,
    "lqr_design": _lqr_design,
    "maglev_smc": _maglev_smc,
    "smith_pi": _smith_pi,
    "clf_cbf_delay": _clf_cbf_delay,
    "acc_upper": _acc_upper,
    "acc_upper_lower": _acc_upper_lower,
}
#: the nominal laws a config's ``policy: {type: ...}`` names
POLICY_TYPES = tuple(POLICY_BUILDERS)


def make_policy(spec: dict[str, Any], env: gym.Env) -> tuple[NominalPolicy, Any]:
    """The nominal law of a config's ``policy`` section for ``env``, and its lower level (the ACC's pedal
    controller, ``acc_upper_lower``) or None. Unknown types and keys raise :class:`ParameterError`."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ParameterError(f"a policy must be a mapping with a 'type' (one of {list(POLICY_TYPES)}), got {spec!r}")
    spec = dict(spec)
    kind = spec.pop("type")
    if kind not in POLICY_BUILDERS:
        raise ParameterError(f"unknown policy type {kind!r}; valid types are {list(POLICY_TYPES)}")
    return POLICY_BUILDERS[kind](spec, env.unwrapped, f"{kind} policy")


# ------------------------------------------------------------------ shields
def shield_kwargs(spec: dict[str, Any], env: Any) -> dict[str, Any]:
    """Shield keyword arguments from a config's shield section (without ``type``).

    ``env`` is the env to shield, a scalar env or a native vector env (for
    :class:`shields.VectorShield`). ``model: linear`` uses the env's linearization
    (the thesis's pendulum CBFs); ``state: smith`` feeds the shield the
    Smith-predicted state (``CruiseDelay-v0``).
    """
    vector = isinstance(getattr(env, "unwrapped", env), SafeControlVectorEnv)
    base = env.unwrapped.template if vector else env.unwrapped
    kw = dict(spec)
    model = kw.pop("model", "nominal")
    if model == "linear":
        kw["model"] = base.linear_model
    elif model != "nominal":
        raise ParameterError(f"shield model must be 'nominal' or 'linear', got {model!r}")
    state = kw.pop("state", "measured")
    if state == "smith":
        kw["state_fn"] = smith_state_fn_batch(env.unwrapped) if vector else smith_state_fn(env)
    elif state != "measured":
        raise ParameterError(f"shield state must be 'measured' or 'smith', got {state!r}")
    return kw


def make_shield(spec: dict[str, Any], env: gym.Env) -> gym.Env:
    """The shield of a config's shield section around ``env``."""
    kw = dict(spec)
    kind = kw.pop("type")
    if kind not in SHIELDS:
        raise ParameterError(f"unknown shield type {kind!r}; valid types are {sorted(SHIELDS)}")
    return SHIELDS[kind](env, **shield_kwargs(kw, env))


def shielded(env: gym.Env, **spec: Any) -> gym.Env:
    """``env`` behind the shield of a config's shield section given as keywords: the same keys as the
    project's configs (``type``, ``gains``, ``barriers``, ``model: linear``, ``state: smith``, ...), for
    rl-zoo3's ``env_wrapper``::

        env_wrapper:
          - training.builders.shielded: {type: ecbf, gains: [2000, 100], barriers: linear_pair}
    """
    if "type" not in spec:
        raise ParameterError(f"a shield section needs a 'type' (one of {sorted(SHIELDS)}), got keys {sorted(spec)}")
    return make_shield(spec, env)


def make_vector_shield(spec: dict[str, Any], venv: Any, **kwargs: Any) -> VectorShield:
    """The :class:`shields.VectorShield` of a config's shield section around a native vector env."""
    kw = dict(spec)
    kind = kw.pop("type")
    return VectorShield(venv, kind, **kwargs, **shield_kwargs(kw, venv))


def shield_factory(spec: dict[str, Any] | None) -> Callable[[gym.Env], gym.Env] | None:
    """A function env -> shielded env from a shield section, or None without one."""
    if not spec:
        return None
    return lambda env: make_shield(spec, env)


def experiment_env(exp: Experiment) -> gym.Env:
    """A thesis experiment's env (no time limit), shielded when the experiment has a shield."""
    env = gym.make(exp.env_id, max_episode_steps=None, **exp.env_kwargs).unwrapped
    return make_shield(exp.shield, env) if exp.shield else env


# ------------------------------------------------------------------ residual policies
def law_actor(cfg: TrainConfig, env: Any) -> policy_actor:
    """The config's nominal law (``baseline``) for ``env`` (a scalar env, or a native vector env's template)
    as an actor with its lower level."""
    if not cfg.baseline:
        raise ParameterError("the config has no 'baseline: {policy: ...}' section (the nominal law)")
    return policy_actor(*make_policy(cfg.baseline["policy"], env))


def residual_factory(cfg: TrainConfig) -> Callable[[gym.Env], gym.Env] | None:
    """A function env -> :class:`ResidualAction` on the config's law, or None without ``residual``."""
    spec = cfg.residual_spec
    if spec is None:
        return None
    return lambda env: ResidualAction(env, law_actor(cfg, env), spec.scale)


# ------------------------------------------------------------------ training envs
def plant_factory(cfg: TrainConfig) -> Callable[[], gym.Env]:
    """A function that makes the config's plant, with its episode length (``max_episode_seconds``)."""

    def make() -> gym.Env:
        env = gym.make(cfg.env_id, **dict(cfg.env_kwargs))
        if cfg.max_episode_seconds is not None:
            base = plant_of(env)
            env = gym.wrappers.TimeLimit(base, max_episode_steps=int(round(cfg.max_episode_seconds / base.dt)))
        return env

    return make


def make_vec_env(cfg: TrainConfig, monitor_dir: Path | None = None, seed_offset: int = 0) -> VecEnv:
    """The training (or evaluation) VecEnv of a config, in the documented wrapper order."""
    if cfg.vec_env == "native":
        return _native_vec_env(cfg, monitor_dir, seed_offset)
    shield = shield_factory(cfg.shield)
    plant = plant_factory(cfg)
    residual = residual_factory(cfg)

    def thunk(i: int) -> Callable[[], gym.Env]:
        def make() -> gym.Env:
            mon = None if monitor_dir is None else monitor_dir / f"{i}.monitor.csv"
            env = make_training_env(plant, shield, cfg.action_repeat, cfg.intervention_penalty, mon, residual)
            env.reset(seed=cfg.seed + seed_offset + i)
            env.action_space.seed(cfg.seed + seed_offset + i)
            return env

        return make

    fns = [thunk(i) for i in range(cfg.n_envs)]
    return SubprocVecEnv(fns) if (cfg.vec_env == "subproc" and cfg.n_envs > 1) else DummyVecEnv(fns)


def _native_vec_env(cfg: TrainConfig, monitor_dir: Path | None, seed_offset: int) -> VecEnv:
    """``vec_env: native``: the plants' vector env and batched shield behind :class:`NativeVecEnv` and VecMonitor."""
    dt = plant_of(gym.make(cfg.env_id, **cfg.env_kwargs)).dt
    steps = None if cfg.max_episode_seconds is None else int(round(cfg.max_episode_seconds / dt))
    if steps is None:
        steps = env_spec(cfg.env_id).max_episode_steps
    # (max_episode_steps: the vector env tabulates its references and signals over an episode's periods;
    # NativeVecEnv ends the episodes, the vector env only steps rows)
    venv = make_vector_env(
        str(env_spec(cfg.env_id).entry_point),
        cfg.n_envs,
        autoreset_mode="disabled",
        max_episode_steps=steps,
        **cfg.env_kwargs,
    )
    shield = make_vector_shield(cfg.shield, venv) if cfg.shield else None
    spec = cfg.residual_spec
    law = None if spec is None else LawBatch(lambda: law_actor(cfg, venv.template), cfg.n_envs)
    env = NativeVecEnv(
        venv, shield, cfg.action_repeat, cfg.intervention_penalty, steps, law, None if spec is None else spec.scale
    )
    env.seed(cfg.seed + seed_offset)
    env.reset()
    mon = None if monitor_dir is None else str(monitor_dir / "native.monitor.csv")
    return VecMonitor(env, filename=mon, info_keywords=("episode_cost",))


# ------------------------------------------------------------------ evaluation envs
def with_dynamics(cfg: TrainConfig, dynamics: Any) -> TrainConfig:
    """The config with the plant's dynamics: ``"nominal"``, ``"perturbed"`` or ``(parameter, factor)``.

    A ``(parameter, factor)`` pair keeps the nominal dynamics and multiplies that
    plant parameter by ``factor`` (the shield and the nominal law keep the nominal model).
    """
    if isinstance(dynamics, str):
        return dataclasses.replace(cfg, env_kwargs={**cfg.env_kwargs, "dynamics": dynamics})
    name, factor = dynamics
    nominal = plant_of(gym.make(cfg.env_id, **cfg.env_kwargs)).nominal_params
    check_param_names(nominal, [name], "sweep parameter")
    params = {**dict(cfg.env_kwargs.get("params") or {}), name: float(getattr(nominal, name)) * float(factor)}
    return dataclasses.replace(cfg, env_kwargs={**cfg.env_kwargs, "dynamics": "nominal", "params": params})


def learned_env(cfg: TrainConfig, shielded: bool, dynamics: Any = "nominal") -> gym.Env:
    """The training wrapper stack of one env (no penalty, no monitor) under ``dynamics``, for evaluating a
    learned policy with or without the config's shield."""
    c = with_dynamics(cfg, dynamics)
    shield = shield_factory(c.shield) if shielded else None
    return make_training_env(plant_factory(c), shield, c.action_repeat, 0.0, None, residual_factory(c))


def baseline_env(cfg: TrainConfig, dynamics: Any, shielded: bool) -> tuple[gym.Env, NominalPolicy]:
    """The plant under ``dynamics`` (shielded with the config's shield if ``shielded``) and the config's
    nominal law (``baseline: {policy: ...}``)."""
    env = plant_factory(with_dynamics(cfg, dynamics))()
    if shielded and cfg.shield:
        env = make_shield(cfg.shield, env)
    policy, _ = make_policy(cfg.baseline["policy"], env)  # type: ignore[index]
    return env, policy
