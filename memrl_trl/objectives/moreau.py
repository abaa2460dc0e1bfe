"""The Moreau-envelope inner objective (Section II) as a TorchRL ``LossModule``.

For task i and meta-parameters w, MEMRL adapts by approximately solving

    θ̂_i(w) = argmax_θ  F_i(θ; w),    F_i(θ; w) = J_i(θ) - λ/2 ‖θ - w‖²,

whose value V_i(w) = max_θ F_i(θ; w) is the Moreau envelope of J_i. Its gradient is first order:
∇V_i(w) = λ (θ̂_i(w) - w) — no Hessian, and nothing to keep from the inner steps.
:class:`MoreauProximalLoss` returns F̃ = J̃ - λ/2‖θ - w‖² (sampled J̃, eq. 8-9) as two loss terms whose sum
is -F̃, so any ``torch.optim`` optimizer minimising it ascends F̃ (Algorithm 1, step 6).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from memrl_trl.objectives.policy_gradient import PolicyGradientLoss

__all__ = ["MoreauProximalLoss", "envelope_gradient", "squared_distance"]


class _SquaredDistance(torch.autograd.Function):
    """Σ (θ - w)² over a leaf's non-batch dims, recomputing θ - w in the backward pass instead of keeping it.

    Plain autograd through ``(θ - w).pow(2)`` keeps the difference, one θ-sized buffer, from the forward to the
    backward pass. MEMRL's inner step holds only a few θ-sized buffers (θ, its gradient, temporaries), so this
    one is a sizeable share of its peak memory (``benchmarks/memory_time.py``). The backward is written with
    differentiable ops, so higher-order gradients still work.
    """

    @staticmethod
    def forward(ctx, theta: torch.Tensor, w: torch.Tensor, batch_dims: int) -> torch.Tensor:
        ctx.save_for_backward(theta, w)
        ctx.batch_dims = batch_dims
        return (theta - w).pow_(2).flatten(batch_dims).sum(-1)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        theta, w = ctx.saved_tensors
        g = grad.reshape(*grad.shape, *[1] * (theta.dim() - ctx.batch_dims))
        d = (theta - w) * (2 * g)
        return (d if ctx.needs_input_grad[0] else None), (-d if ctx.needs_input_grad[1] else None), None


def squared_distance(theta: TensorDictBase, w: TensorDictBase) -> torch.Tensor:
    """‖θ - w‖² over all parameter leaves, one value per entry of ``theta``'s batch (w broadcasts)."""
    if w.batch_size != theta.batch_size:
        w = w.expand(theta.batch_size)
    nb = theta.batch_dims
    return sum(_SquaredDistance.apply(theta.get(k), w.get(k), nb) for k in theta.keys(True, True))


def envelope_gradient(theta_hat: TensorDictBase, w: TensorDictBase, lam: float) -> TensorDictBase:
    """∇V_i(w) = λ (θ̂_i - w) for task-stacked θ̂ ``[B]`` and shared w (the first-order envelope gradient)."""
    if w.batch_size != theta_hat.batch_size:
        w = w.expand(theta_hat.batch_size)
    return (theta_hat - w) * lam


class MoreauProximalLoss(PolicyGradientLoss):
    """Inner objective of MEMRL: ``loss_objective`` = -Σ_i J̃_i(θ_i), ``loss_proximal`` = Σ_i λ/2 ‖θ_i - w‖².

    Args:
        actor_network: the policy; its own parameters are the default θ.
        lam: λ > 0, the proximal weight (the paper uses λ = 2).
        **settings: the estimator's settings (gamma, baseline, entropy_coeff, gae_lambda, normalize_advantages,
            weights, baseline_fit), as for :class:`~memrl_trl.objectives.PolicyGradientLoss`; an
            :class:`~memrl_trl.objectives.Estimator` builds this loss with ``estimator.moreau_loss(actor, lam)``.
            With ``entropy_coeff`` c > 0 the inner problem becomes max_θ J̃_i(θ) + c·Ĥ_i(θ) - λ/2‖θ - w‖².

    ``forward(td, params=theta, anchor=w)`` takes task-stacked θ ``[*T]`` and the anchor w (shared or
    ``[*T]``). Besides the two losses it returns, detached: ``objective`` (J̃ surrogate per task),
    ``proximal`` (λ/2‖θ - w‖² per task), ``return`` and ``return_mean`` (sampled discounted returns).

    >>> loss = MoreauProximalLoss(make_policy(), lam=2.0)           # doctest: +SKIP
    >>> out = loss(batch, params=theta, anchor=w)                    # doctest: +SKIP
    >>> (out["loss_objective"] + out["loss_proximal"]).backward()    # doctest: +SKIP
    """

    def __init__(self, actor_network: TensorDictModule, lam: float = 2.0, **settings):
        if not lam > 0:
            raise ValueError(f"lam must be > 0 (the proximal weight λ; Hydra: algo.lam); got {lam}.")
        super().__init__(actor_network, **settings)
        self.lam = float(lam)
        self._set_out_keys()

    def _set_out_keys(self) -> None:
        self.out_keys = ["loss_objective", "loss_proximal", "objective", "proximal", "return", "return_mean"]
        if self.entropy_coeff:
            self.out_keys += ["loss_entropy", "entropy"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        self._set_out_keys()

    def forward(self, tensordict: TensorDictBase, params: TensorDictBase | None = None,
                anchor: TensorDictBase | None = None) -> TensorDictBase:
        if anchor is None:
            raise ValueError("MoreauProximalLoss needs the anchor w: call loss(batch, params=theta, anchor=w).")
        params = self.actor_network_params if params is None else params
        return self._add_proximal(super().forward(tensordict, params), params, anchor)

    def exact(self, J: torch.Tensor, params: TensorDictBase | None = None,
              anchor: TensorDictBase | None = None) -> TensorDictBase:
        """The exact inner objective of MEMRL, -F_i(θ_i) = -J_i(θ_i) + λ/2‖θ_i - w‖², for the exact J_i ``[*T]``
        (differentiable in ``params``): :meth:`PolicyGradientLoss.exact` plus the same proximal terms as
        :meth:`forward`. This is the loss's exact entry point in the objective-source protocol
        (:mod:`memrl_trl.adaptation.source`)."""
        if anchor is None:
            raise ValueError("MoreauProximalLoss needs the anchor w: call loss.exact(J, params=theta, anchor=w).")
        params = self.actor_network_params if params is None else params
        return self._add_proximal(super().exact(J, params), params, anchor)

    def _add_proximal(self, out: TensorDictBase, params: TensorDictBase, anchor: TensorDictBase) -> TensorDictBase:
        """``loss_proximal`` = Σ_i λ/2‖θ_i - w‖² and ``proximal`` (per task, detached), added to ``out``."""
        prox = 0.5 * self.lam * squared_distance(params, anchor)
        out.set("loss_proximal", prox.sum())
        out.set("proximal", prox.detach())
        return out
