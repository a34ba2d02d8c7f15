"""A process's share of the machine: the threads of its batched rollouts (docs/speed.md, "Under load")."""

from __future__ import annotations

import subprocess
import sys
import time

import numba
import pytest

from safe_envs.errors import ParameterError
from shields import threads as policy
from training.cli import main
from training.parallel import set_threads


@pytest.fixture(autouse=True)
def _restore_threads() -> object:
    yield
    set_threads(None)


def test_set_threads_takes_the_allotment_and_caps_it_at_numbas_count() -> None:
    assert set_threads(1) == 1 and numba.get_num_threads() == 1
    assert policy.threads() == 1  # (a fixed count is kept by the automatic reading)
    assert set_threads(10**6) == numba.config.NUMBA_NUM_THREADS == numba.get_num_threads()


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_a_bad_thread_count_is_a_named_error(bad: object) -> None:
    with pytest.raises(ParameterError, match="threads"):
        set_threads(bad)  # type: ignore[arg-type]


def test_the_cli_runs_on_the_threads_it_is_given(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--threads", "1", "envs"]) == 0
    assert numba.get_num_threads() == 1
    assert main(["--threads", "0", "envs"]) == 2
    assert "--threads" in capsys.readouterr().err


def test_the_allotment_is_the_affinity_at_most_numbas_count() -> None:
    import os

    assert 1 <= policy.allotted_cpus() <= min(len(os.sched_getaffinity(0)), numba.config.NUMBA_NUM_THREADS)


def test_busy_elsewhere_is_the_busy_time_less_this_processs_own() -> None:
    assert policy.busy_elsewhere((0.0, 10.0, 4.0), (2.0, 13.0, 5.0)) == pytest.approx(1.0)
    assert policy.busy_elsewhere((0.0, 10.0, 4.0), (1.0, 10.5, 4.6)) == 0.0  # (tick rounding: never negative)
    assert policy.busy_elsewhere((1.0, 0.0, 0.0), (1.0, 5.0, 0.0)) == 0.0  # (no time passed)


def test_a_busy_process_on_this_processs_cpu_is_seen_and_the_count_drops() -> None:
    """One process spinning beside this one is read as about one busy CPU over half a second, so the
    automatic count is at most the allotment less one (and at least one)."""
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)  # (its start)
        before = policy._cpu_times()
        time.sleep(0.6)
        after = policy._cpu_times()
        assert before is not None and after is not None
        assert policy.busy_elsewhere(before, after) >= 0.8
        set_threads(None)
        policy.threads()
        time.sleep(policy.REFRESH + 0.1)
        assert policy.threads() <= max(1, policy.allotted_cpus() - 1)
    finally:
        busy.kill()
