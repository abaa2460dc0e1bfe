"""The paper's grid task as a plain ``gymnasium.Env`` (one task, one trajectory), registered with gymnasium.

This is the same MDP as :class:`~memrl_trl.envs.GridNavigationEnv` (Section IV: cells ``{-size..size}²``,
moves pause/up/down/right/left, reward exp(-‖s' - s*‖₁), fixed horizon H ending by truncation), for code
that speaks gymnasium: ``gymnasium.make("memrl_trl/GridNavigation-v0", goal=(4, 4))``, its vector envs, or
TorchRL's ``GymEnv``. ``benchmarks/throughput.py`` uses it for the per-task loop that meta-RL libraries
built on gym environments run (one task at a time, a vector env of D copies per task); tests check that
its transitions are the batched env's.

``import memrl_trl`` registers the id. gymnasium's wrappers forward no custom method, so a task is set through
``env.unwrapped.set_task(goal)``; vector envs and the other ways are in docs/task_families.md ("Gymnasium ids").
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from memrl_trl.envs.grid_actions import ACTIONS

__all__ = ["ENV_ID", "GridNavigationGymEnv"]

ENV_ID = "memrl_trl/GridNavigation-v0"

_MOVES = ACTIONS.numpy().astype(np.float32)


class GridNavigationGymEnv(gymnasium.Env):
    """One task of the paper's grid: goal ``goal``, start ``start`` (a cell or ``"uniform"``), horizon H.

    Args:
        goal: the task's goal cell ``(x, y)``.
        size: grid half-width (cells ``{-size..size}²``).
        horizon: episode length H (the episode is truncated at step H, never terminated).
        start: an ``(x, y)`` cell, or ``"uniform"`` for a start drawn from ``self.np_random``.

    Task verbs as in learn2learn: ``set_task(goal)``, ``get_task()``.
    """

    metadata = {"render_modes": []}

    def __init__(self, goal: Sequence[int] = (0, 0), size: int = 5, horizon: int = 20,
                 start: str | Sequence[int] = (0, 0)):
        if int(size) != size or size < 1 or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"size and horizon must be integers >= 1; got size={size!r}, horizon={horizon!r}.")
        self.size, self.horizon = int(size), int(horizon)
        if isinstance(start, str) and start != "uniform":
            raise ValueError(f"start must be 'uniform' or an (x, y) cell; got {start!r}.")
        self.start = start if isinstance(start, str) else self._cell(start, "start")
        self.goal = self._cell(goal, "goal")
        self.observation_space = spaces.Box(-float(size), float(size), shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(len(_MOVES))
        self._obs = np.zeros(2, dtype=np.float32)
        self._t = 0

    def _cell(self, cell, name: str) -> np.ndarray:
        c = np.asarray(cell, dtype=np.float32).reshape(-1)
        if c.shape != (2,) or not np.array_equal(c, np.round(c)) or np.abs(c).max() > self.size:
            raise ValueError(f"{name} must be an integer cell (x, y) in [-{self.size}, {self.size}]²; got {cell!r}.")
        return c

    def set_task(self, goal: Sequence[int]) -> None:
        """Set the goal; it applies from the next step on (reset to start a fresh episode)."""
        self.goal = self._cell(goal, "goal")

    def get_task(self) -> np.ndarray:
        return self.goal.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if isinstance(self.start, str):          # "uniform"
            self._obs = self.np_random.integers(-self.size, self.size + 1, size=2).astype(np.float32)
        else:
            self._obs = self.start.copy()
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        a = int(action)
        if not 0 <= a < len(_MOVES):
            raise ValueError(f"action must be an index in 0..{len(_MOVES) - 1} (pause, up, down, right, left); "
                             f"got {action!r}.")
        self._obs = np.clip(self._obs + _MOVES[a], -self.size, self.size).astype(np.float32)
        reward = float(np.exp(-np.abs(self._obs - self.goal).sum()))
        self._t += 1
        return self._obs.copy(), reward, False, self._t >= self.horizon, {}
