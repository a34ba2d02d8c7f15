"""The ``shieldgym`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from safe_envs.errors import ParameterError, ShieldgymError

__all__ = ["main", "build_parser"]


def cmd_envs(_: argparse.Namespace) -> int:
    from training.commands.envs import envs

    return envs()


def cmd_demo(args: argparse.Namespace) -> int:
    from training.commands.envs import demo

    return demo(args.seed, args.seconds, video=args.video, fmt=args.format, frames=args.frames)


def cmd_configs(args: argparse.Namespace) -> int:
    from training.commands.configs import copy_configs, list_configs
    from training.configs import CONFIG_KINDS

    kinds = args.kind or CONFIG_KINDS
    if args.copy is None:
        if args.names:
            raise ParameterError("config names choose what --copy copies: give --copy DIR")
        return list_configs(kinds)
    written = copy_configs(args.copy, kinds, args.names)
    print(f"copied {len(written)} config(s) to {args.copy}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from training.commands.reproduce import CONFIG_DIR, reproduce

    config_dir = CONFIG_DIR if args.config_dir is None else args.config_dir
    return reproduce(
        only=args.only, out=args.out, quick=args.quick, progress=not args.no_progress, config_dir=config_dir,
        workers=args.workers,
    )  # fmt: skip


def cmd_train(args: argparse.Namespace) -> int:
    from training.configs import load_train_config, resolve_config
    from training.learning import EVALUATIONS, resume, train
    from training.report import format_train_summary

    if (args.config is None) == (args.resume is None):
        raise ParameterError("give a config to train, or --resume RUN to continue a run (not both)")
    if args.resume is not None:
        if args.seed is not None or args.out is not None or args.overwrite:
            raise ParameterError(
                "--resume continues a run in its own folder with its own config: no --seed, --out, --overwrite"
            )
        out = args.resume
        summary = resume(out, args.timesteps, progress_bar=not args.no_progress)
    else:
        args.config = resolve_config(args.config, "train")
        cfg = load_train_config(args.config)
        changes = {k: v for k, v in (("seed", args.seed), ("n_timesteps", args.timesteps)) if v is not None}
        if changes:
            cfg = cfg.replace("the command line", **changes)
        out = args.out or Path("runs") / args.config.stem
        summary = train(cfg, out, progress_bar=not args.no_progress, overwrite=args.overwrite)
    print(format_train_summary(summary, EVALUATIONS))
    if summary["interrupted"]:
        print(
            f"interrupted at {summary['timesteps']} of {summary['budget']} timesteps; saved in {out}; continue with "
            f"shieldgym train --resume {out}",
            file=sys.stderr,
        )
        return 130
    print(f"saved in {out} (model.zip, summary.json, monitor/)")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from training.commands.compare import COMPARE_HEADER, compare, compare_dir, model_notice
    from training.report import format_table

    run = args.run.parent if args.run.suffix in (".yaml", ".yml") else args.run
    sweep = None
    if args.sweep:
        name, _, values = args.sweep.partition("=")
        try:
            sweep = (name, [float(v) for v in values.split(",")])
        except ValueError:
            sweep = None
        if not name or sweep is None or not sweep[1]:
            raise ParameterError(f"--sweep must be NAME=F1,F2,... (factors of a plant parameter), got {args.sweep!r}")
    out = compare_dir(run, args.out)
    rows = compare(
        run,
        episodes=args.episodes,
        out=out,
        unshielded_dir=args.unshielded,
        progress=not args.no_progress,
        sweep=sweep,
    )
    print(format_table(COMPARE_HEADER, rows))
    notice = model_notice(rows)
    if notice:
        print(notice)
    if args.video:
        from training.commands.compare import compare_videos

        written = compare_videos(run, out, args.format)
        print(f"animations (learned with the shield beside without): {', '.join(p.name for p in written)}")
    print(f"saved in {out}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    import json

    from training.commands.verify import replay, verify
    from training.configs import VerifyConfig, resolve_config
    from training.report import format_verify_report

    given = args.config  # (the name or path as typed: what the replay hint repeats)
    args.config = resolve_config(args.config, "verify")
    cfg = VerifyConfig.load(args.config)
    if args.agents:
        cfg = cfg.replace(str(args.config), agents=args.agents)
    if args.replay is not None:
        print(json.dumps(replay(cfg, args.replay), indent=2))
        return 0
    out = args.out or Path("results/verify") / args.config.stem
    from training.parallel import Backend

    backend = Backend(args.workers, ray=args.ray or args.address is not None, address=args.address)
    report = verify(cfg, episodes=args.episodes, out=out, progress=not args.no_progress, backend=backend)
    print(format_verify_report(report))
    agents = f" --agents {' '.join(args.agents)}" if args.agents else ""
    print(f"replay the worst episode: shieldgym verify {given}{agents} --replay {report['worst_episode']['seed']}")
    print(f"saved in {out}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from training.commands.sweep import SWEEP_HEADER, sweep
    from training.configs import resolve_config
    from training.report import format_table

    spec = resolve_config(args.spec, "sweep")
    out = args.out or Path("results/sweep") / spec.stem
    done = sweep(spec, out, address=args.address, timesteps=args.timesteps, tables_only=args.tables_only)
    for plant, rows in done.tables.items():
        print(f"\n## {plant}\n")
        print(format_table(SWEEP_HEADER, rows))
    trials = done.trials
    failed = [t for t in trials if t.error is not None]
    print(f"\n{len(trials) - len(failed)} of {len(trials)} trials finished; tables and curves in {out}")
    return 1 if failed else 0


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def _seed(text: str) -> int:
    """argparse type: a seed, an integer >= 0."""
    return _int_at_least(text, 0)


def _int_at_least(text: str, low: int) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}")
    return v


def _seconds(text: str) -> float:
    """argparse type: a positive finite number of seconds."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}") from None
    if not 0 < v < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="shieldgym",
        description="Safe control and safe RL with control barrier function shields (Chinelato, 2022).",
    )
    import safe_envs

    parser.add_argument("--version", action="version", version=f"shieldgym {safe_envs.__version__}")
    parser.add_argument(
        "--threads",
        type=_positive_int,
        default=None,
        metavar="N",
        help="threads of the batched rollouts (default: the CPUs given to this process, less those busy elsewhere)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("envs", help="list the registered environments and their safety limits")
    p.set_defaults(func=cmd_envs)
    p = sub.add_parser("configs", help="list the shipped configs, or copy them to a folder to edit")
    p.add_argument("names", nargs="*", metavar="NAME", help="with --copy: only these configs (default all)")
    p.add_argument("--kind", nargs="+", choices=("thesis", "train", "verify", "sweep"), help="only these kinds")
    p.add_argument("--copy", type=Path, default=None, metavar="DIR", help="copy the configs to DIR/<kind>/")
    p.set_defaults(func=cmd_configs)
    p = sub.add_parser("reproduce", help="run every thesis experiment; print and write the table and figures")
    p.add_argument("--only", nargs="+", metavar="NAME", help="run only these experiments (names of configs/thesis)")
    p.add_argument("--out", type=Path, default=Path("results/reproduce"), help="output folder (results/reproduce)")
    p.add_argument("--quick", action="store_true", help="shorter horizons where the outcome is the same")
    p.add_argument(
        "--config-dir", type=Path, default=None, help="experiment configs (default: the shipped thesis ones)"
    )
    p.add_argument("--workers", type=_positive_int, default=None, help="processes (default: one per core)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)
    p = sub.add_parser("train", help="train a Stable-Baselines3 agent with the shield active")
    p.add_argument(
        "config", type=Path, nargs="?", help="a training config: a path, or a shipped one's name (rwp_ppo_ecbf)"
    )
    p.add_argument("--seed", type=_seed, default=None, help="override the config's seed")
    p.add_argument(
        "--timesteps", type=_positive_int, default=None, help="override the config's n_timesteps (the budget)"
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/<config name>)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder (at the end)")
    p.add_argument("--resume", type=Path, default=None, metavar="RUN", help="continue the run in RUN to its budget")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("compare", help="nominal laws and learned policies, with and without the shield")
    p.add_argument("run", type=Path, help="a training run's folder (or its config.yaml)")
    p.add_argument("--episodes", type=_positive_int, default=5, help="episodes per policy and dynamics (default 5)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default <run>/compare)")
    p.add_argument("--unshielded", type=Path, default=None, help="a run trained without shield, for the curves")
    p.add_argument("--sweep", default=None, metavar="NAME=F1,F2", help="also a plant parameter times these factors")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--video", action="store_true", help="also animate an episode per dynamics, shielded beside not")
    p.add_argument("--format", choices=["gif", "mp4"], default="gif", help="animation format (mp4: the video extra)")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("verify", help="shielded episodes at once: violation rate, 95 %% upper bound")
    p.add_argument("config", type=Path, help="a verify config: a path, or a shipped one's name (rwp_backup)")
    p.add_argument("--episodes", type=_positive_int, default=None, help="override the config's number of episodes")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/verify/<config name>)")
    p.add_argument("--replay", type=_seed, default=None, metavar="SEED", help="replay one episode in the scalar env")
    p.add_argument(
        "--agents", nargs="+", default=None, help="override the config's agents (uniform, bang_bang, greedy, policy)"
    )
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=1,
        help="processes that run the batches (default 1; the report is the same)",
    )
    p.add_argument("--ray", action="store_true", help="run the batches on Ray workers (a local Ray by default)")
    p.add_argument("--address", default=None, help="with --ray: an existing Ray cluster (auto, ray://host:port)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_verify)
    p = sub.add_parser("sweep", help="training configs x seeds on Ray Tune: tables with 95 %% intervals, curves")
    p.add_argument("spec", type=Path, help="a sweep config: a path, or a shipped one's name (pendulums)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default results/sweep/<spec name>)")
    p.add_argument("--timesteps", type=_positive_int, default=None, help="every trial's budget (agent steps)")
    p.add_argument("--address", default=None, help="an existing Ray cluster (default: a local Ray)")
    p.add_argument(
        "--tables-only", action="store_true", help="no training: rewrite the tables from the run folders in --out"
    )
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("demo", help="list the envs, one random episode each (the reproduction is `reproduce`)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default 0)")
    p.add_argument("--seconds", type=_seconds, default=2.0, help="simulated seconds per episode (default 2)")
    p.add_argument(
        "--video", type=Path, default=None, metavar="DIR",
        help="also write one animation per plant to DIR: behind its backup shield beside unshielded, bang-bang agent",
    )  # fmt: skip
    p.add_argument("--format", choices=["gif", "mp4"], default="gif", help="animation format (mp4: the video extra)")
    p.add_argument("--frames", type=_positive_int, default=60, help="frames per animation after the first (default 60)")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command; a bad value, config or file is reported in one line (exit status 2), as argparse
    reports a bad option, and any other error with its traceback."""
    import yaml

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # (argparse's --help, 0, and its one-line usage errors, 2)
        return int(stop.code or 0)
    try:
        if args.threads is not None:
            from training.parallel import set_threads

            set_threads(args.threads)
        return int(args.func(args))
    except (ShieldgymError, OSError, yaml.YAMLError) as err:
        print(f"shieldgym {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
