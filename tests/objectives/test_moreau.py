import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.adaptation import ProximalAscent
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.modules import make_policy, make_tabular_policy, stack_params
from memrl_trl.objectives import MoreauProximalLoss, envelope_gradient, squared_distance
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


def _hand_batch():
    """Two tasks, D = 2 trajectories of H = 3 steps on the 3×3 grid, with rewards chosen by hand."""
    obs = torch.tensor([[[0, 0], [0, 1], [1, 1]], [[0, 0], [1, 0], [1, -1]]]).float().expand(2, 2, 3, 2)
    action = torch.tensor([[1, 3, 0], [3, 2, 4]]).expand(2, 2, 3)
    reward = torch.tensor([[[1.0, 0.0, 2.0], [0.0, 1.0, 1.0]],           # task 0
                           [[0.5, 0.5, 0.5], [2.0, 0.0, 0.0]]])          # task 1
    done = torch.tensor([False, False, True]).expand(2, 2, 3)
    return TensorDict(observation=obs, action=action,
                      next=TensorDict(reward=reward.unsqueeze(-1), done=done.unsqueeze(-1), batch_size=[2, 2, 3]),
                      batch_size=[2, 2, 3])


def test_moreau_loss_and_its_gradient_by_hand():
    """F̃_i = J̃_i - λ/2‖θ_i - w‖² on a hand-made batch, with the tabular softmax policy π(a|s) = softmax(θ[s])_a.

    With γ = 0.5 the weights R^h = Σ_{l≥h} γ^l r_l (eq. 8, γ^l from the episode start) are, per task and
    trajectory, [1.5, 0.5, 0.5], [0.75, 0.75, 0.25] (task 0) and [0.875, 0.375, 0.125], [2, 0, 0] (task 1);
    ∇_θ[s] log π(a|s) = e_a - π(·|s), so ∇F̃_i(θ_i) = (1/D) Σ_{j,h} R^h_j (e_{a_h} - π_i(·|s_h)) at row s_h
    minus λ(θ_i - w).
    """
    gamma, lam = 0.5, 2.0
    R = torch.tensor([[[1.5, 0.5, 0.5], [0.75, 0.75, 0.25]], [[0.875, 0.375, 0.125], [2.0, 0.0, 0.0]]])
    actor = make_tabular_policy(obs_scale=1, init_std=0.5, seed=0)          # θ: a [9, 5] table of logits
    w = TensorDict.from_module(actor).data
    theta = stack_params(w, 2).apply(lambda p: p + 0.3 * torch.randn_like(p)).requires_grad_(True)
    batch = _hand_batch()
    out = MoreauProximalLoss(actor, lam=lam, gamma=gamma)(batch, params=theta, anchor=w)

    (key,) = list(theta.keys(True, True))
    table, anchor = theta[key].detach(), w[key]                              # [2, 9, 5], [9, 5]
    cell = ((batch["observation"][..., 0] + 1) * 3 + batch["observation"][..., 1] + 1).long()   # x-major index
    surrogate, grad = torch.zeros(2), torch.zeros(2, 9, 5)
    for i, j, h in itertools.product(range(2), range(2), range(3)):
        s, a = cell[i, j, h], batch["action"][i, j, h]
        pi = torch.softmax(table[i, s], -1)
        surrogate[i] += pi[a].log() * R[i, j, h] / 2
        grad[i, s] += R[i, j, h] * (torch.nn.functional.one_hot(a, 5) - pi) / 2
    grad -= lam * (table - anchor)
    prox = 0.5 * lam * ((table - anchor) ** 2).sum((-2, -1))

    torch.testing.assert_close(out["return"], torch.tensor([(1.5 + 0.75) / 2, (0.875 + 2.0) / 2]))
    torch.testing.assert_close(out["objective"], surrogate)
    torch.testing.assert_close(out["proximal"], prox)
    assert out["loss_objective"].item() == pytest.approx(-surrogate.sum().item(), rel=1e-6)
    assert out["loss_proximal"].item() == pytest.approx(prox.sum().item(), rel=1e-6)
    # the losses sum to -Σ_i F̃_i: their gradient is -∇F̃_i in slice i
    (g,) = torch.autograd.grad(out["loss_objective"] + out["loss_proximal"], [theta[key]])
    torch.testing.assert_close(g, -grad)
    assert set(out.keys()) >= {"loss_objective", "loss_proximal", "objective", "proximal", "return", "return_mean"}
    assert not out["proximal"].requires_grad and not out["return"].requires_grad


def test_moreau_loss_rejects_bad_input(paper_goals):
    actor = make_policy(hidden=8, seed=0)
    with pytest.raises(ValueError, match=r"lam must be > 0.*algo\.lam"):
        MoreauProximalLoss(actor, lam=0.0)
    with pytest.raises(ValueError, match="needs the anchor w"):
        MoreauProximalLoss(actor, lam=1.0)(_batch(actor, paper_goals))
