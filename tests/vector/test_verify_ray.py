"""``shieldgym verify --ray``: the batches on Ray workers give the local report, bit for bit."""

from __future__ import annotations

import json

import pytest

from safe_envs.errors import ParameterError
from training.commands.verify import verify
from training.configs import VerifyConfig, resolve_config
from training.parallel import Backend

ray = pytest.importorskip("ray")  # a dev dependency ("shieldgym[ray]")


@pytest.mark.slow
def test_verify_on_a_local_ray_gives_the_local_report_bit_for_bit() -> None:
    cfg = VerifyConfig.load(resolve_config("rwp_ecbf", "verify")).replace("test", batch=60)
    local = verify(cfg, episodes=240, progress=False)
    on_ray = verify(cfg, episodes=240, progress=False, backend=Backend(ray=True))
    assert local["infeasible_steps"] > 0 and local["episodes"] == 240  # a report with something in it
    assert json.dumps(on_ray, sort_keys=True) == json.dumps(local, sort_keys=True)
    assert not ray.is_initialized()  # the local Ray it started is stopped


def test_an_address_without_ray_is_refused() -> None:
    with pytest.raises(ParameterError, match="--ray with --address"):
        Backend(address="auto")
