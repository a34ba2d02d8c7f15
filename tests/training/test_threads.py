"""A process's share of the machine: the threads of its compiled loops (docs/speed.md, "Under load")."""

from __future__ import annotations

import numba
import pytest

from safe_envs.errors import ParameterError
from training.cli import main
from training.parallel import set_threads


@pytest.fixture(autouse=True)
def _restore_threads() -> object:
    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)


def test_set_threads_takes_the_allotment_and_caps_it_at_numbas_count() -> None:
    assert set_threads(1) == 1 and numba.get_num_threads() == 1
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
