"""Task distributions p over goals (Algorithm 1, step 3: sample a batch of tasks i ~ p).

A sampler draws the goals of one meta-batch (``sample``) and names the goals used for evaluation
(``eval_goals``). Both samplers take the torch generator to draw from, so a run's randomness lives in
one place and is checkpointed with it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from memrl_trl.envs.grid_navigation import check_goals

__all__ = ["FixedTaskSampler", "UniformTaskSampler", "TaskSampler"]


class TaskSampler:
    """Base class: a finite set of training goals, sampled without replacement, and evaluation goals."""

    train_goals: torch.Tensor

    def sample(self, num_tasks: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``num_tasks`` distinct training goals ``[num_tasks, 2]``, uniformly at random."""
        n = len(self.train_goals)
        if not 1 <= num_tasks <= n:
            raise ValueError(
                f"cannot sample {num_tasks} distinct tasks from {n} training goals; "
                f"set algo.meta_batch_size to a value in [1, {n}]."
            )
        idx = torch.randperm(n, generator=generator)[:num_tasks]
        return self.train_goals[idx].clone()

    def eval_goals(self) -> torch.Tensor:
        raise NotImplementedError


class FixedTaskSampler(TaskSampler):
    """The paper's setting: a fixed list of goals, used both for meta-training and evaluation.

    Args:
        goals: ``[n, 2]`` integer cells.
        size: grid half-width, to check the goals lie on the grid.
    """

    def __init__(self, goals: Sequence[Sequence[int]], size: int = 5):
        self.train_goals = check_goals(torch.as_tensor(goals), size, name="tasks.goals")

    def eval_goals(self) -> torch.Tensor:
        return self.train_goals.clone()


class UniformTaskSampler(TaskSampler):
    """Goals uniform over the grid's cells, with a reproducible train / held-out split.

    Args:
        size: grid half-width; the cells are ``{-size..size}²``.
        held_out_fraction: share of cells kept out of meta-training and used for evaluation.
        split_seed: seed of the split, independent of the run's seed so that every run sees the same split.
        num_eval_tasks: evaluate on this many held-out goals (the first of a fixed shuffle); ``None`` for all.
    """

    def __init__(self, size: int = 5, held_out_fraction: float = 0.2, split_seed: int = 0,
                 num_eval_tasks: int | None = None):
        if not 0.0 < held_out_fraction < 1.0:
            raise ValueError(f"tasks.held_out_fraction must be in (0, 1); got {held_out_fraction}.")
        r = torch.arange(-size, size + 1, dtype=torch.float32)
        cells = torch.cartesian_prod(r, r)
        perm = torch.randperm(len(cells), generator=torch.Generator().manual_seed(split_seed))
        n_held = max(1, round(held_out_fraction * len(cells)))
        self.held_out_goals = cells[perm[:n_held]]
        self.train_goals = cells[perm[n_held:]]
        if num_eval_tasks is not None and not 1 <= num_eval_tasks <= n_held:
            raise ValueError(f"tasks.num_eval_tasks must be in [1, {n_held}] (the held-out goals); "
                             f"got {num_eval_tasks}.")
        self.num_eval_tasks = num_eval_tasks

    def eval_goals(self) -> torch.Tensor:
        return self.held_out_goals[: self.num_eval_tasks].clone()
