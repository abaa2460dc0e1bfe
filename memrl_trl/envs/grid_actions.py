"""The navigation grid's five moves, in a module of their own that imports only torch.

Both the env (:mod:`memrl_trl.envs.grid_navigation`) and its tabular model (:mod:`memrl_trl.exact.tabular`) read
them; kept here, neither has to import the other at module level (the env reaches its model inside
``exact_model``), so the two form no import cycle.
"""

from __future__ import annotations

import torch

__all__ = ["ACTIONS", "ACTION_NAMES"]

#: Moves in the paper's order: pause, up, down, right, left (x is the first coordinate).
ACTIONS = torch.tensor([[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0]], dtype=torch.float32)
ACTION_NAMES = ("pause", "up", "down", "right", "left")
