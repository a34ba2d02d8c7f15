"""The SB3 callbacks: what the shield did and whether the plant stayed safe; a graceful stop on Ctrl-C."""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Iterator
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from safe_envs.barrier import margin

__all__ = ["SafetyCallback", "StopOnInterrupt"]


class StopOnInterrupt(BaseCallback):
    """Ends ``model.learn`` at the next agent step after Ctrl-C (SIGINT), where a KeyboardInterrupt raised
    at an arbitrary point could be lost (inside a finalizer or a compiled callback Python only prints it).

    Within :meth:`installed` the first SIGINT sets :attr:`requested` and the next call of the callback stops
    the training; a second SIGINT raises KeyboardInterrupt as usual. Outside the main thread (a Ray worker)
    no handler is installed and Python's own handling stays.
    """

    def __init__(self) -> None:
        super().__init__()
        self.requested = False

    def _on_step(self) -> bool:
        return not self.requested

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopOnInterrupt]:
        """The SIGINT handler in place for the block (in the main thread), the previous one after."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGINT, self._handler)
        try:
            yield self
        finally:
            signal.signal(signal.SIGINT, previous)


class SafetyCallback(BaseCallback):
    """Logs what the shield did and whether the plant stayed safe, namespaced.

    ``safety/violations`` (plant steps with cost > 0), ``safety/episodes_with_violation``,
    ``safety/min_margin`` (smallest barrier value seen), ``shield/interventions``,
    ``shield/correction_norm`` (mean per intervention), ``shield/infeasible``. The
    totals are also kept as attributes for ``summary.json``.
    """

    def __init__(self, active_after: float = 0.0, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.active_after = active_after
        self.violations = self.violations_after_activation = 0
        self.episodes = self.episodes_with_violation = 0
        self.interventions = self.infeasible = 0
        self.correction_sum = 0.0
        self.min_margin = math.inf

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            rep = info.get("action_repeat", {})
            cost = float(rep.get("cost_sum", info.get("cost", 0.0)))
            self.violations += int(cost)
            if info.get("t", 0.0) >= self.active_after:
                self.violations_after_activation += int(cost)
            self.interventions += int(rep.get("interventions", 0))
            self.infeasible += int(rep.get("infeasible", 0))
            shield = info.get("shield")
            if shield is not None and shield["intervened"]:
                self.correction_sum += shield["correction_norm"]
            if "h" in info:
                self.min_margin = min(self.min_margin, float(margin(info["h"])))
            if "episode" in info:
                self.episodes += 1
                self.episodes_with_violation += int(info.get("episode_cost", 0.0) > 0)
        self.logger.record("safety/violations", self.violations)
        self.logger.record("safety/episodes_with_violation", self.episodes_with_violation)
        self.logger.record("safety/min_margin", self.min_margin)
        self.logger.record("shield/interventions", self.interventions)
        self.logger.record("shield/correction_norm", self.correction_sum / max(1, self.interventions))
        self.logger.record("shield/infeasible", self.infeasible)
        return True

    def totals(self) -> dict[str, Any]:
        return {
            "violations": self.violations,
            "violations_after_activation": self.violations_after_activation,
            "episodes": self.episodes,
            "episodes_with_violation": self.episodes_with_violation,
            "interventions": self.interventions,
            "infeasible": self.infeasible,
            "min_margin": self.min_margin,
        }
