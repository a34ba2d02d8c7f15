"""Tiny environments without physics for testing wrappers."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import sympy as sp

from safe_envs import Barrier, ControlAffineModel

x_sym, u_sym = sp.symbols("x u")


class Integrator1D(gym.Env):
    """x' = u, exact ZOH integration; the safety limit is x <= x_max."""

    def __init__(self, x_max: float = 1.0, dt: float = 0.01, u_max: float = 1.0, x0: float = 0.0) -> None:
        self.model = ControlAffineModel.from_sympy([x_sym], [u_sym], [0], [[1]], name="integrator")
        self.barriers = (Barrier(x_max - x_sym, [x_sym], name="x_max"),)
        self.candidate_barriers = {"wall": self.barriers}
        self.action_space = gym.spaces.Box(-u_max, u_max, (1,), np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float64)
        self.dt, self.x0, self.x_max = dt, x0, x_max
        self.x = np.array([x0])
        self.t = 0.0

    @property
    def measured_state(self) -> np.ndarray:
        return self.x.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.x = np.array([float((options or {}).get("x", self.x0))])
        self.t = 0.0
        return self.x.copy(), {}

    def step(self, action):
        u = float(np.clip(np.asarray(action).reshape(-1)[0], -1e9, 1e9))
        self.x = self.x + u * self.dt
        self.t += self.dt
        h = self.x_max - self.x[0]
        return self.x.copy(), 0.0, False, False, {"cost": float(h < 0), "h": np.array([h])}
