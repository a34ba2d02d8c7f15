"""Tiny off-screen rendering helper: a matplotlib drawing function to an RGB array."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["render_figure"]


def render_figure(draw: Callable[[Any], None], size: tuple[int, int] = (400, 400)) -> npt.NDArray[np.uint8]:
    """Call ``draw(ax)`` on a fresh Agg figure and return the image, shape (H, W, 3), uint8."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.05, 0.05, 0.9, 0.9))
    draw(ax)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return np.ascontiguousarray(rgba[..., :3])


def circle_patch(center: tuple[float, float], radius: float, color: str) -> Any:
    """An unfilled circle for plant drawings."""
    from matplotlib.patches import Circle

    return Circle(center, radius, fill=False, lw=3, color=color)
