"""Episodes as animations: a plant behind its shield beside the same plant without it, one pushing agent.

:func:`side_by_side_episode` runs an actor twice from the same seed, once on
the shielded env and once on the bare one, renders both (the envs'
``rgb_array`` frames) every few steps, and puts the two frames side by side
under a label bar (which run, its violating steps so far, the frame's number: so that no two frames are
the same, which GIF writers would merge). :func:`write_animation`
writes the frames as a GIF with Pillow (a dependency of Matplotlib, so always
installed) or as an MP4 with imageio and its FFmpeg wheel (the ``video``
extra: ``pip install "shieldgym[video]"``).

``shieldgym demo --video DIR`` writes one such file per plant, with the
plant's shipped backup-shield verify config and its bang-bang agent
(:func:`plant_videos`).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from safe_envs.base import plant_of
from safe_envs.errors import ParameterError

__all__ = ["FORMATS", "FPS", "bang_bang", "side_by_side_episode", "write_animation", "plant_videos", "frame_count"]

#: the file formats :func:`write_animation` writes
FORMATS = ("gif", "mp4")

#: frames per second of the animations
FPS = 15

#: the height of the label bar above each pair of frames (pixels)
BAR = 28

Frame = npt.NDArray[np.uint8]


def bang_bang(space: gym.spaces.Box, hold_steps: int, seed: int) -> Callable[[Any], Any]:
    """An actor that sends, for each input, one of its two bounds, redrawn every ``hold_steps`` steps (the
    verify's ``bang_bang`` agent); the same ``seed`` gives the same actions."""
    rng = np.random.default_rng(seed)
    low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    steps = itertools.count()
    action = low

    def act(_: Any) -> Any:
        nonlocal action
        if next(steps) % hold_steps == 0:
            action = np.where(rng.random(low.shape) < 0.5, low, high)
        return action.astype(space.dtype)

    return act


def frame_count(steps: int, every: int) -> int:
    """The frames of an episode of ``steps`` steps rendered every ``every`` steps: the first state and one
    frame after every ``every``-th step."""
    return 1 + steps // every


def _episode_frames(
    env: gym.Env, actor: Callable[[Any], Any], steps: int, every: int, seed: int
) -> tuple[list[Frame], list[int]]:
    """The frames of one episode and the violating steps so far at each (an episode that ends early holds its
    last frame)."""
    obs, _ = env.reset(seed=seed)
    frames, counts, violations = [env.render()], [0], 0
    done = stepped = False  # (stepped: the env moved since the last frame)
    for k in range(1, steps + 1):
        if not done:
            obs, _, terminated, truncated, info = env.step(actor(obs))
            violations += float(info.get("cost", 0.0)) > 0.0
            done, stepped = terminated or truncated, True
        if k % every == 0:
            frames.append(env.render() if stepped else frames[-1])  # (the episode's last state, then held)
            counts.append(violations)
            stepped = False
    return [np.asarray(f, dtype=np.uint8) for f in frames], counts


def _label(frame: Frame, text: str) -> Frame:
    """``frame`` under a white bar holding ``text``."""
    from PIL import Image, ImageDraw, ImageFont

    bar = Image.new("RGB", (frame.shape[1], BAR), "white")
    ImageDraw.Draw(bar).text((8, 5), text, fill="black", font=ImageFont.load_default(size=15))
    return np.concatenate([np.asarray(bar), frame], axis=0)


def side_by_side_episode(
    runs: Sequence[tuple[Callable[[], gym.Env], Callable[[], Callable[[Any], Any]]]],
    steps: int,
    every: int,
    seed: int,
    labels: Sequence[str],
) -> list[Frame]:
    """The frames of one episode of ``steps`` steps of each run (an env factory and an actor factory: a fresh
    env and actor each), from the same ``seed``, side by side left to right; :func:`frame_count` frames."""
    if len(labels) != len(runs) or not runs:
        raise ParameterError(f"give one label per run: {len(runs)} runs, labels {list(labels)!r}")
    episodes = []
    for make_env, actor in runs:
        env = make_env()
        episodes.append(_episode_frames(env, actor(), steps, every, seed))
        env.close()
    out = []
    total = len(episodes[0][0])
    for k in range(total):
        halves = [
            _label(frames[k], f"{label}: {counts[k]} violating steps" + (f" (frame {k + 1}/{total})" if i == 0 else ""))
            for i, (label, (frames, counts)) in enumerate(zip(labels, episodes))
        ]
        out.append(np.concatenate(halves, axis=1))
    return out


def write_animation(path: str | Path, frames: Sequence[Frame], fps: int = FPS) -> Path:
    """Write ``frames`` (H, W, 3) uint8 as a GIF (Pillow) or an MP4 (imageio with FFmpeg), by ``path``'s
    suffix; returns the path."""
    path = Path(path)
    kind = path.suffix.lstrip(".").lower()
    if kind not in FORMATS:
        raise ParameterError(f"an animation is written as one of {list(FORMATS)}, got {path.name!r}")
    if not frames:
        raise ParameterError("an animation needs at least one frame")
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
        return path
    try:
        import imageio.v3 as iio
    except ImportError as e:
        raise ParameterError(
            'MP4 needs imageio with FFmpeg: pip install "shieldgym[video]" (or write a .gif, with Pillow)'
        ) from e
    # (FFmpeg's encoders want sides in multiples of 16, and imageio would resize: pad the edges instead)
    h, w = frames[0].shape[:2]
    pad = ((0, -h % 16), (0, -w % 16), (0, 0))
    iio.imwrite(path, np.stack([np.pad(f, pad, mode="edge") for f in frames]), fps=fps, codec="libx264")
    return path


def plant_videos(out: str | Path, fmt: str = "gif", frames: int = 60, seed: int = 0) -> list[Path]:
    """One animation per plant in ``out``: its shipped backup-shield verify config's env, episode length and
    bang-bang agent, behind the config's shield beside the bare env; ``frames`` frames after the first."""
    from training.configs import VerifyConfig, shipped_configs

    if fmt not in FORMATS:
        raise ParameterError(f"fmt must be one of {list(FORMATS)}, got {fmt!r}")
    if not isinstance(frames, int) or frames < 1:
        raise ParameterError(f"frames must be an integer >= 1, got {frames!r}")
    written = []
    for path in sorted(shipped_configs("verify").glob("*_backup.yaml")):
        cfg = VerifyConfig.load(path)

        def make_env(cfg: VerifyConfig = cfg) -> gym.Env:
            return gym.make(cfg.env_id, render_mode="rgb_array", **cfg.env_kwargs)

        probe = make_env()
        dt, space = plant_of(probe).dt, probe.action_space
        probe.close()
        assert isinstance(space, gym.spaces.Box)
        steps = max(1, round(cfg.episode_seconds / dt))
        every = max(1, math.ceil(steps / frames))
        agent = functools.partial(bang_bang, space, max(1, round(cfg.hold / dt)), seed)
        shielded = functools.partial(_shielded, make_env, cfg.shield)
        labels = (f"{cfg.shield['type']} shield", "no shield")
        pairs = side_by_side_episode([(shielded, agent), (make_env, agent)], steps, every, seed, labels)
        name = cfg.env_id.split("/")[-1]
        written.append(write_animation(Path(out) / f"{name}.{fmt}", pairs))
    return written


def _shielded(make_env: Callable[[], gym.Env], spec: dict[str, Any]) -> gym.Env:
    from training.builders import make_shield

    return make_shield(spec, make_env())
