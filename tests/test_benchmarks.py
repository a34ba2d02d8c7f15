"""The throughput benchmark runs (its numbers are for the README, not for a test: machines are noisy)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "vector_throughput.py"


@pytest.mark.slow
def test_vector_throughput_prints_a_ratio_to_cartpole_for_each_case() -> None:
    args = ["--n", "1", "3", "--rounds", "1", "--seconds", "0.01", "--envs", "safe_envs/AdaptiveCruise-v0"]
    out = subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=300, check=True)
    rows = [line for line in out.stdout.splitlines() if line.startswith(("CartPole", "AdaptiveCruise"))]
    cases = [["CartPole-v1", "no"], ["AdaptiveCruise-v0", "no"], ["AdaptiveCruise-v0", "thesis"]]
    cases.append(["AdaptiveCruise-v0", "backup"])
    assert [r.split()[:2] for r in rows] == cases
    for row in rows:
        ratios = [float(r) for r in re.findall(r"\(\s*([0-9.]+)x\)", row)]
        assert len(ratios) == 2 and all(r > 0 for r in ratios)
