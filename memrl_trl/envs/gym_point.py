"""MAML's 2-D point navigation as a plain ``gymnasium.Env`` (one task, one trajectory), registered with gymnasium.

The same MDP as :class:`~memrl_trl.envs.point_navigation.PointNavigationEnv` (Finn et al. 2017, Section 5.3;
pytorch-maml-rl's ``2DNavigation``): start at the origin, s' = s + clip(a, -max_action, max_action),
r = -‖s' - g‖₂, truncation at step H, and optional termination when both coordinates are within
``goal_tolerance`` of the goal. For code that speaks gymnasium:
``gymnasium.make("memrl_trl/PointNavigation-v0", goal=(0.3, -0.2))``, its vector envs, or TorchRL's ``GymEnv``.
Tests check that its transitions are the batched env's.

``import memrl_trl`` registers the id. gymnasium's wrappers forward no custom method, so a task is set through
``env.unwrapped.set_task(goal)``; vector envs and the other ways are in docs/task_families.md ("Gymnasium ids").
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

__all__ = ["POINT_ENV_ID", "PointNavigationGymEnv"]

POINT_ENV_ID = "memrl_trl/PointNavigation-v0"


def _finite_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


class PointNavigationGymEnv(gymnasium.Env):
    """One task of MAML's 2-D navigation: goal ``goal``, start (0, 0), horizon H.

    Args:
        goal: the task's goal ``(x, y)``; the benchmark draws it from U[-0.5, 0.5]².
        horizon: episode length H (100 in the benchmark); the episode is truncated at step H.
        max_action: half-width of the action box; actions are clipped to ``[-max_action, max_action]²``.
        goal_tolerance: ``None`` (never terminate) or tol: terminate when |s' - g| < tol in both coordinates
            (pytorch-maml-rl uses 0.01).

    Task verbs as in learn2learn: ``set_task(goal)``, ``get_task()``.
    """

    metadata = {"render_modes": []}

    def __init__(self, goal: Sequence[float] = (0.0, 0.0), horizon: int = 100, max_action: float = 0.1,
                 goal_tolerance: float | None = None):
        if not _finite_number(horizon) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1; got {horizon!r}.")
        if not _finite_number(max_action) or not max_action > 0:
            raise ValueError(f"max_action must be a finite number > 0 (the benchmark uses 0.1); got {max_action!r}.")
        if goal_tolerance is not None and (not _finite_number(goal_tolerance) or not goal_tolerance > 0):
            raise ValueError(f"goal_tolerance must be None (no termination) or a number > 0; got {goal_tolerance!r}.")
        self.horizon, self.max_action = int(horizon), float(max_action)
        self.goal_tolerance = None if goal_tolerance is None else float(goal_tolerance)
        self.goal = self._goal(goal)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-self.max_action, self.max_action, shape=(2,), dtype=np.float32)
        self._obs = np.zeros(2, dtype=np.float32)
        self._t = 0

    @staticmethod
    def _goal(goal) -> np.ndarray:
        g = np.asarray(goal, dtype=np.float32).reshape(-1)
        if g.shape != (2,) or not np.isfinite(g).all():
            raise ValueError(f"goal must be a finite position (x, y); got {goal!r}.")
        return g

    def set_task(self, goal: Sequence[float]) -> None:
        """Set the goal; it applies from the next step on (reset to start a fresh episode)."""
        self.goal = self._goal(goal)

    def get_task(self) -> np.ndarray:
        return self.goal.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs = np.zeros(2, dtype=np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (2,):
            raise ValueError(f"action must be a velocity of shape (2,); got shape {a.shape}.")
        # the policy may emit any real action; the env clips it, as the batched env does
        self._obs = (self._obs + np.clip(a, -self.max_action, self.max_action)).astype(np.float32)
        delta = self._obs - self.goal
        reward = -float(np.sqrt(np.sum(delta * delta, dtype=np.float32)))
        terminated = self.goal_tolerance is not None and bool((np.abs(delta) < self.goal_tolerance).all())
        self._t += 1
        return self._obs.copy(), reward, terminated, self._t >= self.horizon, {}
