"""The package as users install it: the wheel ships every config, and shieldgym installed from it in a fresh venv,
run outside the source tree, reproduces an experiment and finds shipped train and verify configs by name."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from safe_envs.errors import ParameterError
from training.configs import resolve_config, shipped_configs

ROOT = Path(__file__).resolve().parents[2]


def test_shipped_configs_are_found_by_name_and_a_wrong_name_lists_them() -> None:
    assert resolve_config("rwp_backup", "verify") == shipped_configs("verify") / "rwp_backup.yaml"
    assert resolve_config("furuta_ppo_backup.yaml", "train").is_file()
    with pytest.raises(ParameterError, match=r"\(did you mean 'rwp_backup'\?\); shipped: \[.*'rwp_backup'"):
        resolve_config("rwp_backupp", "verify")
    with pytest.raises(ParameterError, match=r"of that name; shipped"):  # (nothing close: no suggestion)
        resolve_config("qqqqqqqq", "verify")


@pytest.mark.slow
def test_the_wheel_ships_the_configs_and_reproduces_outside_the_source_tree(tmp_path: Path) -> None:
    wheels = tmp_path / "wheels"
    pip = [sys.executable, "-m", "pip"]
    subprocess.run([*pip, "wheel", str(ROOT), "--no-deps", "-q", "-w", str(wheels)], check=True, timeout=300)
    wheel = next(wheels.glob("shieldgym-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    for kind in ("thesis", "train", "verify", "sweep"):
        shipped = {p.name for p in (ROOT / "configs" / kind).glob("*.yaml")}
        assert {n.rsplit("/", 1)[-1] for n in names if n.startswith(f"shieldgym_configs/{kind}/")} == shipped
    assert {"safe_envs/py.typed", "shields/py.typed", "training/py.typed"} <= set(names)
    # A fresh venv with only the wheel installed in it; its dependencies (torch, SB3, ...) are this
    # environment's, reached through a path entry, which does not run this environment's editable finder.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = str(venv / "bin" / "python")
    where = "import sysconfig; print(sysconfig.get_paths()['purelib'])"
    site = Path(subprocess.run([python, "-c", where], capture_output=True, text=True, check=True).stdout.strip())
    deps = subprocess.run([sys.executable, "-c", where], capture_output=True, text=True, check=True).stdout.strip()
    (site / "dependencies.pth").write_text(deps + "\n")
    subprocess.run([*pip, "install", "--no-deps", "-q", "--target", str(site), str(wheel)], check=True, timeout=300)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = "import sys, training; from training.cli import main; print(training.__file__); sys.exit(main(sys.argv[1:]))"
    commands = {
        "reproduce": ["reproduce", "--only", "rwp-lqr", "--quick", "--no-progress", "--out", "rep"],
        "verify": ["verify", "rwp_backup", "--episodes", "8", "--no-progress", "--out", "ver"],
        "train": ["train", "rwp_ppo_noshield", "--timesteps", "64", "--no-progress", "--out", "run"],
    }
    for name, args in commands.items():
        run = subprocess.run([python, "-c", code, *args], cwd=tmp_path, env=env, capture_output=True, text=True)
        assert run.returncode == 0, (name, run.stderr[-2000:])
        assert run.stdout.splitlines()[0].startswith(str(site)), name  # the installed package, not the sources
    assert (tmp_path / "rep" / "reproduce.md").is_file() and (tmp_path / "run" / "model.zip").is_file()
    assert "violation rate" in (tmp_path / "ver" / "report.md").read_text()
