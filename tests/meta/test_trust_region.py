"""MAML-TRPO's trust-region pieces against answers known in closed form, and one step of it on 2-D navigation."""

import pytest
import torch
from torch.distributions import Independent, Normal, kl_divergence

from memrl_trl.meta.maml_trpo import adapted_kl_product
from memrl_trl.meta.trust_region import (
    TrustRegion,
    backtracking_line_search,
    conjugate_gradient,
    kl_fisher_product,
    scale_to_trust_region,
)


@pytest.fixture
def float64():
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(torch.float32)


def test_conjugate_gradient_solves_a_known_spd_system(float64):
    g = torch.Generator().manual_seed(0)
    M = torch.randn(6, 6, generator=g)
    A = M @ M.T + 0.5 * torch.eye(6)
    b = torch.randn(6, generator=g)
    x = conjugate_gradient(lambda v: A @ v, b, iters=6, residual_tol=0.0)   # exact in n steps (in exact arithmetic)
    torch.testing.assert_close(x, torch.linalg.solve(A, b), rtol=1e-7, atol=1e-9)
    # fewer iterations than dimensions: an approximation, and a worse one
    assert (A @ conjugate_gradient(lambda v: A @ v, b, iters=2) - b).norm() > 1e-6


def test_kl_fisher_product_is_the_hand_fisher_of_a_linear_gaussian_policy(float64):
    """π(a|s) = N(W s, diag(exp(2 ρ))): at φ = φ_old the Hessian of mean_s KL(π_φ ‖ π_old) is block-diagonal,
    I_A ⊗ (1/N) Σ_s s sᵀ / σ² for W (row by row) and 2 I_A for the log-stds ρ (no cross terms)."""
    g = torch.Generator().manual_seed(1)
    N, S, A = 7, 3, 2
    states = torch.randn(N, S, generator=g)
    W = torch.randn(A, S, generator=g).requires_grad_(True)
    rho = (0.3 * torch.randn(A, generator=g)).requires_grad_(True)

    def dist(W, rho):
        return Independent(Normal(states @ W.T, rho.exp().expand(N, A)), 1)

    old = dist(W.detach(), rho.detach())
    product = kl_fisher_product(kl_divergence(dist(W, rho), old).mean(), [W, rho])
    sigma2 = (2 * rho.detach()).exp()
    cov = states.T @ states / N
    F_W = torch.block_diag(*[cov / sigma2[a] for a in range(A)])
    F = torch.block_diag(F_W, 2 * torch.eye(A))
    for _ in range(3):
        v = torch.randn(A * S + A, generator=g)
        fw, frho = product([v[:A * S].view(A, S), v[A * S:]])
        torch.testing.assert_close(torch.cat([fw.reshape(-1), frho]), F @ v)


def test_adapted_kl_product_equals_the_double_backward_hessian_of_the_kl_through_the_inner_step(float64):
    """Jᵀ F J v with J the inner step's Jacobian equals pytorch-maml-rl's double backward through the whole KL."""
    g = torch.Generator().manual_seed(2)
    N, S, A, beta = 9, 3, 2, 0.3
    states, targets = torch.randn(N, S, generator=g), torch.randn(N, A, generator=g)
    w = torch.randn(A, S, generator=g).requires_grad_(True)

    def inner_step(w):          # θ(w) = w + β ∇f(w), f non-quadratic so that J depends on w
        f = -(torch.tanh(states @ w.T) - targets).pow(2).sum()
        return w + beta * torch.autograd.grad(f, w, create_graph=True)[0]

    def kl(theta, theta_old):
        return kl_divergence(Normal(torch.tanh(states @ theta.T), 0.5),
                             Normal(torch.tanh(states @ theta_old.T), 0.5)).sum(-1).mean()

    theta = inner_step(w)
    theta_old = theta.detach()
    phi = theta_old.clone().requires_grad_(True)
    product = adapted_kl_product([theta], [w], kl_fisher_product(kl(phi, theta_old), [phi]))
    grad = torch.autograd.grad(kl(inner_step(w), theta_old), w, create_graph=True)[0]
    for _ in range(3):
        v = torch.randn(A, S, generator=g)
        full = torch.autograd.grad((grad * v).sum(), w, retain_graph=True)[0]
        torch.testing.assert_close(product([v])[0], full)
        assert full.abs().max() > 1e-3         # a non-trivial product


def test_scale_to_trust_region_puts_the_quadratic_kl_model_at_max_kl(float64):
    A = torch.diag(torch.tensor([1.0, 4.0, 9.0]))
    s = scale_to_trust_region(torch.tensor([1.0, -1.0, 2.0]), lambda v: A @ v, 0.01)
    torch.testing.assert_close(0.5 * s @ A @ s, torch.tensor(0.01))


def test_line_search_rejects_steps_that_break_the_bound_or_do_not_improve():
    tried = []

    def breaks_bound(fraction):     # improves at every fraction; KL = 4δ fraction², within δ once fraction < 1/2
        tried.append(fraction)
        return -fraction, 4 * 0.01 * fraction ** 2

    fraction, steps, loss, kl = backtracking_line_search(breaks_bound, 0.0, 0.01, max_steps=15, ratio=0.8)
    assert steps == 5 and fraction == pytest.approx(0.8 ** 4) and kl < 0.01 and loss < 0.0
    assert tried == pytest.approx([0.8 ** k for k in range(5)])
    # within the bound but never improving: no step, after every try
    fraction, steps, _, _ = backtracking_line_search(lambda f: (1.0 + f, 0.0), 1.0, 0.01, max_steps=4, ratio=0.5)
    assert fraction is None and steps == 4


@pytest.mark.parametrize("settings, match", [
    ({"max_kl": 0.0}, "max_kl"), ({"cg_iters": 0}, "cg_iters"), ({"cg_damping": -1.0}, "cg_damping"),
    ({"ls_max_steps": 0}, "ls_max_steps"), ({"ls_backtrack_ratio": 1.0}, "ls_backtrack_ratio"),
])
def test_bad_trust_region_settings_say_which_key(settings, match):
    with pytest.raises(ValueError, match=match):
        TrustRegion(**settings)


def test_a_maml_trpo_step_on_point_navigation_keeps_the_kl_bound():
    """One meta-step on a small 2-D navigation batch: the KL before the step is 0 (the adapted policies are
    π_old), an accepted step improves the surrogate within max-KL, and a rejected one leaves w unchanged."""
    from memrl_trl import trainer
    from tests.helpers import compose_cfg

    cfg = compose_cfg(["experiment=point_nav", "algo=maml_trpo", "algo.meta_batch_size=3",
                       "env.num_trajectories=4", "env.horizon=20", "policy.hidden=8"])
    parts = trainer.build(cfg)
    try:
        algo, sampler = parts.algo, parts.train_sampler
        sampler.set_tasks(parts.tasks.sample(3, generator=parts.task_rng))
        w0 = algo.w.data.clone()
        step = algo.step(sampler)
        m = step.metrics
        assert m["train/kl_before"] == pytest.approx(0.0, abs=1e-6)
        moved = max(float((algo.w.data.get(k) - w0.get(k)).abs().max()) for k in w0.keys(True, True))
        if m["train/line_search_steps"] > 0:
            assert 0.0 < m["train/kl_after"] < 0.01 and m["train/surrogate_improvement"] > 0.0 and moved > 0.0
        else:
            assert moved == 0.0
        assert step.post_batch is not None and step.post_batch.batch_size[0] == 3
    finally:
        parts.close()
