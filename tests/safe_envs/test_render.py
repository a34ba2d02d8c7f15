"""Rendered frames fit their canvas: every title, label and tick label lies inside the image."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.rendering import frame_figure


@pytest.mark.parametrize("env_id", list(safe_envs.ENVS))
def test_the_rendered_frame_holds_all_its_text(env_id: str) -> None:
    env = gym.make(env_id, render_mode="rgb_array", initial_state="random")
    env.reset(seed=0)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (400, 400, 3)
    fig = frame_figure(env.unwrapped._draw)
    renderer = fig.canvas.get_renderer()
    W, H = fig.canvas.get_width_height()
    box = fig.axes[0].get_tightbbox(renderer)  # every drawn artist: title, labels, the ticks shown
    assert box.x0 >= -0.5 and box.y0 >= -0.5 and box.x1 <= W + 0.5 and box.y1 <= H + 0.5, (box, W, H)
