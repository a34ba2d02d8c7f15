"""The proved cells of the backup shield (:mod:`shields.proved_set`): the proof holds on the nonlinear model,
the fast path decides as the full rollout does, and a proof that does not hold is refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs.errors import ParameterError
from shields import BackupShield
from shields.proved_set import CellGrid, interval_bound

RWP = "safe_envs/ReactionWheelPendulum-v0"


@pytest.fixture(scope="module")
def pair() -> tuple[BackupShield, BackupShield]:
    """The reaction wheel's backup shield with its shipped proof, and the same shield without it."""
    fast = BackupShield(gym.make(RWP))
    slow = BackupShield(gym.make(RWP), proved_cells=False)
    assert fast.cells is not None and slow.cells is None
    return fast, slow


def _proved_points(shield: BackupShield, rng: np.random.Generator, k: int, corners: bool = False) -> np.ndarray:
    """``k`` states drawn in proved cells (uniformly in the cell, or at its corners)."""
    cells = shield.cells
    assert cells is not None
    proved = np.flatnonzero(cells.steps[0] >= 0)
    pick = rng.choice(proved, k)
    g = cells.grid
    idx = np.stack(np.unravel_index(pick, g.counts), axis=1)
    frac = rng.integers(0, 2, idx.shape).astype(float) if corners else rng.random(idx.shape)
    xi = np.array(g.low) + (idx + frac) * g.widths
    return np.ascontiguousarray(cells.x_eq + np.linalg.solve(cells.R, xi.T).T)


def test_the_shipped_proof_covers_much_of_the_certified_set(pair: tuple[BackupShield, BackupShield]) -> None:
    fast, slow = pair
    rng = np.random.default_rng(0)
    x = rng.uniform([-0.087, -8, -60], [0.087, 8, 60], (100_000, 3))
    certified = slow.certified(x)
    cells = fast.cells
    assert cells is not None
    idx = cells.cells_of(x[certified])
    in_proved = (idx >= 0) & (cells.steps[0][np.maximum(idx, 0)] >= 0)
    assert in_proved.mean() > 0.6  # (the backup set alone holds about 0.27 of the safe states)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), corners=st.booleans())
def test_every_state_of_a_proved_cell_passes_the_full_rollout(
    pair: tuple[BackupShield, BackupShield], seed: int, corners: bool
) -> None:
    """The proof's claim, checked by the rollout without the cells: from any state of a proved cell (inside or at
    a corner) the backup action's rollout keeps every barrier and reaches the backup set."""
    fast, slow = pair
    x = _proved_points(fast, np.random.default_rng(seed), 200, corners)
    ok, worst = slow.check(x, slow.backup_action(x), strict=True)
    assert ok.all()
    assert np.all(worst >= slow.tolerance)


def test_an_adversarial_search_finds_no_state_of_a_proved_cell_that_fails(
    pair: tuple[BackupShield, BackupShield],
) -> None:
    """Coordinate descent on the rollout's worst barrier value over the proved cells' states, from the worst of
    2000 draws: it stays above the margin."""
    fast, slow = pair
    cells = fast.cells
    assert cells is not None
    rng = np.random.default_rng(1)
    x = _proved_points(fast, rng, 2000)
    ok, worst = slow.check(x, slow.backup_action(x))
    assert ok.all()
    starts = x[np.argsort(worst)[:20]]
    for x0 in starts:
        cell = cells.cells_of(x0[None])[0]
        best = x0
        best_w = slow.check(best[None], slow.backup_action(best[None]))[1][0]
        step = cells.grid.widths / 4
        for _ in range(30):
            trial = cells.x_eq + np.linalg.solve(
                cells.R, ((best - cells.x_eq) @ cells.R.T + rng.normal(0, 1, 3) * step)
            )
            if cells.cells_of(trial[None])[0] != cell:
                continue
            ok1, w1 = slow.check(trial[None], slow.backup_action(trial[None]))
            assert ok1[0]
            if w1[0] < best_w:
                best, best_w = trial, w1[0]
        assert best_w >= 0.0


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), strict=st.booleans())
def test_the_fast_path_decides_as_the_full_rollout(
    pair: tuple[BackupShield, BackupShield], seed: int, strict: bool
) -> None:
    """With or without the proved cells, every candidate at every state passes or fails alike, and the shield's
    decisions (actions, blends, feasibility, statuses) are the same."""
    fast, slow = pair
    rng = np.random.default_rng(seed)
    x = rng.uniform([-0.087, -6, -40], [0.087, 6, 40], (500, 3))
    u = rng.uniform(fast.low, fast.high, (500, 1))
    ok_fast, _ = fast.check(x, u, strict=strict)
    ok_slow, _ = slow.check(x, u, strict=strict)
    np.testing.assert_array_equal(ok_fast, ok_slow)
    t = np.zeros(500)
    a_fast, r_fast = fast.certify_batch(u, x, t)
    a_slow, r_slow = slow.certify_batch(u, x, t)
    np.testing.assert_array_equal(a_fast, a_slow)
    for key in ("blend", "feasible", "solver_status", "intervened"):
        np.testing.assert_array_equal(r_fast[key], r_slow[key])


def test_a_proof_of_another_shield_is_refused(pair: tuple[BackupShield, BackupShield]) -> None:
    fast, _ = pair
    with pytest.raises(ParameterError, match="proved_cells"):
        BackupShield(gym.make(RWP), margin=0.001, proved_cells=fast.cells)
    with pytest.raises(ParameterError, match="proved_cells"):
        BackupShield(gym.make(RWP), proved_cells="yes")  # type: ignore[arg-type]


@pytest.mark.slow
def test_a_grid_too_coarse_for_the_proof_is_refused(pair: tuple[BackupShield, BackupShield]) -> None:
    """On a 4 x 4 x 4 grid the cells that meet the backup set are too large to prove: the backup set is not proved
    recurrent, a named error."""
    _, slow = pair
    with pytest.raises(ParameterError, match="not proved recurrent"):
        slow.prove(CellGrid((-19.5, -20.0, -26.7), (19.5, 20.0, 26.7), (4, 4, 4)))


@pytest.mark.slow
def test_the_stored_proof_is_what_the_prover_computes(pair: tuple[BackupShield, BackupShield]) -> None:
    """A random third of a thousand cells, proved again: the same periods, and the stored bounds (float32,
    rounded down) at most the proof's."""
    fast, slow = pair
    cells = fast.cells
    assert cells is not None
    only = np.random.default_rng(2).choice(cells.grid.size, 300, replace=False)
    again = slow.prove(only=only)
    np.testing.assert_array_equal(again.steps[:, only], cells.steps[:, only])
    proved = cells.steps[:, only] >= 0
    assert np.all(cells.bound[:, only][proved] <= again.bound[:, only][proved])
    assert np.all(again.bound[:, only][proved] - cells.bound[:, only][proved] < 1e-6)


@settings(max_examples=50, deadline=None)
@given(lo=st.floats(-3, 3), width=st.floats(0.0, 2.0), ylo=st.floats(-3, 3), seed=st.integers(0, 1000))
def test_interval_bounds_enclose_every_sample(lo: float, width: float, ylo: float, seed: int) -> None:
    x, y = sp.symbols("x y")
    expr = sp.sin(x) * y**2 - sp.cos(x * y) / (2 + sp.sin(y)) + x**3
    box = {x: (lo, lo + width), y: (ylo, ylo + 1.0)}
    bound = interval_bound(expr, box)
    rng = np.random.default_rng(seed)
    xs, ys = rng.uniform(lo, lo + width, 500), rng.uniform(ylo, ylo + 1.0, 500)
    values = np.sin(xs) * ys**2 - np.cos(xs * ys) / (2 + np.sin(ys)) + xs**3
    assert np.all(np.abs(values) <= bound)


@pytest.mark.parametrize("proved", [True, False])
def test_the_decisions_are_the_same_bit_for_bit_on_any_thread_count(proved: bool) -> None:
    """The automatic thread count (:mod:`shields.threads`) changes the speed only: a batch decided on one
    thread and on every thread gives the same actions, blends, statuses and margins, bit for bit."""
    from shields.threads import set_threads

    shield = BackupShield(gym.make(RWP), proved_cells=proved)
    rng = np.random.default_rng(7)
    x = rng.uniform([-0.087, -6, -40], [0.087, 6, 40], (512, 3))
    u = rng.uniform(shield.low, shield.high, (512, 1))
    out = []
    try:
        for n in (1, 10**6):
            set_threads(n)
            out.append(shield.certify_batch(u, x, np.zeros(512)))
    finally:
        set_threads(None)
    (a1, r1), (a2, r2) = out
    np.testing.assert_array_equal(a1, a2)
    assert r1.keys() == r2.keys()
    for key in r1:
        np.testing.assert_array_equal(np.asarray(r1[key]), np.asarray(r2[key]))


@pytest.mark.slow
def test_the_furuta_backup_set_is_proved_recurrent_with_the_arm_angle_free() -> None:
    """The Furuta pendulum's backup law leaves the cyclic arm angle free (``BackupLaw.free``): its cells are
    proved on theta_1 and the two rates, a cylinder along theta_0. Every cell of a grid around the backup set
    is proved (so the set is recurrent on the nonlinear model), and states drawn in the cells, with any arm
    angle, pass the full rollout."""
    shield = BackupShield(gym.make("safe_envs/FurutaPendulum-v0"))
    assert shield.backup.free == (0,) and shield.cells is None
    cells = shield.prove(CellGrid((-6.0, -6.0, -1.5), (6.0, 6.0, 1.5), (24, 24, 8)))
    assert cells.R.shape == (3, 4) and np.all(cells.R[:, 0] == 0.0)
    assert cells.fraction == 1.0
    rng = np.random.default_rng(3)
    g = cells.grid
    xi = rng.uniform(g.low, g.high, (400, 3))
    x = np.zeros((400, 4))
    x[:, 1:] = np.linalg.solve(cells.R[:, 1:], xi.T).T
    x[:, 0] = rng.uniform(-np.pi, np.pi, 400)
    ok, worst = shield.check(x, shield.backup_action(x), strict=True)
    assert ok.all() and np.all(worst >= shield.tolerance)
    with_cells = BackupShield(gym.make("safe_envs/FurutaPendulum-v0"), proved_cells=cells)
    u = rng.uniform(-1, 1, (400, 1))
    np.testing.assert_array_equal(with_cells.check(x, u)[0], shield.check(x, u)[0])
