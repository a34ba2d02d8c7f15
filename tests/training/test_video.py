"""Animations: `shieldgym demo --video DIR` writes one decodable file per plant, with the frames it should."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import safe_envs
from safe_envs.errors import ParameterError
from shields import BackupShield
from training.cli import main
from training.configs import VerifyConfig, shipped_configs
from training.video import BAR, bang_bang, frame_count, side_by_side_episode, write_animation


@pytest.mark.slow  # (every plant's backup shield compiled and run for one verify episode: about a minute)
def test_demo_writes_one_animation_per_plant_with_the_expected_frame_count(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    frames = 2
    assert main(["demo", "--seconds", "0.01", "--video", str(tmp_path), "--frames", str(frames)]) == 0
    assert f"saved in {tmp_path}" in capsys.readouterr().out
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == sorted(f"{env_id.split('/')[-1]}.gif" for env_id in safe_envs.ENVS)
    for path in sorted(shipped_configs("verify").glob("*_backup.yaml")):
        cfg = VerifyConfig.load(path)
        dt = gym.make(cfg.env_id).unwrapped.dt
        steps = round(cfg.episode_seconds / dt)
        expected = 1 + steps // math.ceil(steps / frames)
        with Image.open(tmp_path / f"{cfg.env_id.split('/')[-1]}.gif") as gif:
            assert gif.n_frames == expected, cfg.env_id
            gif.seek(gif.n_frames - 1)
            assert gif.size == (800, 400 + BAR)  # (two 400 x 400 renders side by side, under their labels)


def test_side_by_side_holds_the_last_frame_of_an_episode_that_ends_early() -> None:
    """The unshielded reaction wheel falls past its limit and terminates; its half keeps its last frame while
    the shielded half goes on, so both halves have the same frames."""

    def make_env() -> gym.Env:
        return gym.make("safe_envs/ReactionWheelPendulum-v0", render_mode="rgb_array", initial_state="random")

    space = make_env().action_space
    agent = lambda: bang_bang(space, 20, 0)  # noqa: E731
    runs = [(lambda: BackupShield(make_env()), agent), (make_env, agent)]
    pairs = side_by_side_episode(runs, 400, 100, 0, ("backup shield", "no shield"))
    assert len(pairs) == frame_count(400, 100) == 5
    assert all(p.shape == (400 + BAR, 800, 3) and p.dtype == np.uint8 for p in pairs)
    right = [p[BAR:, 400:] for p in pairs]
    left = [p[BAR:, :400] for p in pairs]
    assert np.array_equal(right[-1], right[-2])  # (ended: held)
    assert not np.array_equal(left[-1], left[-2])  # (shielded: still running)


def test_bang_bang_repeats_with_its_seed_and_holds_its_action() -> None:
    space = gym.spaces.Box(-1.0, 1.0, shape=(2,))
    a, b = bang_bang(space, 3, 7), bang_bang(space, 3, 7)
    seq_a, seq_b = [a(None) for _ in range(9)], [b(None) for _ in range(9)]
    assert all(np.array_equal(x, y) for x, y in zip(seq_a, seq_b))
    assert all(np.array_equal(seq_a[3 * k], seq_a[3 * k + j]) for k in range(3) for j in (1, 2))
    assert all(set(np.abs(x).tolist()) == {1.0} for x in seq_a)


def test_write_animation_names_what_it_can_write(tmp_path: Path) -> None:
    frame = np.zeros((10, 12, 3), dtype=np.uint8)
    with pytest.raises(ParameterError, match=r"\['gif', 'mp4'\]"):
        write_animation(tmp_path / "a.avi", [frame])
    with pytest.raises(ParameterError, match="at least one frame"):
        write_animation(tmp_path / "a.gif", [])


def test_mp4_is_decodable_with_its_frames(tmp_path: Path) -> None:
    iio = pytest.importorskip("imageio.v3")
    pytest.importorskip("imageio_ffmpeg")
    frames = [np.full((21, 31, 3), 40 * k, dtype=np.uint8) for k in range(5)]
    path = write_animation(tmp_path / "a.mp4", frames)
    back = iio.imread(path)
    assert back.shape == (5, 32, 32, 3)  # (padded to multiples of 16 for FFmpeg's encoders)


@pytest.mark.slow  # (a tiny training run behind the backup shield, then four rendered episodes)
def test_compare_video_writes_an_episode_per_dynamics(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from .test_reliability import TINY, _config

    path = _config(tmp_path, TINY, "tiny_backup", shield={"type": "backup"})
    run = tmp_path / "run"
    assert main(["train", str(path), "--out", str(run), "--no-progress"]) == 0
    assert main(["compare", str(run), "--episodes", "1", "--video", "--no-progress"]) == 0
    assert "episode_nominal.gif, episode_perturbed.gif" in capsys.readouterr().out
    steps = 500  # (0.5 s episodes of 1 ms periods)
    for dyn in ("nominal", "perturbed"):
        with Image.open(run / "compare" / f"episode_{dyn}.gif") as gif:
            assert gif.n_frames == frame_count(steps, math.ceil(steps / 60))
