"""Typed configs from YAML mappings: the env section and strict keys, once for every config kind."""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from safe_envs.errors import ParameterError, unknown_names

__all__ = ["config_fields", "build", "check_env_kwargs", "shipped_configs", "resolve_config"]

#: the kinds of shipped configs (subfolders of configs/)
CONFIG_KINDS = ("thesis", "train", "verify")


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
    raise ParameterError(f"no config file at {arg}, and no shipped {kind} config of that name; shipped: {names}")


T = TypeVar("T")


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
    import gymnasium as gym

    spec = gym.registry.get(env_id)
    if spec is None or not isinstance(spec.entry_point, str):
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
