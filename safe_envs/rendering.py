"""Tiny off-screen rendering helper: a matplotlib drawing function to an RGB array."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["render_figure", "frame_figure"]


def frame_figure(draw: Callable[[Any], None], size: tuple[int, int] = (400, 400)) -> Any:
    """The drawn Agg figure of ``draw(ax)``: one axes in a constrained layout, so that the title and the tick
    labels fit inside the canvas (a fixed axes box clipped them)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw(ax)
    ax.title.set_fontsize(8)
    ax.tick_params(labelsize=7)
    fig.canvas.draw()
    return fig


def render_figure(draw: Callable[[Any], None], size: tuple[int, int] = (400, 400)) -> npt.NDArray[np.uint8]:
    """Call ``draw(ax)`` on a fresh Agg figure and return the image, shape (H, W, 3), uint8."""
    fig = frame_figure(draw, size)
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def circle_patch(center: tuple[float, float], radius: float, color: str) -> Any:
    """An unfilled circle for plant drawings."""
    from matplotlib.patches import Circle

    return Circle(center, radius, fill=False, lw=3, color=color)
