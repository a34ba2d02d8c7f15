"""The command line as a user first meets it: every help page, and the env list."""

from __future__ import annotations

from pathlib import Path

import pytest

from safe_envs.registration import ENVS
from training.cli import build_parser, main

COMMANDS = ("envs", "configs", "reproduce", "train", "compare", "verify", "sweep", "demo")


@pytest.mark.parametrize("argv", [["--help"]] + [[c, "--help"] for c in COMMANDS])
def test_every_help_page_prints(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    """argparse formats help strings with %: a bare '%' in one broke `shieldgym --help` with a TypeError."""
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(argv)
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: shieldgym")
    if argv == ["--help"]:
        assert all(c in out for c in COMMANDS) and "95 % upper" in out


def test_envs_lists_every_registered_plant(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    assert all(e in out for e in ENVS)


def test_configs_lists_every_shipped_config_by_the_name_the_commands_take(capsys: pytest.CaptureFixture[str]) -> None:
    from training.configs import resolve_config, shipped_configs

    assert main(["configs"]) == 0
    out = capsys.readouterr().out
    for kind in ("thesis", "train", "verify", "sweep"):
        for path in shipped_configs(kind).glob("*.yaml"):
            assert f"| {path.stem} " in out
            assert resolve_config(path.stem, kind) == path


def test_configs_copy_writes_the_named_configs_and_never_overwrites(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from training.configs import shipped_configs

    assert main(["configs", "--copy", str(tmp_path), "rwp_backup", "rwp-lqr-cbf"]) == 0
    copied = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.yaml"))
    assert copied == ["thesis/rwp-lqr-cbf.yaml", "verify/rwp_backup.yaml"]
    assert (tmp_path / "verify" / "rwp_backup.yaml").read_text() == (
        shipped_configs("verify") / "rwp_backup.yaml"
    ).read_text()
    assert main(["configs", "--copy", str(tmp_path), "rwp_backup"]) == 2
    assert "would overwrite" in capsys.readouterr().err
    assert main(["configs", "--copy", str(tmp_path / "new"), "no_such_config"]) == 2
    assert "no shipped config named ['no_such_config']" in capsys.readouterr().err
