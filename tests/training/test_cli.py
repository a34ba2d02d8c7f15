"""The command line as a user first meets it: every help page, and the env list."""

from __future__ import annotations

import pytest

from safe_envs.registration import ENVS
from training.cli import build_parser, main

COMMANDS = ("envs", "reproduce", "train", "compare", "verify", "demo")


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
