"""Where independent jobs run: in this process, in local worker processes, or on Ray (a local Ray started
for the call, or an existing cluster at ``address``). Every job is a function of its arguments alone, so
the results are the same wherever they ran; they come back in the jobs' order.

Ray is optional (``pip install "shieldgym[ray]"``): only ``backend="ray"`` imports it. A job in a worker
process or on Ray runs its compiled loops on one thread (the processes are the parallelism); in this
process, on Numba's threads.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from tqdm import tqdm

from safe_envs.errors import ParameterError, is_integer
from shields.threads import set_threads

__all__ = ["Backend", "run_jobs", "ray_session", "set_threads"]

R = TypeVar("R")


@dataclass(frozen=True)
class Backend:
    """Where the jobs run: ``workers`` local processes (1: this process), or Ray (``ray=True``) at
    ``address`` (None: a local Ray started and stopped by :func:`run_jobs`; ``"auto"`` or ``"ray://...":`` an
    existing cluster)."""

    workers: int = 1
    ray: bool = False
    address: str | None = None

    def __post_init__(self) -> None:
        if not is_integer(self.workers) or self.workers < 1:
            raise ParameterError(f"workers must be a positive integer, got {self.workers!r}")
        if self.address is not None and not self.ray:
            raise ParameterError("an address names a Ray cluster: give --ray with --address")


def run_jobs(
    fn: Callable[..., R],
    jobs: Sequence[tuple[Any, ...]],
    backend: Backend = Backend(),
    desc: str = "jobs",
    progress: bool = True,
    order: Sequence[int] | None = None,
    sizes: Sequence[int] | None = None,
) -> list[R]:
    """``[fn(*job) for job in jobs]``, run by ``backend``; ``order``: the order in which to submit them (the
    longest first, so that none is left alone at the end). A progress bar counts the finished jobs, or with
    ``sizes`` the units of work (a job's size, e.g. its episodes): then, run in this process, ``fn`` is called
    with ``progress=report``, and ``report(done)`` moves the bar to ``done`` of that job's units as it runs."""
    order = list(range(len(jobs))) if order is None else list(order)
    weights = [1] * len(jobs) if sizes is None else [int(v) for v in sizes]
    bar = tqdm(total=sum(weights), desc=desc, disable=not progress)
    results: list[Any] = [None] * len(jobs)
    shown = [0] * len(jobs)

    def advance(i: int, done: int) -> None:
        done = min(max(int(done), shown[i]), weights[i])
        bar.update(done - shown[i])
        shown[i] = done

    try:
        for i, result in _finished(fn, jobs, backend, order, None if sizes is None else advance):
            results[i] = result
            advance(i, weights[i])
    finally:
        bar.close()
    return results


def _finished(
    fn: Callable[..., R],
    jobs: Sequence[tuple[Any, ...]],
    backend: Backend,
    order: list[int],
    advance: Callable[[int, int], None] | None = None,
) -> Iterator[tuple[int, R]]:
    """(job index, result) as the jobs finish; run here, with ``advance``, each job reports its progress."""
    if backend.ray:
        yield from _on_ray(fn, jobs, backend.address, order)
    elif backend.workers == 1 or len(jobs) <= 1:
        for i in order:
            if advance is None:
                yield i, fn(*jobs[i])
            else:
                yield i, fn(*jobs[i], progress=functools.partial(advance, i))
    else:
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(min(backend.workers, len(jobs)), mp_context=ctx) as pool:
            futures = {pool.submit(_one_thread, fn, *jobs[i]): i for i in order}
            for f in concurrent.futures.as_completed(futures):
                yield futures[f], f.result()


def _one_thread(fn: Callable[..., R], *args: Any) -> R:
    """``fn(*args)`` with Numba's parallel loops on one thread (in a worker: the processes share the cores)."""
    set_threads(1)
    return fn(*args)


@contextlib.contextmanager
def ray_session(address: str | None = None) -> Iterator[Any]:
    """The ``ray`` module with Ray running: a Ray already initialized is used as it is; otherwise Ray is
    started at ``address`` (None: a local Ray) and stopped when the block ends."""
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ParameterError('this needs Ray: pip install "shieldgym[ray]" (or ray)') from e
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _on_ray(
    fn: Callable[..., R], jobs: Sequence[tuple[Any, ...]], address: str | None, order: list[int]
) -> Iterator[tuple[int, R]]:
    with ray_session(address) as ray:
        remote = ray.remote(_one_thread)
        refs = {remote.remote(fn, *jobs[i]): i for i in order}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield refs[ref], ray.get(ref)
