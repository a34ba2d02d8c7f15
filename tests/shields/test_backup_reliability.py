"""Hostile and careless input to the backup-set shield, its vector form, the training wrappers and the CLI:
named errors, never a result read from the wrong memory, a signal, a hang, a NaN or a silently wrong
certificate."""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import safe_envs  # noqa: F401
from safe_envs.backup import BackupLaw
from safe_envs.errors import ActionError, ParameterError, checked_factors, checked_number
from safe_envs.registration import env_spec
from safe_envs.vector import make_vector_env
from shields import BackupShield, SMCBFShield, VectorShield
from shields.backup import MAX_BLEND_ITERATIONS
from training.sb3.native_vec import NativeVecEnv
from training.sb3.wrappers import InterventionPenalty

RWP = "safe_envs/ReactionWheelPendulum-v0"
DELAY = "safe_envs/CruiseDelay-v0"


def _vector(n: int, **kwargs: object):  # type: ignore[no-untyped-def]
    return make_vector_env(str(env_spec(RWP).entry_point), n, **kwargs)


@pytest.fixture(scope="module")
def rwp() -> BackupShield:
    shield = BackupShield(gym.make(RWP))
    shield.reset(seed=0)
    return shield


def _shape(n_max: int = 5) -> st.SearchStrategy[tuple[int, ...]]:
    return st.lists(st.integers(0, n_max), min_size=0, max_size=3).map(tuple)


@given(x=_shape(), u=_shape())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_check_refuses_every_mismatched_shape_with_a_parameter_error(rwp: BackupShield, x: tuple, u: tuple) -> None:
    """``check(x, u)`` takes (B, 3) states and (B, 1) candidates; any other pair is a ParameterError."""
    good = len(x) == 2 and x[1] == 3 and u == (x[0], 1)
    if good:
        ok, worst = rwp.check(np.zeros(x), np.zeros(u))
        assert ok.shape == worst.shape == (x[0],)
    else:
        with pytest.raises(ParameterError):
            rwp.check(np.zeros(x), np.zeros(u))


@given(x=_shape(), a=_shape(), t=st.sampled_from([0.0, np.zeros(1), np.zeros(2), np.zeros(3)]))
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_certify_batch_refuses_mismatched_shapes(rwp: BackupShield, x: tuple, a: tuple, t: object) -> None:
    # (states by their shape; actions by their size, as check_actions documents: B x m numbers, read as (B, m))
    good = len(x) == 2 and x[1] == 3 and int(np.prod(a)) == x[0] and (np.ndim(t) == 0 or np.shape(t) == (x[0],))
    if good:
        u, report = rwp.certify_batch(np.zeros(a), np.zeros(x), t)
        assert u.shape == (x[0], 1) and np.all(np.isfinite(u))
    else:
        with pytest.raises((ParameterError, ActionError, ValueError)):
            rwp.certify_batch(np.zeros(a), np.zeros(x), t)


@given(x=_shape(4), a=_shape(3))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_certify_of_one_env_refuses_mismatched_shapes(rwp: BackupShield, x: tuple, a: tuple) -> None:
    good = x == (3,) and int(np.prod(a)) == 1
    if good:
        u, report = rwp.certify(np.zeros(a), np.zeros(x), 0.0)
        assert u.shape == (1,) and report["feasible"]
    else:
        with pytest.raises((ParameterError, ActionError)):
            rwp.certify(np.zeros(a), np.zeros(x), 0.0)


def test_the_vector_shield_refuses_actions_of_another_shape() -> None:
    venv = VectorShield(_vector(3), "backup")
    venv.reset(seed=0)
    for bad in (np.zeros((2, 1)), np.zeros((3, 2)), np.zeros(7), np.full((3, 1), np.nan)):
        with pytest.raises(ActionError):
            venv.step(bad)
    obs, *_ = venv.step(np.zeros((3, 1)))
    assert obs.shape[0] == 3


def test_the_rollout_kernels_refuse_arrays_they_would_read_past() -> None:
    """The last line before the compiled loops: states, inputs, parameters and pending inputs of the shapes
    they read."""
    shield = BackupShield(gym.make(RWP))
    roll = shield._rollout  # (the compiled loops' own wrapper: what every public entry point ends in)
    args = (1e-3, 1, 10, 0.0, 0.0)
    x, u, p, pre = np.zeros((4, 3)), np.zeros((4, 1)), shield._theta, np.zeros((4, 0, 1))
    assert roll.check(x, u, p, pre, *args)[0].shape == (4,)
    bad = [
        (x, np.zeros((1, 1)), p, pre),  # fewer candidates than states
        (np.zeros((4, 2)), u, p, pre),  # short states
        (x, u, np.zeros((0, 0)), pre),  # no parameter row
        (x, u, p, np.zeros((3, 0, 1))),  # pending inputs of other envs
        (x.astype(np.float32), u, p, pre),  # another dtype
        (np.asfortranarray(np.zeros((4, 3))), u, p, pre),  # not C-contiguous
    ]
    for args_ in bad:
        with pytest.raises(ParameterError):
            roll.check(*args_, *args)


def test_the_largest_mismatched_sizes_give_a_named_error_not_a_signal() -> None:
    """The crash of the report: 10^7 states against one candidate ended the process with signal 11."""
    code = (
        "import numpy as np, gymnasium as gym, safe_envs\n"
        "from shields import BackupShield\n"
        "from safe_envs.errors import ParameterError\n"
        f"s = BackupShield(gym.make({RWP!r}))\n"
        "for x, u in ((np.zeros((10**7, 3)), np.zeros((1, 1))), (np.zeros((1000, 3)), np.zeros((1, 1)))):\n"
        "    try:\n"
        "        s.check(x, u)\n"
        "    except ParameterError as e:\n"
        "        print('named:', e)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("named: candidates u must have shape") == 2


def test_blend_iterations_has_a_bound_and_finishes_at_it() -> None:
    env = gym.make(RWP)
    for bad in (MAX_BLEND_ITERATIONS + 1, 10**9, -1, 2.0, True):
        with pytest.raises(ParameterError, match="blend_iterations must be an integer in"):
            BackupShield(env, blend_iterations=bad)
    shield = BackupShield(gym.make(RWP), blend_iterations=MAX_BLEND_ITERATIONS)
    shield.reset(seed=0)
    blended = 0
    for _ in range(200):  # a pushing agent: the blend runs its bisection to the float spacing and stops
        *_, info = shield.step(np.array([1.0]))
        blended += 0.0 < info["shield"]["blend"] < 1.0
        assert info["cost"] == 0.0 and info["shield"]["feasible"]
    assert blended > 0


def test_a_negative_margin_is_refused() -> None:
    with pytest.raises(ParameterError, match="margin must be a finite number >= 0"):
        BackupShield(gym.make(RWP), margin=-0.01)


def test_the_pending_commands_are_required_and_checked() -> None:
    shield = BackupShield(gym.make(DELAY))
    shield.reset(seed=0)
    x = shield.state_fn(shield.env)
    d = shield.delay_steps
    assert d >= 1
    with pytest.raises(ParameterError, match="input delay"):
        shield.certify([0.0], x, 0.0)
    for bad in ([0.0] * (d + 1), [-50.0] * d, [np.nan] * d):
        with pytest.raises(ParameterError, match="pending inputs"):
            shield.certify([0.0], x, 0.0, pending=bad)
    with pytest.raises(ParameterError, match="input delay"):
        shield.certified(x)
    with_queue = shield.certify([100.0], x, 0.0, pending=shield.unwrapped.pending_inputs)[1]
    assert with_queue["certified_margin"] == shield.certify_now([100.0])[1]["certified_margin"]


@pytest.mark.parametrize("coef", [math.inf, math.nan, -1.0, True, "1"])
def test_the_intervention_penalty_is_one_rule_in_both_wrappers(coef: object) -> None:
    with pytest.raises(ParameterError, match="intervention_penalty must be a finite number >= 0"):
        InterventionPenalty(gym.make(RWP), coef)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="intervention_penalty must be a finite number >= 0"):
        NativeVecEnv(_vector(2, autoreset_mode="disabled"), None, 1, coef)  # type: ignore[arg-type]


def test_a_state_that_is_not_a_number_gets_a_bounded_action_and_an_honest_report(rwp: BackupShield) -> None:
    u, report = rwp.certify([0.5], [np.nan, 0.0, 0.0], 0.0)
    assert np.all(np.isfinite(u)) and rwp.low[0] <= u[0] <= rwp.high[0]
    assert report["feasible"] is False and report["certified_margin"] == -math.inf
    assert np.isfinite(report["correction_norm"])
    assert "not a number" in rwp.infeasible_message(report)


def test_a_time_that_is_not_a_number_keeps_the_shield_on() -> None:
    shield = BackupShield(gym.make(RWP), active_after=0.5)
    shield.reset(seed=0)
    x = np.array([0.2, 2.0, 0.0])  # leaning out: a push is not certified
    _, on = shield.certify([1.0], x, math.nan)
    _, off = shield.certify([1.0], x, 0.0)
    assert on["active"] and on["solver_status"] != "inactive"
    assert not off["active"] and off["solver_status"] == "inactive"


def test_backup_laws_take_lists_and_arrays_and_refuse_non_finite_equilibria() -> None:
    law = BackupLaw([0.0, 0.0, 0.0], np.zeros(1), np.array([[-3.9, -0.6, -0.05]]), np.float32(2.0))
    assert law.gain == ((-3.9, -0.6, -0.05),) and isinstance(law.horizon, float)
    hash(law)  # (a key of the shields' caches)
    for bad in ({"x_eq": [np.nan, 0.0, 0.0]}, {"u_eq": [np.inf]}, {"gain": [[1.0]]}, {"horizon": 0.0}):
        kw = {"x_eq": [0.0] * 3, "u_eq": [0.0], "gain": [[1.0, 1.0, 1.0]], "horizon": 2.0, **bad}
        with pytest.raises(ParameterError):
            BackupLaw(**kw)  # type: ignore[arg-type]


def test_horizons_of_every_real_type_are_taken_and_absurd_ones_refused() -> None:
    for h in (np.float32(0.5), np.float64(0.5), 1):
        assert BackupShield(gym.make(RWP), horizon=h).horizon_s == pytest.approx(float(h))
    for h in (1e16, 1e300, math.inf, 0.0, "1"):
        with pytest.raises(ParameterError, match="horizon"):
            BackupShield(gym.make(RWP), horizon=h)  # type: ignore[arg-type]


@pytest.mark.parametrize("robust", [{"pendulum_mass": []}, {"pendulum_mass": [1]}, {"pendulum_mass": [1, 2, 3]},
                                    {"pendulum_mass": 1.5}, 1.5, {"pendulum_mass": [1.2, 1.0]}])  # fmt: skip
def test_a_robust_box_of_the_wrong_shape_is_a_named_error(robust: object) -> None:
    with pytest.raises(ParameterError, match="robust"):
        BackupShield(gym.make(RWP), robust=robust)  # type: ignore[arg-type]


def test_reset_with_a_state_that_is_not_numbers_is_a_named_error() -> None:
    with pytest.raises(ParameterError, match=r"options\['state'\]"):
        gym.make(RWP).reset(options={"state": "abc"})


def test_an_smcbf_shield_with_the_default_desired_value_pickles() -> None:
    shield = SMCBFShield(gym.make("safe_envs/FurutaPendulum-v0"), lam=10, eta=1, phi=0.1, delta_max=1)
    again = pickle.loads(pickle.dumps(shield))
    assert np.array_equal(again.conditions[0].h_d(1.0), shield.conditions[0].h_d(1.0))


def test_the_number_rule() -> None:
    assert checked_number(np.float32(2.5), "x", low=0.0) == 2.5
    assert checked_number(np.int64(3), "n", integer=True, low=1) == 3
    for v in (True, math.nan, "1", None, 10**400):
        with pytest.raises(ParameterError, match="x must be"):
            checked_number(v, "x", integer=isinstance(v, int))
    assert checked_factors([1, 1.3], "f") == (1.0, 1.3)
    for v in ([], [1], [0, 1], [2, 1], 1.5, "ab"):
        with pytest.raises(ParameterError, match="f"):
            checked_factors(v, "f")


VERIFY = Path(__file__).resolve().parents[2] / "configs" / "verify"


@pytest.mark.parametrize(
    "change",
    [
        {"hold": math.inf},
        {"seed": "abc"},
        {"seed": -1},
        {"episodes": True},
        {"batch": True},
        {"hold": True},
        {"agents": "uniform"},
        {"mismatch": {"pendulum_mass": []}},
        {"shield": {"type": "backup", "horizon": 1e300}},
        {"shield": {"type": "backup", "robust": {"pendulum_mass": []}}},
        {"shield": {"type": "backup", "robust": 1.5}},
    ],
    ids=lambda c: str(c),
)
def test_verify_reports_a_bad_config_value_in_one_line_with_status_2(
    tmp_path: Path, change: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = yaml.safe_load((VERIFY / "rwp_backup.yaml").read_text())
    cfg.update(change)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    line = _one_line_error(["verify", str(path), "--episodes", "2", "--out", str(tmp_path / "out")], capsys)
    if change.get("agents") == "uniform":
        assert "got 'uniform'" in line


@pytest.mark.parametrize("command", ["verify", "train"])
@pytest.mark.parametrize(
    "content", [b"\x00\x01\x02\xff\xfe binary", "episodes: 3\n".encode("utf-16")], ids=["binary", "utf-16"]
)
def test_a_config_that_is_not_utf8_text_is_a_one_line_error(
    tmp_path: Path, command: str, content: bytes, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    assert "bad.yaml" in _one_line_error([command, str(path), "--out", str(tmp_path / "out")], capsys)


def test_the_cli_process_exits_with_status_2_and_one_line(tmp_path: Path) -> None:
    """The same through a real process: the exit status and nothing else on stderr."""
    path = tmp_path / "bad.yaml"
    path.write_bytes("episodes: 3\n".encode("utf-16"))
    r = subprocess.run(
        [sys.executable, "-m", "training.cli", "verify", str(path)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "not a UTF-8 text file" in r.stderr


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """``shieldgym ARGV`` in this process: exit status 2 and one line on stderr, no traceback."""
    from training.cli import main

    code = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert code == 2 and "Traceback" not in err, err
    assert len(lines) == 1 and lines[0].startswith(f"shieldgym {argv[0]}: error:"), err
    return lines[0]
