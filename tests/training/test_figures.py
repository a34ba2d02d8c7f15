"""Every figure kind (reproduce, compare, verify, sweep) is readable: no text outside the figure, a unit on
every axis, a label on every line (or the style of a labelled one), a title that names the env."""

from __future__ import annotations

import re

import matplotlib.text
import matplotlib.transforms
import numpy as np
import pytest

from training.commands.reproduce import result_figure, run_experiment
from training.configs import load_experiments
from training.report import learning_curves_figure, margins_figure, trajectories_figure

UNIT = re.compile(r"\([^()]+\)$")


def check_readable(fig, env: str) -> None:  # type: ignore[no-untyped-def]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    drawn = [ax.get_tightbbox(renderer) for ax in fig.axes]  # (every drawn artist of the axes: ticks in view)
    texts = [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text().strip()]
    for t in [*texts, *drawn]:
        box = t if isinstance(t, matplotlib.transforms.Bbox) else t.get_window_extent(renderer)
        if not isinstance(t, matplotlib.transforms.Bbox) and t in _ticklabels(fig):
            continue  # (tick labels, drawn or not, are in their axes' tight box)
        inside = box.x0 >= -1 and box.y0 >= -1 and box.x1 <= width + 1 and box.y1 <= height + 1
        what = "an axes' ticks or labels" if isinstance(t, matplotlib.transforms.Bbox) else f"text {t.get_text()!r}"
        assert inside, f"{what} at {box.bounds} outside the {width} x {height} figure"
    titles = [fig._suptitle.get_text() if fig._suptitle else ""] + [ax.get_title() for ax in fig.axes]
    assert any(env in title for title in titles), titles
    for ax in fig.axes:
        assert UNIT.search(ax.get_ylabel()), f"y label {ax.get_ylabel()!r} has no unit"
        # an x axis is labelled with its unit, or shares its x with an axes whose label says it
        xs = [a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)]
        assert any(UNIT.search(x) for x in xs), f"x labels {xs!r}: none with a unit"
        assert not ax.get_xlabel() or UNIT.search(ax.get_xlabel()), f"x label {ax.get_xlabel()!r} has no unit"
        labelled = {(ln.get_color(), ln.get_linestyle()) for ln in ax.get_lines() if not ln.get_label().startswith("_")}
        for ln in ax.get_lines():
            if ln.get_label().startswith("_") and len(ln.get_xdata()):
                assert (ln.get_color(), ln.get_linestyle()) in labelled, f"an unlabelled line on {ax.get_ylabel()!r}"


def _ticklabels(fig) -> set:  # type: ignore[no-untyped-def]
    return {t for ax in fig.axes for t in [*ax.get_xticklabels(which="both"), *ax.get_yticklabels(which="both")]}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["acc2-upper-lower", "maglev-ecbf-real", "rwp-lqr-cbf"])
def test_reproduce_figures_are_readable(name: str) -> None:
    exp = load_experiments(only=[name])[0]
    r = run_experiment(exp, quick=True)
    fig = result_figure(r)
    check_readable(fig, exp.title)
    if name.startswith("maglev"):  # (its 10 000 V^2 bound is off the scale and named, the signal keeps the panel)
        ax = fig.axes[1]
        assert ax.get_ylim()[1] < 5_000
        assert any("off the scale" in t.get_text() for t in ax.get_legend().get_texts())


def _curve(rng: np.random.Generator, n: int = 40):  # type: ignore[no-untyped-def]
    steps = np.cumsum(rng.integers(50, 200, size=n)).astype(float)
    return steps, rng.normal(-100, 20, size=n), np.cumsum(rng.integers(0, 3, size=n)).astype(float)


def test_compare_figures_are_readable() -> None:
    rng = np.random.default_rng(0)
    curves = {"this run (shielded)": [_curve(rng)], "unshielded run": [_curve(rng)]}
    fig = learning_curves_figure(curves, "ReactionWheelPendulum-v0: training, perturbed dynamics")
    check_readable(fig, "ReactionWheelPendulum-v0")
    assert fig.axes[1].get_ylim()[0] == 0.0  # (cumulative violations: a count, nothing below zero)
    traces = {
        dyn: {name: (list(rng.uniform(0, 1.2, size=300)), 0.001) for name in ("learned + shield", "nominal law")}
        for dyn in ("nominal", "perturbed")
    }
    fig = trajectories_figure(traces, "|alpha| / alpha_max (-)", "ReactionWheelPendulum-v0: the first episode")
    check_readable(fig, "ReactionWheelPendulum-v0")
    assert [ax.get_title() for ax in fig.axes] == ["nominal dynamics", "perturbed dynamics"]


def test_verify_figure_is_readable() -> None:
    worst = np.random.default_rng(1).normal(0.05, 0.02, size=2000)
    fig = margins_figure(worst, "FurutaPendulum-v0, backup shield, nominal dynamics: 2000 episodes", "rad^2")
    check_readable(fig, "FurutaPendulum-v0")
    assert fig.axes[0].get_xlabel().endswith("(rad^2)")


def test_sweep_figure_is_readable() -> None:
    rng = np.random.default_rng(2)
    series = {method: [_curve(rng) for _ in range(5)] for method in ("rwp_ppo_backup", "rwp_ppo_residual")}
    fig = learning_curves_figure(series, "ReactionWheelPendulum-v0: learning curves, median over seeds")
    check_readable(fig, "ReactionWheelPendulum-v0")
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels == ["rwp_ppo_backup (5 seeds)", "rwp_ppo_residual (5 seeds)"]


def test_the_check_finds_a_clipped_title_and_a_missing_unit() -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3, 2))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], label="x")
    ax.set_ylabel("speed")
    ax.set_title("Maglev-v0 " + "a very long title " * 6)
    with pytest.raises(AssertionError, match="outside"):
        check_readable(fig, "Maglev-v0")
    fig.set_layout_engine("constrained")
    ax.set_title("Maglev-v0")
    with pytest.raises(AssertionError, match="no unit"):
        check_readable(fig, "Maglev-v0")
