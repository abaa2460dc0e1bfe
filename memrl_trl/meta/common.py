"""Pieces the policy-gradient baselines share: the plain inner loop and the per-task gradient.

MAML, FO-MAML, Reptile and multi-task PG all adapt at evaluation time with plain policy-gradient ascent on
J̃_i (the inner solver's K and β, no proximal term), and all move w along an ascent direction with a step
size or a ``torch.optim`` meta-optimizer (:meth:`~memrl_trl.meta.MetaAlgorithm.apply_direction`, which MEMRL
uses too). Only what each computes as that direction differs, which is what their own modules contain. Their
objective is :class:`~memrl_trl.objectives.PolicyGradientLoss`, read through the objective source
(:mod:`memrl_trl.adaptation.source`): the sampled estimator of eq. 8-9 from a trajectory sampler, the exact J_i
from an exact oracle.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.adaptation.proximal import AdaptationResult, ProximalAscent, per_task_norm
from memrl_trl.distributed import TaskShard
from memrl_trl.meta.base import MetaAlgorithm, MetaStep, adaptation_metrics
from memrl_trl.objectives.estimators import Estimator

__all__ = ["PolicyGradientMeta", "like", "no_adaptation", "per_task_norm", "td_norm"]


def td_norm(td: TensorDictBase) -> float:
    """Euclidean norm over all leaves of a TensorDict."""
    return float(torch.sqrt(sum(torch.linalg.vector_norm(v).square() for v in td.values(True, True))))


def like(td: TensorDictBase, tensors, batch_size=None) -> TensorDictBase:
    """A TensorDict with ``td``'s keys holding ``tensors`` (in ``td.keys(True, True)`` order), without copies."""
    out = TensorDict(batch_size=td.batch_size if batch_size is None else batch_size)
    for key, t in zip(td.keys(True, True), tensors):
        out.set(key, t)
    return out


class PolicyGradientMeta(MetaAlgorithm):
    """Base of the baselines: w, plain-PG adaptation, and the meta update along an ascent direction.

    Args:
        policy: the policy; its parameters are w.
        inner: the inner solver; its K, β, ν and optimizer drive the plain-PG adaptation (no proximal term).
        alpha: α, the meta step size of w ← w + α · direction (or the meta-optimizer's learning rate).
        meta_batch_size: B, tasks per iteration.
        estimator: the policy-gradient estimator's settings (:class:`~memrl_trl.objectives.Estimator`; ``None``:
            the paper's eq. 8-9 with γ = 0.99).
        meta_optimizer: ``None`` for that plain step, or a ``torch.optim`` class / partial taking
            ``(params, lr=alpha)`` that receives -direction as the gradient of w.
        lr_name: the config key of the step size, for error messages (Reptile's is ``epsilon``).
        shard: this process's share of each meta-batch (:class:`~memrl_trl.distributed.TaskShard`; ``None``:
            all B tasks, one process).

    FO-MAML and multi-task PG take exactly these arguments; MAML and Reptile add checks of their own.
    """

    def __init__(self, policy, inner: ProximalAscent, alpha: float = 0.1, meta_batch_size: int = 2,
                 estimator: Estimator | None = None,
                 meta_optimizer: Callable[..., torch.optim.Optimizer] | None = None, lr_name: str = "alpha",
                 shard: TaskShard | None = None):
        super().__init__(policy, meta_batch_size, shard)
        if not alpha > 0:
            raise ValueError(f"algo.{lr_name} (the meta step size) must be > 0; got {alpha!r}.")
        self.estimator = Estimator() if estimator is None else estimator
        self.loss = self.estimator.loss(policy)
        self.inner, self.alpha = inner, float(alpha)
        self.init_meta_optimizer(meta_optimizer)

    @property
    def w(self) -> TensorDictBase:
        return self.loss.actor_network_params

    def objective(self, source, theta: TensorDictBase) -> TensorDictBase:
        """-Σ_i J̃_i(θ_i) as ``loss_objective`` (plus detached diagnostics) for task-stacked θ ``[B]``: the
        paper's estimator (eq. 8-9) on a fresh batch D ~ π(·; θ_i) from a sampler, the exact J_i from an exact
        oracle (``source.estimate``)."""
        return source.estimate(self.loss, theta)

    def adapt(self, sampler, steps: int | None = None,
              on_iterate: Callable[[TensorDictBase], None] | None = None) -> AdaptationResult:
        """K steps of plain policy-gradient ascent on each task's J̃_i from θ⁰ = w, all tasks at once
        (``on_iterate``: see :meth:`~memrl_trl.meta.MetaAlgorithm.adapt`)."""
        w = self.w.data.expand(sampler.num_tasks)
        return self.inner.solve(w, lambda theta: self.objective(sampler, theta), steps=steps, on_iterate=on_iterate)

    def meta_gradient(self, sampler) -> tuple[TensorDictBase, AdaptationResult, TensorDictBase]:
        """(ascent direction for w, the adaptation, outer diagnostics); MAML and FO-MAML define it."""
        raise NotImplementedError

    def step(self, sampler) -> MetaStep:
        """One meta-iteration: w moves along ``meta_gradient`` (Reptile and multi-task PG override this)."""
        direction, result, outer = self.meta_gradient(sampler)
        self.apply_direction(direction)
        metrics = {
            **adaptation_metrics(result, self.shard, extra={"train/outer_return": outer["return"]}),
            "train/meta_grad_norm": td_norm(direction),
        }
        return MetaStep(adaptation=result, meta_gradient=direction, metrics=metrics)

    def per_task_gradient(self, source, theta: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """(∇J̃_i(θ_i) ``[B]`` as a TensorDict shaped like θ, detached diagnostics) at task-stacked θ."""
        theta = theta.detach().clone().requires_grad_(True)
        out = self.objective(source, theta)
        leaves = list(theta.values(True, True))
        grads = torch.autograd.grad(out["loss_objective"], leaves)
        grad = like(theta, [g.neg_() for g in grads])   # loss_objective = -Σ J̃_i: the ascent direction is -grad
        diag = out.exclude("loss_objective").detach()
        return grad, diag


def no_adaptation(theta: TensorDictBase, diag: TensorDictBase, grad: TensorDictBase) -> AdaptationResult:
    """An :class:`AdaptationResult` for a step with no inner loop (θ̃ = w), so the trainer's metrics still work."""
    gnorm = per_task_norm(grad.values(True, True), theta.batch_dims)
    history = TensorDict.stack([diag.clone().set("grad_norm", gnorm)])
    return AdaptationResult(theta=theta.detach(), steps=torch.zeros(theta.batch_size, dtype=torch.long,
                                                                     device=gnorm.device),
                            grad_norm=gnorm, history=history)
