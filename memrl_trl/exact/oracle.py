"""The exact-gradient oracle: an objective source whose objectives use the exact J_i instead of samples.

With ``exact=true`` (top-level config key) the trainer hands every meta-algorithm an :class:`ExactOracle`
instead of a :class:`~memrl_trl.adaptation.TrajectorySampler`. Both are objective sources
(:mod:`memrl_trl.adaptation.source`): the same task verbs (``num_tasks``, ``set_tasks``) and the same
``estimate(objective, θ)``, which here evaluates ``objective.exact(J, params=θ)`` with the exact J_i(θ_i) of
:class:`~memrl_trl.exact.TabularGrid`. J is differentiable, so autograd gives the exact ∇J_i(θ_i), and MAML, which
differentiates twice, gets the exact Hessian. The sampled estimator of eq. 8-9 is not used, so methods can be
compared free of sampling noise. Algorithms never ask which source they have.

The oracle keeps the sampler it wraps for sampled diagnostics (``sample``), so the trainer's and the
evaluation's sampled returns keep working unchanged.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase

from memrl_trl.envs.family import as_tasks
from memrl_trl.objectives.moreau import squared_distance
from memrl_trl.objectives.policy_gradient import exact_objective

if TYPE_CHECKING:       # an annotation only: tabular.py imports this module inside TabularGrid.oracle
    from memrl_trl.exact.tabular import TabularGrid

__all__ = ["ExactOracle"]


class ExactOracle:
    """Exact task objectives J_i(θ_i) for task-stacked parameters, with a sampler's task interface.

    Args:
        tabular: the tabular model of the env (same size, horizon, start and γ as the run).
        policy: the policy whose parameters θ are swapped in (as in :meth:`TabularGrid.policy_probs`).
        sampler: the :class:`~memrl_trl.adaptation.TrajectorySampler` of the same env, kept for sampled
            diagnostics (``sample``) and to receive the goals; optional.
        num_tasks: number of tasks when no sampler is given.

    >>> oracle = ExactOracle(TabularGrid(horizon=20), make_policy(), num_tasks=3)     # doctest: +SKIP
    >>> oracle.set_tasks(torch.tensor([[4, 4], [-4, 3], [2, -4]]))                  # doctest: +SKIP
    >>> oracle.objective(theta)["loss_objective"].backward()   # exact Σ_i ∇J_i in θ's [B] slices  # doctest: +SKIP
    """

    def __init__(self, tabular: TabularGrid, policy, sampler=None, num_tasks: int | None = None):
        if sampler is None and num_tasks is None:
            raise ValueError("ExactOracle needs either the sampler it stands in for or num_tasks.")
        if sampler is not None and num_tasks is not None and num_tasks != sampler.num_tasks:
            raise ValueError(f"num_tasks={num_tasks} disagrees with the sampler's {sampler.num_tasks} tasks; "
                             "pass only one of them.")
        self.tabular, self.policy, self.sampler = tabular, policy, sampler
        self._num_tasks = int(sampler.num_tasks if sampler is not None else num_tasks)
        self.goals: torch.Tensor | None = None

    @property
    def num_tasks(self) -> int:
        return self._num_tasks

    def set_tasks(self, tasks) -> None:
        """Task parameters ``{"goal": [B, 2]}`` (or the goals themselves), also set in the wrapped sampler's env."""
        tasks = as_tasks(tasks)
        goals = torch.as_tensor(tasks["goal"], dtype=torch.float32)
        if goals.shape != (self.num_tasks, 2):
            raise ValueError(f"set_tasks expects goals of shape [{self.num_tasks}, 2] (one cell per task); "
                             f"got {tuple(goals.shape)}.")
        if self.sampler is not None:
            self.sampler.set_tasks(tasks)
        self.goals = goals.clone()

    def expected_return(self, params: TensorDictBase) -> torch.Tensor:
        """Exact J_i(θ_i), ``[B]``, differentiable in task-stacked ``params`` ``[B]`` (shared params broadcast)."""
        if self.goals is None:
            raise RuntimeError("ExactOracle has no tasks yet: call set_tasks(goals) first.")
        if not params.batch_size:
            params = params.expand(self.num_tasks)
        if params.batch_size != torch.Size([self.num_tasks]):
            raise ValueError(f"params must be task-stacked [{self.num_tasks}] (or unstacked); "
                             f"got batch {tuple(params.batch_size)}.")
        probs = self.tabular.policy_probs(self.policy, params)
        return self.tabular.expected_return(probs, self.goals)

    def objective(self, params: TensorDictBase) -> TensorDictBase:
        """The exact counterpart of :class:`~memrl_trl.objectives.PolicyGradientLoss`'s output.

        ``loss_objective`` = -Σ_i J_i(θ_i) (its gradient is the exact -∇J_i in slice i); ``objective``,
        ``return`` (both the exact J_i, detached) and ``return_mean``.
        """
        return exact_objective(self.expected_return(params))

    def proximal_objective(self, params: TensorDictBase, anchor: TensorDictBase, lam: float) -> TensorDictBase:
        """The exact inner objective of MEMRL, -F_i(θ_i) = -J_i(θ_i) + λ/2‖θ_i - w_i‖², split into losses.

        :meth:`objective` plus ``loss_proximal`` = Σ_i λ/2‖θ_i - w_i‖² and ``proximal`` (per task, detached),
        the exact counterpart of :class:`~memrl_trl.objectives.MoreauProximalLoss`'s output.
        """
        prox = 0.5 * lam * squared_distance(params, anchor)
        return self.objective(params).set("loss_proximal", prox.sum()).set("proximal", prox.detach())

    def estimate(self, objective, params: TensorDictBase, **kwargs):
        """``objective.exact(J, params=params, **kwargs)`` with the exact J_i(θ_i) ``[B]``, differentiable in
        ``params``. This is the exact half of the objective-source protocol (:mod:`memrl_trl.adaptation.source`);
        a sampler's ``estimate`` evaluates the same objective on a fresh batch."""
        return objective.exact(self.expected_return(params), params=params, **kwargs)

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """Sampled trajectories from the wrapped sampler (diagnostics only; gradients never use them)."""
        if self.sampler is None:
            raise RuntimeError("this ExactOracle wraps no sampler; build it with ExactOracle(tabular, policy, "
                               "sampler) to draw sampled diagnostics.")
        return self.sampler.sample(params)

    def close(self) -> None:
        if self.sampler is not None:
            self.sampler.close()
