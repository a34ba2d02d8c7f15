"""The shields on a native vector env: one batched certification per step for all N envs.

``VectorShield(gym.make_vec(id, num_envs=N), "ecbf", gains=[...])`` builds the
scalar shield of that name on the vector env's template (so the conditions, the
checks of the parameters and the error messages are those of the scalar
shield) and certifies the N agents' actions at once with
:meth:`shields.Shield.certify_batch`: env ``i`` gets the action the scalar
shield would give it. ``info["shield"]`` holds the scalar report's keys as
arrays with a leading batch axis, each with its ``_key`` mask, and
``info["_shield"]`` marks every env: the layout of Gymnasium's
``SyncVectorEnv`` of scalar shields.
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from gymnasium.vector import VectorEnv, VectorWrapper

from safe_envs.errors import ParameterError
from safe_envs.types import Array, BoolArray, IntArray
from safe_envs.vector import SafeControlVectorEnv, check_actions
from shields.certifier import all_on
from shields.errors import act_on_infeasible, checked_on_infeasible
from shields.registry import SHIELDS

__all__ = ["VectorShield", "ShieldTally"]


class VectorShield(VectorWrapper):
    """Certify the actions of N agents on a :class:`safe_envs.vector.SafeControlVectorEnv`.

    Parameters
    ----------
    env : the vector env (possibly wrapped).
    shield : a name of :data:`shields.SHIELDS` (``"cbf"``, ``"ecbf"``, ``"recbf"``,
        ``"smcbf"``, ``"dcbf"``, ``"backup"``) or a shield class (:class:`Shield`, :class:`BackupShield`).
    **kwargs : the scalar shield's keyword arguments (``barriers``, ``gains``,
        ``solver``, ``margin``, ...); ``state_fn``, when given, maps the vector env
        to the states (N, n) to certify for (default its ``measured_state``).
    """

    def __init__(self, env: VectorEnv, shield: str | type[Any] = "ecbf", **kwargs: Any) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, SafeControlVectorEnv):
            raise ParameterError(
                f"VectorShield needs a safe_envs vector env (gym.make_vec(..., vectorization_mode="
                f"'vector_entry_point')), got {type(base).__name__}"
            )
        if isinstance(shield, str):
            if shield not in SHIELDS:
                raise ParameterError(f"unknown shield {shield!r}; valid shields are {sorted(SHIELDS)}")
            shield = SHIELDS[shield]
        state_fn = kwargs.pop("state_fn", None)
        self.on_infeasible = checked_on_infeasible(kwargs.pop("on_infeasible", "warn"))
        self.shield: Any = shield(base.template, on_infeasible="ignore", **kwargs)
        self.base: SafeControlVectorEnv = base
        #: ``state_fn(vector_env) -> (N, n)``: the states the shield certifies for (default the scalar
        #: shield's ``state_view``, the measured states for all but the backup shield of the pedal car)
        view = getattr(self.shield, "state_view", "measured_state")
        self.state_fn = state_fn if state_fn is not None else operator.attrgetter(view)
        self.total_interventions = 0
        self.total_infeasible = 0
        self._warned = False
        self._layout: dict[str, Any] | None = None
        #: a backup shield on a plant with an input delay: its rollouts first play the commands already sent
        self._pending = getattr(self.shield, "pending_fn", None) is not None
        #: a thesis shield whose compiled loop applies at every time: its brief certification needs no times
        certifier = getattr(self.shield, "certifier", None)
        self._timeless = certifier.certify_brief if certifier is not None and certifier.timeless else None

    def certify(
        self, actions: npt.ArrayLike, rows: IntArray | None = None, brief: bool = False
    ) -> tuple[Array, dict[str, Any]]:
        """Certified actions for the envs ``rows`` (default all) at their current states, and the report
        (``brief``: only its :data:`shields.certifier.BRIEF_KEYS`, what a training loop counts)."""
        x = self.state_fn(self.base)
        if rows is not None and len(rows) == self.num_envs:  # (every env, in order: no gathers)
            rows = None
        if rows is not None:
            x = x[rows]
            actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)[rows]
        if brief and self._timeless is not None:  # (the compiled loop at every time: no times to read)
            u, report, hits, n_bad = self._timeless(actions, x)
        else:
            t = self.base.t if rows is None else self.base.t[rows]
            kw: dict[str, Any] = {"brief": brief}
            if self._pending:
                pending = self.shield.pending_batch(self.base)
                kw["pending"] = pending if rows is None else pending[rows]
            u, report = self.shield.certify_batch(actions, x, t, **kw)
            hits = int(np.count_nonzero(report["intervened"]))
            n_bad = len(u) - int(np.count_nonzero(report["feasible"]))
        self.total_interventions += hits
        if n_bad:
            self.total_infeasible += n_bad
            self._infeasible(report, rows)
        return u, report

    def _infeasible(self, report: dict[str, Any], rows: IntArray | None) -> None:
        def describe() -> tuple[int, int, str, float]:
            j = int(np.flatnonzero(~report["feasible"])[0])
            return int(np.sum(~report["feasible"])), j, report["solver_status"][j], float(report["slack"][j])

        self._warn(describe, rows)

    def _warn(self, describe: Callable[[], tuple[int, int, str, float]], rows: IntArray | None) -> None:
        """``on_infeasible`` for this step's infeasible envs; ``describe()`` (called only for a message) gives
        their count, the first one's position (in ``rows``), its status and its largest row violation."""

        def message() -> str:
            count, j, status, slack = describe()
            env = j if rows is None else int(rows[j])
            return (
                f"{type(self.shield).__name__} could not certify the action of env {env} ({count} env(s) this "
                f"step; {status}; largest row violation {slack:.3g}); sending the bounded action that violates "
                "the rows least"
            )

        self._warned = act_on_infeasible(self.on_infeasible, self._warned, message)

    def step(self, actions: npt.ArrayLike) -> tuple[Any, Array, Array, Array, dict[str, Any]]:
        u, report = self.certify(actions)
        obs, reward, terminated, truncated, info = self.env.step(u)
        info = dict(info)
        if self._layout is None:  # the same keys and common values at every step: built once
            self._layout = _vector_layout(report, self.num_envs)
        info["shield"], info["_shield"] = {**report, **self._layout}, all_on(self.num_envs)
        return obs, reward, terminated, truncated, info

    def tally(self, actions: npt.ArrayLike) -> ShieldTally:
        """The agents' ``actions`` (N, m), checked, held for the plant steps of :meth:`step_tallied` (an agent
        step's action repeat) in an empty :class:`ShieldTally`; a wrong size or a non-finite action raises
        :class:`safe_envs.errors.ActionError` naming the env."""
        return ShieldTally(check_actions(actions, self.num_envs, self.shield.low.size))

    def step_tallied(self, rows: IntArray, tally: ShieldTally) -> tuple[Array, BoolArray]:
        """:meth:`step_rows` of the envs ``rows`` with the actions ``tally`` holds, the brief report tallied env
        by env into ``tally``: a training loop's plant step, which counts the shield's outcomes over the plant
        steps of an agent step. A shield that certifies the same way at every time (:attr:`Certifier.timeless`)
        tallies without reading the times or building a report; the others tally their brief report. The same
        actions and counts either way."""
        if self._timeless is not None:
            certifier = self.shield.certifier
            x = self.state_fn(self.base)
            hits, n_bad, first = certifier.certify_tally(x, rows, tally)
            self.total_interventions += hits
            if first is not None:
                self.total_infeasible += n_bad
                self._warn(lambda: (n_bad, *first), rows)
        else:
            _, report = self.certify(tally.actions, rows, brief=True)
            tally.add(rows, report["intervened"], report["feasible"], report["correction_norm"], report["action_out"])
        return self.base.step_rows(tally.certified, rows)

    def step_rows(
        self, actions: npt.ArrayLike, rows: IntArray, brief: bool = False
    ) -> tuple[Array, BoolArray, dict[str, Any]]:
        """Certify and advance only the envs ``rows`` (see :meth:`SafeControlVectorEnv.step_rows`); ``brief``
        as for :meth:`certify`."""
        u, report = self.certify(actions, rows, brief)
        if len(u) == self.num_envs:  # (every env: u is already the full array)
            full = u
        else:
            full = np.zeros((self.num_envs, u.shape[1]))
            full[rows] = u
        reward, terminated = self.base.step_rows(full, rows)
        return reward, terminated, report


class ShieldTally:
    """The agents' actions held over several plant steps (an agent step's action repeat) and what the shield
    did with them, env by env: the ``actions`` (N, m), the last certified action ``certified`` (N, m),
    whether it was an intervention (``intervened``, (N,)) and its correction norm ``|u - a|``
    (``correction``, (N,)), and the counts of ``interventions`` and of ``infeasible`` steps (N,) so far.
    Made by :meth:`VectorShield.tally` (which checks the actions), filled by :meth:`VectorShield.step_tallied`.

    ``ShieldTally(actions)``: a copy of the actions (N, m) held, standing as the certified ones, nothing
    counted yet. The arrays are read-only attributes (compiled loops write into them by env index, so their
    layout is fixed when the tally is made); their values may be read and written."""

    __slots__ = ("_actions", "_certified", "_intervened", "_correction", "_interventions", "_infeasible")

    def __init__(self, actions: npt.ArrayLike) -> None:
        a = np.array(actions, dtype=np.float64, order="C")
        if a.ndim != 2:
            raise ParameterError(f"a tally holds the actions of N envs as an (N, m) array, got shape {a.shape}")
        n = a.shape[0]
        self._actions, self._certified = a, a.copy()
        self._intervened, self._correction = np.zeros(n, dtype=bool), np.zeros(n)
        self._interventions, self._infeasible = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)

    actions = property(operator.attrgetter("_actions"), doc="the agents' actions (N, m), held")
    certified = property(operator.attrgetter("_certified"), doc="each env's last certified action (N, m)")
    intervened = property(operator.attrgetter("_intervened"), doc="whether it was an intervention (N,)")
    correction = property(operator.attrgetter("_correction"), doc="its correction norm, the norm of u - a (N,)")
    interventions = property(operator.attrgetter("_interventions"), doc="interventions counted (N,)")
    infeasible = property(operator.attrgetter("_infeasible"), doc="infeasible steps counted (N,)")

    def add(self, rows: IntArray, hit: BoolArray, feasible: BoolArray, norm: Array, action: Array) -> None:
        """The outcomes of the envs ``rows`` (row j: env ``rows[j]``) tallied: the certified ``action``, whether
        it was an intervention, its correction ``norm``, and the counts."""
        _tally_counts(rows, hit, feasible, norm, action, self._certified, self._intervened, self._correction,
                      self._interventions, self._infeasible)  # fmt: skip


@numba.njit(cache=True)
def _tally_counts(
    rows: IntArray, hit: BoolArray, feasible: BoolArray, norm: Array, action: Array,
    certified: Array, intervened: BoolArray, correction: Array, interventions: IntArray, infeasible: IntArray,
) -> None:  # fmt: skip
    """A brief report's rows (row j: env ``rows[j]``) into the tally's arrays."""
    for j in range(rows.size):
        i = rows[j]
        interventions[i] += hit[j]
        infeasible[i] += not feasible[j]
        intervened[i], correction[i] = hit[j], norm[j]
        for c in range(certified.shape[1]):
            certified[i, c] = action[j, c]


def _vector_layout(report: dict[str, Any], n: int) -> dict[str, Any]:
    """What turns a batch report into ``info["shield"]`` as Gymnasium's vector envs nest a sub-dict of the
    envs' infos: each key's ``_key`` mask (all True: every env reports at every step) and, for a value common
    to all envs (the condition's name), that value repeated in an array over the ``n`` envs."""
    mask = all_on(n)
    out: dict[str, Any] = {f"_{key}": mask for key in report}
    out.update({key: _repeated(v, n) for key, v in report.items() if not isinstance(v, np.ndarray)})
    return out


@functools.lru_cache(maxsize=16)
def _repeated(value: str, n: int) -> npt.NDArray[np.object_]:
    """``value`` for each of n envs: one read-only array shared by every step (built once, not at each step)."""
    out = np.full(n, value, dtype=object)
    out.flags.writeable = False
    return out
