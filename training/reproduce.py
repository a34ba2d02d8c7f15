"""``shieldgym reproduce``: every thesis experiment, end to end, with its table and figures.

One YAML file per experiment in ``configs/thesis/``: the env and its
arguments, the nominal law, the shield, the horizon and the thesis's outcome.
Each run records, after the shield's activation time, the peak of the limited
quantity over its bound (``limit_ratio``: at most 1 is safe) and the worst
barrier value. The outcome is "violated" when the peak ratio exceeds
``1 + 1e-6`` (the quantity passed its bound by more than one part in a
million), else "held".

A row agrees when our outcome is the thesis's (and its extra checks pass). A
config may record a ``finding``: a documented case where our simulation does
not reproduce the thesis, with the outcome we observe; such a row is reported
as a finding and does not fail the command. Any other disagreement makes the
command exit non-zero.
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import yaml

import safe_envs  # noqa: F401  (registers the envs)
from safe_envs.cruise_common import headway_barrier, v_h
from safe_envs.errors import ParameterError
from shields import ClfCbfQP
from shields.errors import ShieldInfeasibleWarning
from shields.registry import SHIELDS
from training.configs import build, config_fields, shipped_configs
from training.policies.base import NominalPolicy
from training.policies.cruise import ClfCbfPolicy, SmithPIPolicy, smith_state_fn, smith_state_fn_batch
from training.policies.lqr import LQRPolicy
from training.policies.model_free import PedalLowerLevel
from training.policies.smc import MaglevSMCPolicy

__all__ = [
    "Experiment",
    "Result",
    "load_experiments",
    "run_experiment",
    "reproduce",
    "make_shield",
    "shield_kwargs",
    "CONFIG_DIR",
]

Array = npt.NDArray[np.float64]
CONFIG_DIR = shipped_configs("thesis")
VIOLATION_TOL = 1e-6
OUTCOMES = ("held", "violated")


@dataclass(frozen=True)
class Experiment:
    """One thesis experiment (a YAML file of ``configs/thesis``)."""

    name: str
    title: str
    section: str
    env_id: str
    policy: dict[str, Any]
    horizon: float  # s
    thesis_outcome: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    shield: dict[str, Any] | None = None
    quick_horizon: float | None = None  # s, for tests
    evaluate_after: float = 0.0  # s, when the outcome starts to count (the shield's activation)
    checks: tuple[str, ...] = ()  # extra checks: "comfort" (|a_h*| <= 2), "tracks_cruise"
    finding: str | None = None  # why our outcome differs from the thesis's, if it does
    finding_outcome: str | None = None
    notes: str = ""

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "") -> Experiment:
        raw = config_fields(cls, d, source)
        for key in ("thesis_outcome", "finding_outcome"):
            if raw.get(key) is not None and raw[key] not in OUTCOMES:
                raise ParameterError(f"{source}: {key} must be one of {list(OUTCOMES)}, got {raw[key]!r}")
        if (raw.get("finding") is None) != (raw.get("finding_outcome") is None):
            raise ParameterError(f"{source}: 'finding' and 'finding_outcome' go together")
        raw["checks"] = tuple(raw.get("checks") or ())
        try:
            return cls(**raw)
        except TypeError as e:
            raise ParameterError(f"{source}: {e}") from e

    @property
    def expected_outcome(self) -> str:
        return self.finding_outcome or self.thesis_outcome


def load_experiments(directory: Path = CONFIG_DIR, only: Sequence[str] | None = None) -> list[Experiment]:
    """Every experiment in ``directory`` (sorted), or those named in ``only``."""
    exps = []
    for path in sorted(Path(directory).glob("*.yaml")):
        with open(path) as f:
            exps.append(Experiment.from_dict(yaml.safe_load(f), source=path.name))
    if not exps:
        raise ParameterError(f"no experiment configs (*.yaml) in {directory}")
    if only:
        known = {e.name for e in exps}
        missing = set(only) - known
        if missing:
            raise ParameterError(f"unknown experiment(s) {sorted(missing)}; known: {sorted(known)}")
        exps = [e for e in exps if e.name in set(only)]
    return exps


# ---------------------------------------------------------------- building
def _make_policy(spec: dict[str, Any], env: gym.Env) -> tuple[NominalPolicy, Any]:
    """The nominal law of a config, and an optional extra (the ACC lower level)."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ParameterError(f"a policy must be a mapping with a 'type' (one of {list(POLICY_TYPES)}), got {spec!r}")
    spec = dict(spec)
    kind = spec.pop("type")
    base = env.unwrapped
    what = f"{kind} policy"
    if kind == "lqr":
        return build(LQRPolicy, spec, what), None
    if kind == "maglev_smc":
        return build(MaglevSMCPolicy, spec, what, base.reference_derivatives, base.dt), None
    if kind == "smith_pi":
        return build(SmithPIPolicy, spec, what, base.model, base.dt, base.nominal_delay_steps), None
    if kind == "clf_cbf_delay":
        if "throttle_range" in spec:
            spec["throttle_range"] = tuple(spec["throttle_range"])
        args = (base.model, base.dt, base.nominal_delay_steps, base.scenario.cruise_speed)
        return build(ClfCbfPolicy, spec, what, *args), None
    if kind in ("acc_upper", "acc_upper_lower"):
        lower_kw = spec.pop("lower", {}) if kind == "acc_upper_lower" else None
        lower = None if lower_kw is None else build(PedalLowerLevel, lower_kw, "lower level", base.dt)
        return build(_AccUpper, spec, what, base), lower
    raise ParameterError(f"unknown policy type {kind!r}; valid types are {list(POLICY_TYPES)}")


#: the nominal laws a config's ``policy: {type: ...}`` names
POLICY_TYPES = ("lqr", "maglev_smc", "smith_pi", "clf_cbf_delay", "acc_upper", "acc_upper_lower")


class _AccUpper(NominalPolicy):
    """Application 2's upper level (6.68)-(6.72): the CLF-CBF QP with drag feedback and comfort bounds."""

    def __init__(
        self, env: Any, c_v: float = 5.0, gamma: float = 1.0, p_delta: float = 100.0, comfort: float = 2.0
    ) -> None:
        p = env.nominal_params.vehicle() if hasattr(env.nominal_params, "vehicle") else env.nominal_params
        self.p, self.n = p, env.model.n
        vc = env.scenario.cruise_speed
        self.qp = ClfCbfQP(
            env.model,
            (v_h - vc) ** 2,
            [headway_barrier(p.time_headway)],
            c_v=c_v,
            gamma=gamma,
            H=2 * np.diag([1.0, p_delta]),
            F=lambda x: -2 * np.stack([self.drag(x), np.zeros_like(self.drag(x))], axis=-1),
            input_bounds=lambda x: (-comfort + self.drag(x), comfort + self.drag(x)),
        )

    #: the QP has no memory: one instance serves a batch of envs (act_batch)
    stateless_batch = True

    def drag(self, x: Array) -> Any:
        """F_r / M_h (m/s^2) at the state x (n,) or states (B, n)."""
        return self.p.drag(x[..., 0]) / self.p.mass

    def act(self, obs: Array) -> Array:
        return self.qp(obs[: self.n])

    def act_batch(self, obs: Array) -> Array:
        return self.qp.solve_batch(obs[:, : self.n])[0]

    def desired_acceleration(self, obs: Array, u: Array) -> float:
        """a_h* = u - F_r / M_h (6.68)."""
        return float(u[0] - self.drag(obs[: self.n]))


def shield_kwargs(spec: dict[str, Any], env: Any) -> dict[str, Any]:
    """Shield keyword arguments from a config's shield section (without ``type``).

    ``env`` is the env to shield, a scalar env or a native vector env (for
    :class:`shields.VectorShield`). ``model: linear`` uses the env's linearization
    (the thesis's pendulum CBFs); ``state: smith`` feeds the shield the
    Smith-predicted state (``CruiseDelay-v0``).
    """
    from safe_envs.vector import SafeControlVectorEnv

    vector = isinstance(getattr(env, "unwrapped", env), SafeControlVectorEnv)
    base = env.unwrapped.template if vector else env.unwrapped
    kw = dict(spec)
    model = kw.pop("model", "nominal")
    if model == "linear":
        kw["model"] = base.linear_model
    elif model != "nominal":
        raise ParameterError(f"shield model must be 'nominal' or 'linear', got {model!r}")
    state = kw.pop("state", "measured")
    if state == "smith":
        if vector:
            kw["state_fn"] = smith_state_fn_batch(env.unwrapped)
        else:
            kw["state_fn"] = smith_state_fn(env)
    elif state != "measured":
        raise ParameterError(f"shield state must be 'measured' or 'smith', got {state!r}")
    return kw


def make_shield(spec: dict[str, Any], env: gym.Env) -> gym.Env:
    """The shield of a config's shield section around ``env``."""
    kw = dict(spec)
    kind = kw.pop("type")
    if kind not in SHIELDS:
        raise ParameterError(f"unknown shield type {kind!r}; valid types are {sorted(SHIELDS)}")
    return SHIELDS[kind](env, **shield_kwargs(kw, env))


def make_vector_shield(spec: dict[str, Any], venv: Any, **kwargs: Any) -> Any:
    """The :class:`shields.VectorShield` of a config's shield section around a native vector env."""
    from shields import VectorShield

    kw = dict(spec)
    kind = kw.pop("type")
    return VectorShield(venv, kind, **kwargs, **shield_kwargs(kw, venv))


def _make_env(exp: Experiment) -> gym.Env:
    env = gym.make(exp.env_id, max_episode_steps=None, **exp.env_kwargs).unwrapped
    return make_shield(exp.shield, env) if exp.shield else env


# ---------------------------------------------------------------- running
@dataclass
class Result:
    """One run: its traces and outcome."""

    experiment: Experiment
    t: Array
    ratio: Array
    u: Array
    h: Array
    outcome: str
    peak_ratio: float
    worst_margin: float
    checks: dict[str, bool]
    infeasible_steps: int
    labels: dict[str, Any] = field(default_factory=dict)  # the plant's names and units, bounds (figures)
    tracking_rmse: float = math.nan  # root mean square of the env's tracking error after evaluate_after
    intervention_rate: float = math.nan  # fraction of the steps after evaluate_after the shield changed
    mean_correction: float = math.nan  # mean correction norm over those interventions (action units)

    @property
    def agrees(self) -> bool:
        return self.outcome == self.experiment.thesis_outcome and all(self.checks.values())

    @property
    def status(self) -> str:
        if self.agrees:
            return "yes"
        if self.experiment.finding and self.outcome == self.experiment.finding_outcome:
            return "no (documented finding)"
        return "NO"

    @property
    def ok(self) -> bool:
        return self.status != "NO"


def run_experiment(exp: Experiment, quick: bool = False) -> Result:
    """Run one experiment (its quick horizon with ``quick``) and judge the outcome."""
    env = _make_env(exp)
    base = env.unwrapped
    policy, lower = _make_policy(exp.policy, env)
    horizon = exp.quick_horizon if (quick and exp.quick_horizon) else exp.horizon
    steps = int(round(horizon / base.dt))
    obs, info = env.reset(seed=0)
    policy.reset()
    if lower is not None:
        lower.reset()
    ts, ratios, us, hs, accel, speeds, errors, corrections = [], [], [], [], [], [], [], []
    infeasible = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShieldInfeasibleWarning)
        for _ in range(steps):
            u, _ = policy.predict(obs)
            if lower is not None:
                a_ref = policy.desired_acceleration(obs, u)
                accel.append(a_ref)
                u = lower(float(obs[base.model.n]), a_ref)
            elif isinstance(policy, _AccUpper):
                accel.append(policy.desired_acceleration(obs, u))
            obs, _, terminated, _, info = env.step(u)
            shield = info.get("shield")
            if shield is not None:
                u = shield["action_out"]
                infeasible += int(not shield["feasible"])
                corrections.append(float(shield["correction_norm"]) if shield["intervened"] else 0.0)
            ts.append(base.t)
            errors.append(base.tracking_error())
            ratios.append(base.limit_ratio())
            us.append(np.clip(np.asarray(u, dtype=float).reshape(-1), base.action_space.low, base.action_space.high))
            hs.append(info["h"])
            speeds.append(float(info["state"][0]))
            if terminated:
                break
    t, ratio, h = np.array(ts), np.array(ratios), np.array(hs)
    after = t >= exp.evaluate_after - 1e-12
    peak = float(np.max(ratio[after])) if after.any() else math.nan
    worst = float(np.min(h[after])) if after.any() else math.nan
    outcome = "violated" if (peak > 1 + VIOLATION_TOL or len(t) < steps) else "held"
    checks: dict[str, bool] = {}
    if "comfort" in exp.checks:
        checks["comfort"] = bool(np.max(np.abs(accel)) <= 2.0 + 1e-9)
    if "tracks_cruise" in exp.checks:
        checks["tracks_cruise"] = bool(max(speeds) >= 0.95 * base.scenario.cruise_speed)
    err = np.array(errors)[after]
    corr = np.array(corrections)[after] if corrections else np.zeros(0)
    touched = corr[corr > 0.0]
    labels = {
        "limit": base.limit_label,
        "actions": list(base.action_labels or base.model.input_names),
        "barriers": [b.name for b in base.barriers],
        "barrier_unit": base.barrier_unit,
        "low": base.action_space.low.tolist(),
        "high": base.action_space.high.tolist(),
    }
    return Result(
        exp, t, ratio, np.array(us), h, outcome, peak, worst, checks, infeasible, labels,
        tracking_rmse=float(np.sqrt(np.mean(err**2))) if err.size else math.nan,
        intervention_rate=float(touched.size / corr.size) if corr.size else math.nan,
        mean_correction=float(touched.mean()) if touched.size else 0.0,
    )  # fmt: skip


# ---------------------------------------------------------------- reporting
TABLE_HEADER = ("experiment", "dynamics", "thesis", "ours", "peak / bound", "worst h", "infeasible steps", "agrees")


def table_rows(results: Sequence[Result]) -> list[list[str]]:
    rows = []
    for r in results:
        e = r.experiment
        dyn = "real" if e.env_kwargs.get("dynamics") == "perturbed" else "nominal"
        extra = "".join(f", {k} {'ok' if v else 'FAILED'}" for k, v in r.checks.items())
        rows.append(
            [
                e.name,
                dyn,
                e.thesis_outcome,
                r.outcome + extra,
                f"{r.peak_ratio:.4f}",
                f"{r.worst_margin:.3g}",
                str(r.infeasible_steps),
                r.status,
            ]
        )
    return rows


def write_tables(results: Sequence[Result], out: Path) -> tuple[Path, Path]:
    from training.cli import format_table

    out.mkdir(parents=True, exist_ok=True)
    rows = table_rows(results)
    md = out / "reproduce.md"
    lines = [format_table(TABLE_HEADER, rows), ""]
    for r in results:
        if r.experiment.finding:
            lines.append(f"* **{r.experiment.name}**: {r.experiment.finding.strip()}")
    md.write_text("\n".join(lines) + "\n")
    path = out / "reproduce.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TABLE_HEADER)
        w.writerows(rows)
    return md, path


def plot_result(r: Result, path: Path) -> None:
    """Save :func:`result_figure` of ``r`` at ``path``."""
    result_figure(r).savefig(path)


def result_figure(r: Result) -> Any:
    """Figure in the thesis's style: the limited quantity against its bound, the applied actions with their
    bounds, the safety barriers' values; every panel names its quantity and unit, multi-line panels have a
    legend, and the time from which the outcome is judged (the shield's activation) is drawn and labelled."""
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
    for k, (lo, hi) in enumerate(zip(lab.get("low", []), lab.get("high", []))):
        for v in (lo, hi):
            axes[1].axhline(v, color="0.4", ls="--", lw=0.8, label="action bounds" if k == 0 and v == lo else None)
    axes[1].set_ylabel("applied action" + (f" ({_unit(names[0])})" if len(set(map(_unit, names))) == 1 else ""))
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
    fig.suptitle(f"{e.title} ({e.section}): {r.outcome}, thesis {e.thesis_outcome}", fontsize=9)
    return fig


def _unit(label: str) -> str:
    """The unit in a label "name (unit)" ("-" when none)."""
    return label.rsplit("(", 1)[1].rstrip(")") if label.endswith(")") and "(" in label else "-"


def _plant_steps(exp: Experiment, quick: bool) -> float:
    """The integration steps an experiment takes (horizon / dt x substeps): the workers start with the
    longest, so that none is left alone at the end."""
    import inspect

    params = inspect.signature(gym.envs.registration.load_env_creator(gym.spec(exp.env_id).entry_point)).parameters

    def arg(name: str, fallback: float) -> float:
        default = params[name].default if name in params else fallback
        return float(exp.env_kwargs.get(name, default))

    horizon = exp.quick_horizon if (quick and exp.quick_horizon) else exp.horizon
    return horizon / arg("dt", 1.0) * arg("substeps", 1.0)


def _run_and_plot(exp: Experiment, quick: bool, out: Path) -> Result:
    """One experiment and its figure (a worker's job)."""
    r = run_experiment(exp, quick=quick)
    plot_result(r, out / f"{exp.name}.png")
    return r


def reproduce(
    only: Sequence[str] | None = None,
    out: Path = Path("results/reproduce"),
    quick: bool = False,
    progress: bool = True,
    config_dir: Path = CONFIG_DIR,
    workers: int | None = None,
) -> int:
    """Run the experiments, print and write the table and figures; 0 when every row agrees (or is a finding).

    ``workers`` processes run the experiments side by side (default: one per core); each experiment is the
    same computation wherever it runs, and the table keeps the configs' order.
    """
    import os
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from multiprocessing import get_context

    from tqdm import tqdm

    from training.cli import format_table

    exps = load_experiments(config_dir, only=only)
    n = min(len(exps), workers or os.cpu_count() or 1)
    out.mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(exps), desc="experiments", unit="exp", disable=not progress)
    results: list[Result | None] = [None] * len(exps)
    if n <= 1:
        for i, exp in enumerate(exps):
            bar.set_postfix_str(exp.name)
            results[i] = _run_and_plot(exp, quick, out)
            bar.update()
    else:
        with ProcessPoolExecutor(n, mp_context=get_context("spawn")) as pool:
            longest_first = sorted(range(len(exps)), key=lambda i: -_plant_steps(exps[i], quick))
            jobs = {pool.submit(_run_and_plot, exps[i], quick, out): i for i in longest_first}
            for job in as_completed(jobs):
                results[jobs[job]] = job.result()
                bar.set_postfix_str(exps[jobs[job]].name)
                bar.update()
    bar.close()
    done = [r for r in results if r is not None]
    md, csv_path = write_tables(done, out)
    print(format_table(TABLE_HEADER, table_rows(done)))
    print(f"\ntable: {md}, {csv_path}; figures: {out}/<experiment>.png")
    failed = [r.experiment.name for r in done if not r.ok]
    if failed:
        print(f"disagreeing with the thesis: {failed}")
        return 1
    return 0
