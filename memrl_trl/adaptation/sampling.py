"""Trajectory batches for task-stacked policies, from a TorchRL ``Collector``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

__all__ = ["TrajectorySampler"]


class TrajectorySampler:
    """Collects one episode per sub-env of a ``[B, D]`` env, with per-task parameters θ ``[B]``.

    The collector is built once with ``reset_at_each_iter=True`` and ``frames_per_batch = B·D·H``, so every
    batch is exactly one fresh episode per sub-env and picks up goals set since the last batch (the torchrl
    notes, §2.2). ``sample(theta)`` swaps the task-stacked parameters into the policy for the duration of the
    collection; the task-batched layers (``memrl_trl.modules``) apply task i's parameters to row i.

    Args:
        env: a :class:`~memrl_trl.envs.GridNavigationEnv` (or any fixed-horizon env with a ``[B, D]`` batch
            and ``horizon``/``set_task``).
        policy: the TorchRL policy whose parameters ``theta`` replaces.
    """

    def __init__(self, env, policy):
        self.env, self.policy = env, policy
        self.collector = Collector(
            env, policy,
            frames_per_batch=env.batch_size.numel() * env.horizon,
            total_frames=-1,
            reset_at_each_iter=True,
            track_traj_ids=False,
            exploration_type=ExplorationType.RANDOM,
            # Keep the raw env: the MLP policy needs no InitTracker (see the torchrl notes, §2.4).
            auto_register_policy_transforms=False,
        )
        self._batches = iter(self.collector)

    @property
    def num_tasks(self) -> int:
        return self.env.batch_size[0]

    def set_tasks(self, goals: torch.Tensor) -> None:
        """Goals ``[B, 2]`` for the next batches."""
        self.env.set_task(goals)

    @torch.no_grad()
    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """A ``[B, D, H]`` batch of trajectories from π(·; θ_i) on task i (``params`` ``[B]`` or shared)."""
        if params is None:
            return next(self._batches)
        with params.detach().to_module(self.policy, preserve_module_state=False):
            return next(self._batches)

    def close(self) -> None:
        self.collector.shutdown()
