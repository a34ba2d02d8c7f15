"""Typed configs from YAML mappings: the env section and strict keys, once for every config kind."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from safe_envs.errors import ParameterError

__all__ = ["config_fields"]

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
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    bad = set(raw) - names
    if bad:
        valid = sorted(names - {"env_id", "env_kwargs"} | {"env"})
        raise ParameterError(f"{source}: unknown keys {sorted(bad)}; valid keys are {valid}")
    return raw
