"""The objective-source protocol: how algorithms and evaluators get J_i at task-stacked θ, sampled or exact.

Every meta-algorithm and evaluator reaches its tasks through one object, an *objective source*. The library has
two: :class:`~memrl_trl.adaptation.TrajectorySampler`, which samples trajectories (the default), and
:class:`~memrl_trl.exact.ExactOracle` (``exact=true``), which gives the exact J_i by dynamic programming. Both offer:

* ``num_tasks`` and ``set_tasks(tasks)``: the B tasks. Task i owns slice i of task-stacked parameters θ ``[B]``.
* ``sample(params)``: a ``[B, D, H]`` batch of trajectories of π(·; θ_i) on task i. The oracle draws it from
  the sampler it wraps, and uses it only for sampled diagnostics.
* ``estimate(objective, params, **kwargs)``: an objective's value at ``params``. The sampler calls
  ``objective(batch, params=params, **kwargs)`` on a fresh batch D ~ π(·; θ_i), which gives the sampled estimator
  of eq. 8-9. The oracle calls ``objective.exact(J, params=params, **kwargs)`` with the exact J_i(θ_i) ``[B]``,
  which is differentiable in ``params``, so autograd gives the exact ∇J_i and, for MAML, the exact Hessian.
* ``close()``.

An *objective* is what an algorithm hands to ``estimate``: an object with these two entry points, returning the
same kind of output from either. The library's objectives are
:class:`~memrl_trl.objectives.PolicyGradientLoss` (-Σ_i J̃_i),
:class:`~memrl_trl.objectives.MoreauProximalLoss` (-Σ_i F̃_i, Algorithm 1, step 6) and MAML's
:class:`~memrl_trl.meta.maml.DiceObjective`. An algorithm writes its objective once and calls
``source.estimate(objective, θ)``. It never asks which source it was given. A new source (another exact model, a
replay buffer) implements this protocol, and every algorithm runs on it unchanged.

A source that samples gets ``estimate`` from :class:`SampledSource`, which evaluates the objective on
``self.sample(params)``. :class:`~memrl_trl.adaptation.TrajectorySampler` is built on it, and so is any wrapper that
records or replays batches.

An algorithm's adaptation evaluates its objective once per inner step, at θ^k. The evaluators record these
iterates through the ``on_iterate`` hook of ``adapt`` and
:meth:`~memrl_trl.adaptation.ProximalAscent.solve`, not through the source.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase

__all__ = ["ExactSource", "Objective", "ObjectiveSource", "SampledSource", "SamplingSource"]


@runtime_checkable
class Objective(Protocol):
    """What ``ObjectiveSource.estimate`` evaluates: the same quantity from a sampled batch or from the exact J."""

    def __call__(self, batch: TensorDictBase, params: TensorDictBase, **kwargs) -> Any:
        """The objective on a ``[B, D, H]`` batch drawn from π(·; θ_i) (the sampled estimator)."""

    def exact(self, J: torch.Tensor, params: TensorDictBase, **kwargs) -> Any:
        """The objective given the exact J_i(θ_i) ``[B]``, differentiable in ``params``."""


@runtime_checkable
class ObjectiveSource(Protocol):
    """The tasks an algorithm adapts to and the objective values it reads from them (see the module docstring)."""

    @property
    def num_tasks(self) -> int:
        """B, the number of tasks (the batch size of task-stacked θ)."""

    def set_tasks(self, tasks) -> None:
        """Set the task parameters ``[B]`` for the next calls."""

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """A ``[B, D, H]`` batch of trajectories of π(·; θ_i) on task i (``None``: the policy's own parameters)."""

    def estimate(self, objective: Objective, params: TensorDictBase, **kwargs) -> Any:
        """``objective`` at task-stacked ``params``: sampled (``objective(batch, ...)``) or exact
        (``objective.exact(J, ...)``)."""

    def close(self) -> None:
        """Release the source's resources (a Collector's workers)."""


@runtime_checkable
class SamplingSource(Protocol):
    """The one verb an algorithm that needs trajectories themselves (MAML-TRPO's post-adaptation batch) asks of
    its source; the exact oracle has it too, for sampled diagnostics, so pair it with :class:`ExactSource`."""

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """A ``[B, D, H]`` batch of trajectories of π(·; θ_i) on task i."""


@runtime_checkable
class ExactSource(Protocol):
    """A source whose objectives see the exact J_i (:class:`~memrl_trl.exact.ExactOracle`, ``exact=true``)."""

    def expected_return(self, params: TensorDictBase) -> torch.Tensor:
        """Exact J_i(θ_i) ``[B]``, differentiable in task-stacked ``params``."""


class SampledSource:
    """The sampled half of the protocol for any class with ``sample(params)``: ``estimate`` evaluates the
    objective on a fresh batch D ~ π(·; θ_i), ``objective(self.sample(params), params=params, **kwargs)``, the
    sampled estimator of eq. 8-9. :class:`~memrl_trl.adaptation.TrajectorySampler` inherits it. A wrapper that
    records, replays or checks batches only overrides ``sample``, and every algorithm's objective goes through it.
    """

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        raise NotImplementedError

    def estimate(self, objective: Objective, params: TensorDictBase, **kwargs) -> Any:
        """``objective`` on a fresh batch drawn at ``params``: ``objective(self.sample(params), params=params,
        **kwargs)``."""
        return objective(self.sample(params), params=params, **kwargs)
