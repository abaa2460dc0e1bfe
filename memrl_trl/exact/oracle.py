"""The exact-gradient oracle: a stand-in for a trajectory sampler whose objective is the exact J_i.

With ``exact=true`` (top-level config key) the trainer hands every meta-algorithm an :class:`ExactOracle`
instead of a :class:`~memrl_trl.adaptation.TrajectorySampler`. It offers the same task verbs
(``num_tasks``, ``set_tasks``), and algorithms that find one build their objectives from
:meth:`ExactOracle.objective` — the exact J_i(θ_i) of :class:`~memrl_trl.exact.TabularGrid`, differentiable, so
autograd gives the exact ∇J_i(θ_i) (and, differentiated twice, the exact Hessian that MAML needs) — instead
of the sampled estimator of eq. 8-9. Methods can then be compared free of sampling noise.

The oracle keeps the sampler it wraps for sampled diagnostics (``sample``), so the trainer's and the
evaluation's sampled returns keep working unchanged.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.envs.family import as_tasks
from memrl_trl.exact.tabular import TabularGrid
from memrl_trl.objectives.moreau import squared_distance

__all__ = ["ExactOracle", "is_exact"]


def is_exact(source) -> bool:
    """Whether ``source`` (a sampler or an oracle) gives exact objectives."""
    return isinstance(source, ExactOracle)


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
        J = self.expected_return(params)
        return TensorDict(
            loss_objective=-J.sum(),
            objective=J.detach(),
            **{"return": J.detach()},
            return_mean=J.detach().mean(),
        )

    def proximal_objective(self, params: TensorDictBase, anchor: TensorDictBase, lam: float) -> TensorDictBase:
        """The exact inner objective of MEMRL, -F_i(θ_i) = -J_i(θ_i) + λ/2‖θ_i - w_i‖², split into losses.

        :meth:`objective` plus ``loss_proximal`` = Σ_i λ/2‖θ_i - w_i‖² and ``proximal`` (per task, detached),
        the exact counterpart of :class:`~memrl_trl.objectives.MoreauProximalLoss`'s output.
        """
        prox = 0.5 * lam * squared_distance(params, anchor)
        return self.objective(params).set("loss_proximal", prox.sum()).set("proximal", prox.detach())

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """Sampled trajectories from the wrapped sampler (diagnostics only; gradients never use them)."""
        if self.sampler is None:
            raise RuntimeError("this ExactOracle wraps no sampler; build it with ExactOracle(tabular, policy, "
                               "sampler) to draw sampled diagnostics.")
        return self.sampler.sample(params)

    def close(self) -> None:
        if self.sampler is not None:
            self.sampler.close()
