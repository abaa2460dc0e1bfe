import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.adaptation import ProximalAscent
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import MoreauProximalLoss, PolicyGradientLoss, envelope_gradient, squared_distance
from tests.quadratic import random_problem


def test_envelope_gradient_matches_finite_differences_of_V():
    """Moreau identity ∇V(w) = λ(θ̂(w) - w), with θ̂ from the library's inner solver."""
    lam, B, d = 2.0, 2, 4
    problem, w = random_problem(B, d)
    w_td = TensorDict(theta=w.expand(B, d).clone(), batch_size=[B])
    solver = ProximalAscent(steps=3000, beta=0.05)
    theta_hat = solver.solve(w_td, problem.objective(w_td, lam)).theta
    torch.testing.assert_close(theta_hat["theta"], problem.prox(w.expand(B, d), lam), atol=1e-8, rtol=0)
    grad = envelope_gradient(theta_hat, w_td, lam)["theta"]
    eps = 1e-5
    fd = torch.stack([
        (problem.envelope(w + eps * e, lam) - problem.envelope(w - eps * e, lam)) / (2 * eps)
        for e in torch.eye(d, dtype=w.dtype)
    ], -1)                                                              # [B, d]: ∇V_i per task
    torch.testing.assert_close(grad, fd, atol=1e-7, rtol=1e-6)


def test_envelope_gradient_is_lambda_times_displacement():
    w = TensorDict(a=torch.tensor([1.0, 2.0]), batch_size=[])
    theta = TensorDict(a=torch.tensor([[2.0, 2.0], [0.0, 4.0]]), batch_size=[2])
    torch.testing.assert_close(envelope_gradient(theta, w, 3.0)["a"], torch.tensor([[3.0, 0.0], [-3.0, 6.0]]))
    torch.testing.assert_close(squared_distance(theta, w), torch.tensor([1.0, 5.0]))


def _batch(actor, goals, D=4, H=6):
    env = GridNavigationEnv(num_tasks=len(goals), num_trajectories=D, horizon=H, goals=goals)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        return env.rollout(H, actor, break_when_any_done=False)


def test_moreau_loss_is_pg_loss_plus_the_proximal_term(paper_goals):
    actor = make_policy(hidden=8, seed=0)
    w = TensorDict.from_module(actor).data
    theta = stack_params(w, 3)
    theta.apply_(lambda p: p + 0.1 * torch.randn_like(p))
    theta.requires_grad_(True)
    batch = _batch(actor, paper_goals)
    lam = 2.0
    out = MoreauProximalLoss(actor, lam=lam, gamma=0.9)(batch, params=theta, anchor=w)
    pg = PolicyGradientLoss(actor, gamma=0.9)(batch, params=theta)
    torch.testing.assert_close(out["loss_objective"], pg["loss_objective"])
    by_hand = sum(0.5 * lam * (t[i] - w[k]).pow(2).sum() for i in range(3) for k, t in theta.items(True, True))
    assert out["loss_proximal"].item() == pytest.approx(by_hand.item(), rel=1e-5)
    # gradient of the proximal term alone is λ(θ - w) per task
    g = torch.autograd.grad(out["loss_proximal"], list(theta.values(True, True)))
    for gi, (k, t) in zip(g, theta.items(True, True)):
        torch.testing.assert_close(gi, lam * (t - w[k]).detach())
    assert set(out.keys()) >= {"loss_objective", "loss_proximal", "objective", "proximal", "return", "return_mean"}
    assert not out["proximal"].requires_grad and not out["return"].requires_grad


def test_moreau_loss_rejects_bad_input(paper_goals):
    actor = make_policy(hidden=8, seed=0)
    with pytest.raises(ValueError, match=r"lam must be > 0.*algo\.lam"):
        MoreauProximalLoss(actor, lam=0.0)
    with pytest.raises(ValueError, match="needs the anchor w"):
        MoreauProximalLoss(actor, lam=1.0)(_batch(actor, paper_goals))
