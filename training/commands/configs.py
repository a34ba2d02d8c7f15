"""``shieldgym configs``: the shipped configs, listed, and copied to a folder to edit."""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path

import yaml

from safe_envs.errors import ParameterError
from training.configs import CONFIG_KINDS, shipped_configs
from training.report import format_table

__all__ = ["config_rows", "list_configs", "copy_configs"]

CONFIGS_HEADER = ("kind", "name", "what it is")


def _summary(path: Path, width: int = 90) -> str:
    """What a config runs: its ``title`` (the thesis's experiments), else the first sentence of its leading
    comment, cut at ``width`` characters."""
    data = yaml.safe_load(path.read_text()) or {}
    if isinstance(data, dict) and data.get("title"):
        text = str(data["title"])
    else:
        lines = []
        for line in path.read_text().splitlines():
            if not line.startswith("#"):
                break
            lines.append(line.lstrip("#").strip())
        text = " ".join(lines).split(". ")[0].rstrip(".") or path.stem
    return text if len(text) <= width else text[: width - 3].rstrip() + "..."


def config_rows(kinds: Sequence[str] = CONFIG_KINDS) -> list[list[str]]:
    """One row per shipped config of ``kinds``: its kind, its name (what the commands take) and summary."""
    return [
        [kind, path.stem, _summary(path)] for kind in kinds for path in sorted(shipped_configs(kind).glob("*.yaml"))
    ]


def list_configs(kinds: Sequence[str] = CONFIG_KINDS) -> int:
    """Print the shipped configs of ``kinds``."""
    print(format_table(CONFIGS_HEADER, config_rows(kinds)))
    print("\nuse a name as it is (shieldgym verify rwp_backup), or copy configs to edit: shieldgym configs --copy DIR")
    return 0


def copy_configs(to: Path, kinds: Sequence[str] = CONFIG_KINDS, names: Sequence[str] = ()) -> list[Path]:
    """Copy the shipped configs of ``kinds`` (those named in ``names``, or all) to ``to/<kind>/``; an
    existing file is not overwritten (:class:`ParameterError`). Returns the files written."""
    chosen = [(kind, p) for kind in kinds for p in sorted(shipped_configs(kind).glob("*.yaml"))]
    if names:
        known = {p.stem for _, p in chosen}
        missing = sorted(set(names) - known)
        if missing:
            raise ParameterError(f"no shipped config named {missing}; shipped: {sorted(known)}")
        chosen = [(k, p) for k, p in chosen if p.stem in set(names)]
    targets = [(p, Path(to) / kind / p.name) for kind, p in chosen]
    clash = [str(t) for _, t in targets if t.exists()]
    if clash:
        raise ParameterError(f"would overwrite {clash[:3]}{' ...' if len(clash) > 3 else ''}: choose another folder")
    for src, dst in targets:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    return [t for _, t in targets]
