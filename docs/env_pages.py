"""One documentation page per registered env, written from the env class's docstring (Markdown already:
``## Description``, ``## Action Space``, ...) when the site is built, so the page cannot drift from the code."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import gymnasium as gym

import safe_envs
from safe_envs.registration import ENVS


def page(env_id: str) -> str:
    """The Markdown page of ``env_id``: its facts, then its class docstring (roles in MyST's syntax)."""
    entry = ENVS[env_id]
    cls = gym.envs.registration.load_env_creator(entry.entry_point)
    env = gym.make(env_id).unwrapped
    doc = re.sub(r":(\w+):`([^`]+)`", r"{\1}`\2`", inspect.getdoc(cls) or "")
    summary, _, body = doc.partition("\n")
    facts = [
        "| | |",
        "|---|---|",
        f"| `gym.make` id | `{env_id}` |",
        f"| class | `{entry.entry_point.replace(':', '.')}` |",
        f"| thesis section | {entry.section} |",
        f"| safety limit | {entry.limit} |",
        f"| state, action dimensions | {env.model.n}, {env.action_space.shape[0]} |",
        f"| control period | {env.dt:g} s |",
        f"| episode | {entry.max_episode_steps} steps |",
        f"| vector env | `gym.make_vec('{env_id}', N, vectorization_mode='vector_entry_point')` |",
    ]
    env.close()
    return "\n".join([f"# {env_id.split('/')[-1]}", "", summary, "", *facts, "", body.strip(), ""])


def write_pages(folder: Path) -> list[Path]:
    """Every env's page and their index (``index.md``) in ``folder``; the files written."""
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for env_id in ENVS:
        name = env_id.split("/")[-1]
        (folder / f"{name}.md").write_text(page(env_id))
        names.append(name)
    index = ["# Environment reference", "", f"The {len(names)} plants of `safe_envs` {safe_envs.__version__}:", ""]
    index += ["```{toctree}", ":maxdepth: 1", "", *names, "```", ""]
    (folder / "index.md").write_text("\n".join(index))
    return [folder / f"{n}.md" for n in names] + [folder / "index.md"]
