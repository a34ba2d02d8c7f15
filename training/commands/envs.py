"""``shieldgym envs`` and ``shieldgym demo``: the registered plants, and one random episode on each."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
from tqdm import tqdm

import safe_envs
from safe_envs.base import plant_of
from training.report import format_table
from training.rollout import run_episode

__all__ = ["env_rows", "envs", "demo", "ENV_HEADER"]

ENV_HEADER = ("id", "state dim", "action dim", "safety limit", "dt (s)", "thesis section")
DEMO_HEADER = ("id", "steps", "time (s)", "steps with cost > 0", "min h", "terminated")


def env_rows() -> list[list[str]]:
    """One row per registered env: its id, dimensions, safety limit, control period and thesis section."""
    rows = []
    for env_id, entry in safe_envs.ENVS.items():
        env = plant_of(gym.make(env_id))
        rows.append(
            [env_id, str(env.model.n), str(env.action_space.shape[0]), entry.limit, f"{env.dt:g}", entry.section]
        )
        env.close()
    return rows


def _uniform(space: gym.Space) -> Callable[[Any], Any]:
    """An actor that samples ``space`` (uniform within the action bounds)."""
    return lambda _: space.sample()


def envs() -> int:
    """Print the table of the registered envs."""
    print(format_table(ENV_HEADER, env_rows()))
    return 0


def demo(seed: int = 0, seconds: float = 2.0, video: Path | None = None, fmt: str = "gif", frames: int = 60) -> int:
    """Print the envs, then run one uniform random-agent episode of ``seconds`` per env, unshielded, with
    its safety figures; with ``video``, write one animation per plant there (:func:`training.video.plant_videos`:
    ``frames`` frames after the first, as ``fmt``)."""
    print(format_table(ENV_HEADER, env_rows()))
    print()
    rows = []
    for env_id in tqdm(list(safe_envs.ENVS), desc="episodes", unit="env"):
        env = gym.make(env_id, initial_state="random")
        env.action_space.seed(seed)
        dt = plant_of(env).dt
        ep = run_episode(env, _uniform(env.action_space), round(seconds / dt), seed=seed)
        n = ep.steps
        min_h = float(ep.margin.min(initial=float("inf")))
        rows.append(
            [
                env_id,
                str(n),
                f"{n * dt:.2f}",
                str(int(ep.cost_steps.sum())),
                f"{min_h:.4g}",
                str(ep.terminated),
            ]
        )
    print(format_table(DEMO_HEADER, rows))
    print("\nA uniform random agent without a shield: violations are expected.")
    if video is not None:
        from training.video import plant_videos

        print(f"\nAnimations (backup shield beside none, bang-bang agent, {frames + 1} frames at most each)...")
        written = plant_videos(video, fmt, frames, seed)
        print(f"saved in {video} ({', '.join(p.name for p in written)})")
    return 0
