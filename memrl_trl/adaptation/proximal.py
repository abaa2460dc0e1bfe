"""Inner solver of MEMRL: approximate maximisation of F̃_i(θ; w) = J̃_i(θ) - λ/2‖θ - w‖².

Algorithm 1, step 6, with Section II-B's inexact optimizer: θ⁰ = w and

    θ^{k+1} = θ^k + β ∇F̃_i(θ^k),     ∇F̃_i(θ^k) = ∇J̃_i(D^k; θ^k) - λ(θ^k - w),

where D^k is a fresh batch sampled from π(·; θ^k). Task i stops after K steps or as soon as
‖∇F̃_i(θ^k)‖ ≤ ν. All B tasks are solved at once: θ is one task-stacked TensorDict ``[B]`` and each step is one
batched sampling call, one backward pass and one TensorDict update.

A gradient norm that is NaN or Inf (the iterates diverged, typically because β is too large for the task's
rewards) stops the solve with a :class:`~memrl_trl.validation.NonFiniteError` that names the inner step and the
tasks: read as a number, NaN ≤ ν is false, so the ν rule would otherwise stop such a task silently at θ = NaN.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.validation import NonFiniteError

__all__ = ["AdaptationResult", "ProximalAscent", "per_task_norm"]


@dataclass
class AdaptationResult:
    """What the inner solver returns.

    Attributes:
        theta: θ̃ ``[B]``, the approximate maximisers (detached).
        steps: ``[B]`` number of inner steps each task took (≤ K).
        grad_norm: ``[B]`` ‖∇F̃_i‖ at the last point evaluated.
        history: ``[k]`` stack of the objective's detached diagnostics at each evaluated θ^k (k = 0 is w).
    """

    theta: TensorDictBase
    steps: torch.Tensor
    grad_norm: torch.Tensor
    history: TensorDictBase


def _per_leaf(mask: torch.Tensor, p: torch.Tensor, batch_dims: int) -> torch.Tensor:
    """A per-task ``[B]`` mask shaped to broadcast against a task-stacked leaf ``[B, ...]``."""
    return mask.view(*mask.shape, *[1] * (p.dim() - batch_dims))


def per_task_norm(tensors, batch_dims: int) -> torch.Tensor:
    """Per-task Euclidean norm over leaves ``[*T, ...]``, ``[*T]``: ‖g_i‖ over all leaves of task i."""
    # A norm reduction, not g.pow(2).flatten(...): that makes a θ-sized temporary, and flatten copies the
    # non-contiguous gradients of transposed weights once more (benchmarks/memory_time.py).
    return torch.sqrt(sum(torch.linalg.vector_norm(g, dim=tuple(range(batch_dims, g.dim()))).square()
                          for g in tensors))


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


class ProximalAscent:
    """K steps of (stochastic) gradient ascent on F̃, all tasks at once, with the ν stop rule.

    Args:
        steps: K ≥ 1, the maximum number of inner steps (the paper uses K = 8).
        beta: β > 0, the inner step size (the paper uses β = 0.02).
        nu: ν ≥ 0; a task stops as soon as ‖∇F̃_i‖ ≤ ν (0 never stops early).
        optimizer: ``None`` for the paper's plain ascent, or a ``torch.optim`` optimizer class / partial
            taking ``(params, lr=beta)``, e.g. ``functools.partial(torch.optim.Adam, betas=(0.9, 0.99))``.
            Optimizers are elementwise per task here, so task i's update only sees task i's gradient.

    ``solve(w, objective)`` calls ``objective(theta)`` at every step; it must return a TensorDict whose
    ``loss_*`` entries sum to -Σ_i F̃_i(θ_i) (e.g. :class:`~memrl_trl.objectives.MoreauProximalLoss` on a fresh
    batch). Other entries are kept, detached, in the result's ``history``. :meth:`stop_rule` is the ν rule and
    the divergence check of one step, which MAML's differentiable inner loop shares.
    """

    def __init__(self, steps: int = 8, beta: float = 0.02, nu: float = 0.0,
                 optimizer: Callable[..., torch.optim.Optimizer] | None = None):
        if not _is_number(steps) or not math.isfinite(steps) or int(steps) != steps or steps < 1:
            raise ValueError(f"inner.steps (K) must be an integer >= 1; got {steps!r}.")
        if not _is_number(beta) or not math.isfinite(beta) or not beta > 0:
            raise ValueError(f"inner.beta (the inner step size β) must be > 0 and finite; got {beta!r}.")
        if not _is_number(nu) or not math.isfinite(nu) or not nu >= 0:
            raise ValueError(f"inner.nu (the stopping tolerance ν) must be >= 0 and finite; got {nu!r}.")
        self.steps, self.beta, self.nu, self.optimizer = int(steps), float(beta), float(nu), optimizer

    def solve(self, w: TensorDictBase, objective: Callable[[TensorDictBase], TensorDictBase],
              steps: int | None = None,
              on_iterate: Callable[[TensorDictBase], None] | None = None) -> AdaptationResult:
        """Adapt task-stacked anchors ``w`` ``[B]``.

        Args:
            w: the anchors, θ⁰ = w.
            objective: ``theta -> TensorDict`` (see the class docstring), called once per step at θ^k.
            steps: overrides K (e.g. for adaptation curves).
            on_iterate: called with a detached copy of every iterate θ^k at which ``objective`` is evaluated, in
                order (θ⁰ = w first), before that evaluation. The evaluators record adaptation curves with it.
                It draws no random numbers, so the solve is the same with or without it.
        """
        K = self.steps if steps is None else int(steps)
        theta = w.detach().clone().requires_grad_(True)
        leaves = list(theta.values(True, True))
        nb = theta.batch_dims
        opt = self.optimizer(leaves, lr=self.beta) if self.optimizer is not None else None
        dev = leaves[0].device if leaves else None      # the per-task bookkeeping lives with θ (CPU or GPU)
        active = torch.ones(theta.batch_size, dtype=torch.bool, device=dev)
        taken = torch.zeros(theta.batch_size, dtype=torch.long, device=dev)
        history = []
        for k in range(K):
            if on_iterate is not None:
                on_iterate(theta.detach().clone())   # a copy: the steps below update θ in place
            out = objective(theta)
            loss_keys = [key for key in out.keys() if key.startswith("loss_")]
            grads = torch.autograd.grad(sum(out[key] for key in loss_keys), leaves)  # ∇(-F̃), task i in slice i
            gnorm = per_task_norm(grads, nb)
            history.append(out.exclude(*loss_keys).detach().set("grad_norm", gnorm))
            any_active, all_active = self.stop_rule(k, gnorm, active, w)
            if not any_active:
                break
            with torch.no_grad():
                if opt is None and all_active:
                    torch._foreach_add_(leaves, list(grads), alpha=-self.beta)   # every task steps: one fused call
                elif opt is None:
                    for p, g in zip(leaves, grads):
                        p.sub_(self.beta * _per_leaf(active, p, nb) * g)
                else:
                    before = [p.detach().clone() for p in leaves]
                    for p, g in zip(leaves, grads):
                        p.grad = g
                    opt.step()
                    for p, b in zip(leaves, before):   # tasks that have stopped stay where they are
                        p.copy_(torch.where(_per_leaf(active, p, nb), p, b))
                        p.grad = None
            # Free this step's gradient before the next step builds its graph: otherwise two θ-sized gradients
            # are alive at the next backward pass and the peak memory grows from K = 1 to K >= 2.
            del grads
            taken += active.long()
        return AdaptationResult(
            theta=theta.detach(),
            steps=taken,
            grad_norm=history[-1]["grad_norm"],
            history=TensorDict.stack(history) if history else TensorDict(batch_size=[0]),
        )

    def stop_rule(self, k: int, gnorm: torch.Tensor, active: torch.Tensor, w: TensorDictBase) -> tuple[bool, bool]:
        """The decisions of inner step ``k`` from the per-task gradient norms ``gnorm`` ``[B]`` at θ^k.

        Clears, in place, ``active`` for every task with ‖∇F̃_i(θ^k)‖ ≤ ν, and raises
        :class:`~memrl_trl.validation.NonFiniteError` (naming the step, the tasks and the step size, see
        :meth:`_diverged`) when a norm is NaN or Inf. Returns (whether any task is still active, whether all
        are), read in one host sync. ``w`` is the solve's anchor, named in the message.
        """
        active &= gnorm > self.nu
        nonfinite, any_active, all_active = torch.stack(
            [~torch.isfinite(gnorm).all(), active.any(), active.all()]).tolist()
        if nonfinite:
            raise NonFiniteError(self._diverged(k, gnorm, w))
        return any_active, all_active

    def _diverged(self, k: int, gnorm: torch.Tensor, w: TensorDictBase) -> str:
        """The message of a non-finite gradient norm at inner step ``k``."""
        bad = (~torch.isfinite(gnorm)).nonzero().reshape(-1).tolist()
        values = ", ".join(f"{v:.3g}" for v in gnorm[~torch.isfinite(gnorm)].tolist()[:3])
        if k == 0:
            largest = max((float(p.detach().abs().max()) for p in w.values(True, True)), default=float("nan"))
            return (f"the inner gradient norm ‖∇F̃_i(θ^0)‖ is not finite ({values}) for task(s) {bad} at θ^0 = w, "
                    f"before any inner step (the largest |w| is {largest:.3g}). Likely cause: w diverged (a meta "
                    f"step size such as algo.alpha too large for these rewards), or the rewards or observations are "
                    f"not finite.")
        solver = "" if self.optimizer is None else " (with its inner.optimizer)"
        return (f"the inner gradient norm ‖∇F̃_i(θ^{k})‖ is not finite ({values}) for task(s) {bad} after {k} inner "
                f"step(s) of size β={self.beta:g}: the iterates θ^k diverged. Likely cause: the inner step size "
                f"inner.beta={self.beta:g}{solver} is too large for these rewards; lower inner.beta (or set "
                f"estimator.normalize_advantages=true, which makes steps free of reward units).")
