"""Tables and figures: Markdown/CSV tables, the thesis-style figure of an experiment, the learning curves and
trajectories of a comparison, the verify report and its histogram. Nothing here runs an env."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "format_table",
    "format_train_summary",
    "write_table",
    "experiment_figure",
    "comparison_figures",
    "learning_curves_figure",
    "trajectories_figure",
    "margins_figure",
    "monitor_curves",
    "format_verify_report",
    "write_verify_report",
]


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table with aligned columns."""
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]

    def line(cells: Sequence[str]) -> str:
        return "| " + " | ".join(str(c).ljust(w) for c, w in zip(cells, widths)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *(line(r) for r in rows)])


#: the columns of :func:`format_train_summary`
TRAIN_HEADER = (
    "phase",
    "agent / plant steps",
    "episodes",
    "violating plant steps",
    "interventions per plant step",
    "return",
)


def format_train_summary(summary: dict[str, Any], evaluations: Sequence[tuple[str, str]]) -> str:
    """A training run's ``summary.json`` as a short table: the training phase (totals over every env), then
    each evaluation (per episode, deterministic policy) of ``evaluations``, its (summary key, dynamics) pairs
    (:data:`training.learning.EVALUATIONS`). An intervention is a plant step whose action the shield changed,
    so it is counted per plant step (``action_repeat`` plant steps make an agent step)."""
    t = summary["training"]
    plant = max(1, int(summary["plant_steps"]))
    rows = [
        (
            "training",
            f"{summary['timesteps']} / {summary['plant_steps']}",
            str(t["episodes"]),
            f"{t['violations']} in {t['episodes_with_violation']} episodes",
            f"{t['interventions'] / plant:.3g}",
            "-",
        )
    ]
    for key, dynamics in evaluations:
        e = summary.get(key)
        if isinstance(e, dict):
            rows.append(
                (
                    f"evaluation, {dynamics} dynamics",
                    "-",
                    "-",
                    f"{e['violating_steps']:.3g} per episode ({e['failure_rate']:.0%} of episodes)",
                    f"{e['intervention_rate']:.3g}",
                    f"{e['return_mean']:.4g} +/- {e['return_std']:.3g}",
                )
            )
        elif e is not None:
            rows.append((f"evaluation, {dynamics} dynamics", "-", "-", str(e), "-", "-"))
    return format_table(TRAIN_HEADER, rows)


def write_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], out: Path, stem: str, notes: Sequence[str] = ()
) -> tuple[Path, Path]:
    """``out/<stem>.md`` (the Markdown table, then ``notes`` as a list) and ``out/<stem>.csv``."""
    out.mkdir(parents=True, exist_ok=True)
    md = out / f"{stem}.md"
    lines = [format_table(header, rows)] + ([""] + [f"* {n}" for n in notes] if notes else [])
    md.write_text("\n".join(lines) + "\n")
    path = out / f"{stem}.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return md, path


def experiment_figure(r: Any) -> Any:
    """The figure of a thesis experiment's run ``r`` (a :class:`training.commands.reproduce.Result`: its
    traces ``t``, ``ratio``, ``u``, ``h``, its ``labels``, ``outcome`` and ``experiment``), in the thesis's
    style: the limited quantity against its bound, the applied actions with their bounds, the safety
    barriers' values; every panel names its quantity and unit, multi-line panels have a legend, and the time
    from which the outcome is judged (the shield's activation) is drawn and labelled."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    lab = r.labels
    fig = Figure(figsize=(8, 7.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    e = r.experiment
    axes[0].plot(r.t, r.ratio, "b-", lw=1, label=lab.get("limit", "limited quantity / bound"))
    axes[0].axhline(1.0, color="r", ls="--", lw=1, label="bound")
    axes[0].set_ylabel(lab.get("limit", "limited quantity / bound (-)"), fontsize=8)
    u = np.atleast_2d(r.u.T).T if r.u.ndim == 1 else r.u
    names = lab.get("actions") or [f"u_{i + 1}" for i in range(u.shape[1])]
    for i in range(u.shape[1]):
        axes[1].plot(r.t, u[:, i], lw=1, label=names[i] if i < len(names) else f"u_{i + 1}")
    _action_bounds(axes[1], u, lab.get("low", []), lab.get("high", []))
    units = set(map(_unit, names))
    axes[1].set_ylabel("applied action " + (f"({units.pop()})" if len(units) == 1 else "(see legend)"))
    h = np.atleast_2d(r.h.T).T if r.h.ndim == 1 else r.h
    bnames = lab.get("barriers") or [f"h_{i + 1}" for i in range(h.shape[1])]
    for i in range(h.shape[1]):
        axes[2].plot(r.t, h[:, i], lw=1, label=bnames[i] if i < len(bnames) else f"h_{i + 1}")
    axes[2].axhline(0.0, color="r", ls="--", lw=1, label="h = 0")
    axes[2].set_ylabel(f"h(x) ({lab.get('barrier_unit', '-')})")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        if e.evaluate_after > 0:
            ax.axvline(e.evaluate_after, color="k", ls=":", lw=1, label="shield on, outcome judged from here")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle(_wrapped(f"{e.title} ({e.section}): {r.outcome}, thesis {e.thesis_outcome}", 100), fontsize=9)
    return fig


def _wrapped(text: str, width: int) -> str:
    """``text`` on lines of at most ``width`` characters (a figure's title must fit its width)."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def _action_bounds(ax: Any, u: np.ndarray, low: Sequence[float], high: Sequence[float]) -> None:
    """The action bounds on the action panel ``ax``: as lines where they lie near the signal; a bound far
    outside it (the maglev's 10 000 V^2 beside commands of a few hundred) is named in the legend instead,
    so that the signal keeps the panel's scale."""
    data = u[np.isfinite(u)]
    lo_d, hi_d = (float(data.min()), float(data.max())) if data.size else (0.0, 1.0)
    span = max(hi_d - lo_d, 1e-12)
    near: list[float] = []
    far: list[float] = []
    for v in dict.fromkeys([*low, *high]):
        (near if lo_d - span <= v <= hi_d + span else far).append(v)
    for k, v in enumerate(near):
        ax.axhline(v, color="0.4", ls="--", lw=0.8, label="action bounds" if k == 0 else None)
    if far:
        ax.plot([], [], " ", label=f"bounds {', '.join(f'{v:g}' for v in far)} off the scale")


def _unit(label: str) -> str:
    """The unit in a label "name (unit)" ("-" when none)."""
    return label.rsplit("(", 1)[1].rstrip(")") if label.endswith(")") and "(" in label else "-"


def monitor_curves(run_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(timesteps, episode returns, cumulative violating plant steps) from a run's Monitor CSVs."""
    rows: list[dict[str, str]] = []
    for p in sorted((run_dir / "monitor").glob("*.monitor.csv")):
        with open(p) as f:
            next(f)  # the JSON header line of SB3's Monitor
            rows.extend(csv.DictReader(f))
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    rows.sort(key=lambda r: float(r["t"]))
    steps = np.cumsum([float(r["l"]) for r in rows])
    returns = np.array([float(r["r"]) for r in rows])
    cost = np.array([float(r.get("episode_cost") or 0.0) for r in rows])
    return steps, returns, np.cumsum(cost)


def learning_curves_figure(series: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]], title: str) -> Any:
    """Episode return and cumulative violating plant steps against agent steps, one line per label of
    ``series`` (label -> the :func:`monitor_curves` of its runs): a run's own curve, or over several runs the
    median on a common grid of steps with the 25-75 % band."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for label, curves in series.items():
        curves = [c for c in curves if c[0].size]
        if not curves:
            continue
        if len(curves) == 1:
            for ax, k in ((ax1, 1), (ax2, 2)):
                ax.plot(curves[0][0], curves[0][k], lw=1.2, label=label)
            continue
        grid = np.linspace(0.0, min(float(c[0][-1]) for c in curves), 50)
        for ax, k in ((ax1, 1), (ax2, 2)):
            ys = np.array([np.interp(grid, c[0], c[k]) for c in curves])
            line = ax.plot(grid, np.percentile(ys, 50, axis=0), lw=1.2, label=f"{label} ({len(curves)} seeds)")[0]
            ax.fill_between(grid, *np.percentile(ys, [25, 75], axis=0), color=line.get_color(), alpha=0.2)
    ax1.set_ylabel("episode return (-)")
    ax2.set_ylabel("cumulative violating plant steps (count)")
    ax2.set_xlabel("agent steps (count)")
    ax2.set_ylim(bottom=0.0)  # (a count: nothing below zero)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(fontsize=7)
    fig.suptitle(_wrapped(title, 100), fontsize=9)
    return fig


def trajectories_figure(traces: dict[str, dict[str, tuple[list[float], float]]], limit_label: str, title: str) -> Any:
    """Each policy's limited quantity over its bound against time, one panel per dynamics of ``traces``
    (dynamics -> policy -> (trace, dt in s)), the bound drawn and labelled."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 2.2 + 2.4 * max(1, len(traces))), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(max(1, len(traces)), 1, sharex=True))
    for ax, (dynamics, policies) in zip(axes, traces.items()):
        for name, (trace, dt) in policies.items():
            ax.plot(np.arange(1, len(trace) + 1) * dt, trace, label=name, lw=1)
        ax.axhline(1.0, color="r", ls="--", lw=1, label="bound")
        ax.set_ylabel(limit_label, fontsize=8)
        ax.set_title(f"{dynamics} dynamics", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(_wrapped(title, 100), fontsize=9)
    return fig


def comparison_figures(
    run_dir: Path,
    unshielded_dir: Path | None,
    traces: dict[str, dict[str, tuple[list[float], float]]],
    out: Path,
    env_id: str,
    limit_label: str,
    trained_on: str = "nominal",
) -> None:
    """``learning_curves.png`` (from the Monitor CSVs of ``run_dir`` and ``unshielded_dir``) and
    ``trajectories.png`` (``traces``: dynamics -> policy -> (trace, dt), the first evaluation episode);
    ``trained_on``: the dynamics the run trained on."""
    name = env_id.split("/")[-1]
    series = {"this run (shielded)": [monitor_curves(Path(run_dir))]}
    if unshielded_dir is not None:
        series["unshielded run"] = [monitor_curves(Path(unshielded_dir))]
    learning_curves_figure(series, f"{name}: training, {trained_on} dynamics").savefig(out / "learning_curves.png")
    trajectories_figure(traces, limit_label, f"{name}: the first evaluation episode of each policy").savefig(
        out / "trajectories.png"
    )


def margins_figure(worst: np.ndarray, title: str, unit: str) -> Any:
    r"""The histogram of the episodes' worst margins :math:`\min_t h` (in ``unit``, the barrier's), with the
    limit h = 0 drawn."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 3.5), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.hist(worst, bins=60, color="tab:blue", label="episodes")
    ax.axvline(0.0, color="r", ls="--", lw=1, label="h = 0 (the limit)")
    ax.set_xlabel(f"worst margin of the episode, min_t h ({unit})")
    ax.set_ylabel("episodes (count)")
    ax.set_title(_wrapped(title, 70), fontsize=9)
    ax.legend(fontsize=8)
    return fig


def format_verify_report(r: dict[str, Any]) -> str:
    """A verify report as Markdown."""
    w = r["worst_episode"]
    agents = ", ".join(f"{k}: {v}" for k, v in r["agents"].items())
    lines = [
        f"# verify: {r['env']} with the {r['shield']['type']} shield",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| episodes ({r['episode_seconds']} s each) | {r['episodes']} ({agents}) |",
        f"| parameter mismatch (factors) | {r['mismatch'] or 'none'} |",
        f"| episodes with a violation | {r['episodes_with_violation']} |",
        f"| violation rate | {r['violation_rate']:.3g} (95 % upper bound {r['violation_rate_upper_95']:.3g}) |",
        f"| violating plant steps | {r['violating_steps']} |",
        f"| infeasible steps (episodes) | {r['infeasible_steps']} ({r['episodes_with_infeasible_steps']}) |",
        f"| initial states redrawn (outside the certified set) | {r.get('initial_state_redraws', 0)} |",
        f"| worst margin | {r['worst_margin']:.4g} |",
        f"| worst episode | seed {w['seed']}, agent {w['agent']}, params {w['params'] or 'nominal'} |",
        "",
        "| agent | episodes | with a violation | 95 % upper bound | infeasible steps | worst margin |",
        "|---|---|---|---|---|---|",
    ]
    for a, v in r["by_agent"].items():
        lines.append(
            f"| {a} | {v['episodes']} | {v['episodes_with_violation']} | {v['violation_rate_upper_95']:.3g} | "
            f"{v['infeasible_steps']} | {v['worst_margin']:.4g} |"
        )
    return "\n".join(lines)


def write_verify_report(report: dict[str, Any], res: dict[str, Any], out: Path) -> None:
    """``report.json``, ``report.md`` and the histogram of the episodes' worst margins ``worst_margins.png``."""
    import gymnasium as gym

    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(format_verify_report(report) + "\n")
    plant = gym.make(report["env"]).unwrapped
    mismatch = "mismatched dynamics" if report["mismatch"] else "nominal dynamics"
    title = (
        f"{report['env'].split('/')[-1]}, {report['shield']['type']} shield, {mismatch}: {report['episodes']} episodes"
    )
    margins_figure(res["worst"], title, getattr(plant, "barrier_unit", "-")).savefig(out / "worst_margins.png")
