"""How many threads the batched rollouts run on (Numba's parallel loops over a batch's rows).

A parallel batch waits for its slowest thread, and a thread whose core another process holds runs at
a fraction of its speed, so a process that shares the machine should run on the CPUs it is given
(docs/speed.md, "Under load"). Two modes:

- **automatic** (the default): the CPUs this process may run on (:func:`allotted_cpus`) less those
  that other processes kept busy over the last :data:`REFRESH` seconds, read again at most that often
  (:func:`threads`);
- **fixed**: :func:`set_threads` (the CLI's ``--threads``, a sweep trial's allotment, a worker
  process), until ``set_threads(None)``.

The count changes the speed only: each row's rollout is independent of the others, so the results are
the same bit for bit on any number of threads.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numba

from safe_envs.errors import ParameterError, is_integer

__all__ = ["REFRESH", "allotted_cpus", "busy_elsewhere", "set_threads", "threads"]

#: seconds between two readings of the machine's load in the automatic mode
REFRESH = 0.5


@dataclass
class _Policy:
    fixed: int | None = None  # the count set by set_threads, or None: automatic
    count: int = 0  # the automatic count (0: not read yet)
    read_at: float = -math.inf  # time.monotonic() of the last reading
    sample: tuple[float, float, float] | None = None  # _cpu_times() at that reading


_POLICY = _Policy()


def allotted_cpus() -> int:
    """The CPUs this process may run on: its CPU affinity, at most its cgroup's CPU quota (a container's
    ``--cpus``) rounded up, and at most Numba's thread count (``NUMBA_NUM_THREADS``)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - no affinity outside Linux
        n = os.cpu_count() or 1
    quota = _cgroup_quota()
    if quota is not None:
        n = min(n, quota)
    return max(1, min(n, int(numba.config.NUMBA_NUM_THREADS)))


def _cgroup_quota() -> int | None:
    """The cgroup v2 CPU quota (``cpu.max``: quota and period in us) in CPUs, rounded up; None if unlimited
    or unknown."""
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    return max(1, math.ceil(int(quota) / int(period)))


def _cpu_times() -> tuple[float, float, float] | None:
    """(monotonic s, CPU-seconds that all processes spent on this process's CPUs, this process's
    CPU-seconds), from ``/proc/stat``; None where there is none (outside Linux)."""
    try:
        lines = Path("/proc/stat").read_text().splitlines()
        cpus = os.sched_getaffinity(0)
    except (OSError, AttributeError):
        return None
    tick = os.sysconf("SC_CLK_TCK")
    busy = 0
    for line in lines:
        name, *fields = line.split()
        if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
            ticks = [int(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
            busy += sum(ticks) - ticks[3] - ticks[4]
    own = os.times()
    return time.monotonic(), busy / tick, own.user + own.system


def busy_elsewhere(before: tuple[float, float, float], after: tuple[float, float, float]) -> float:
    """The CPUs (a mean over the interval) that other processes kept busy on this process's CPUs between two
    :func:`_cpu_times` readings: all the busy time less this process's own, over the wall time."""
    wall = after[0] - before[0]
    if wall <= 0:
        return 0.0
    return max(0.0, ((after[1] - before[1]) - (after[2] - before[2])) / wall)


def threads() -> int:
    """The thread count for the next batch, set in Numba (for the calling thread) and returned: the fixed
    count, or the automatic one, ``allotted_cpus()`` less the CPUs busy elsewhere (rounded to the nearest),
    at least 1."""
    p = _POLICY
    if p.fixed is not None:
        n = p.fixed
    else:
        now = time.monotonic()
        if now - p.read_at >= REFRESH:
            sample = _cpu_times()
            allotted = allotted_cpus()
            if sample is None or p.sample is None:
                p.count = p.count or allotted
            else:
                p.count = max(1, allotted - math.floor(busy_elsewhere(p.sample, sample) + 0.5))
            p.read_at, p.sample = now, sample
        n = p.count
    if numba.get_num_threads() != n:
        numba.set_num_threads(n)
    return n


def set_threads(cpus: int | None) -> int:
    """Run the batched rollouts on ``cpus`` threads (the CPUs this process was given; at most Numba's own
    count) from now on, and return that number; ``None``: the automatic count again (:func:`threads`)."""
    if cpus is None:
        _POLICY.fixed, _POLICY.count, _POLICY.read_at, _POLICY.sample = None, 0, -math.inf, None
        return threads()
    if not is_integer(cpus) or cpus < 1:
        raise ParameterError(f"threads must be a positive integer or None, got {cpus!r}")
    _POLICY.fixed = min(int(cpus), int(numba.config.NUMBA_NUM_THREADS))
    return threads()
