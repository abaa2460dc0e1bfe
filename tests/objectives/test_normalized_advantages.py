"""normalize_advantages: pytorch-maml-rl's normalised estimator, by hand, in the loss and in MAML's DiCE surrogate."""

import torch
from tensordict import TensorDict

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.envs import PointNavigationEnv
from memrl_trl.meta.maml import dice_surrogate
from memrl_trl.modules import make_gaussian_policy, stack_params
from memrl_trl.objectives import PolicyGradientLoss, advantage_normalization, policy_gradient_weights, valid_mask


def _batch(B=3, D=5, H=7, tol=None, seed=0):
    torch.manual_seed(seed)
    env = PointNavigationEnv(num_tasks=B, num_trajectories=D, horizon=H, goal_tolerance=tol)
    env.set_task(torch.tensor([[0.05, 0.0], [-0.3, 0.2], [0.1, 0.1]])[:B])
    actor = make_gaussian_policy(hidden=8, seed=0, init_std=0.3)
    theta = stack_params(TensorDict.from_module(actor).data, B)
    batch = TrajectorySampler(env, actor, backend="direct").sample(theta)
    return actor, theta, batch


def test_weights_are_standardised_per_task_and_averaged_over_each_episode():
    g = torch.Generator().manual_seed(0)
    psi = torch.randn(2, 4, 6, generator=g) * 30 + 5
    valid = torch.ones(2, 4, 6, dtype=torch.bool)
    valid[0, 1, 3:] = False
    m, c = advantage_normalization(psi, valid)
    for i in range(2):
        # pytorch-maml-rl's weighted_normalize: mean and variance are means over episodes of per-episode means
        mean = torch.stack([psi[i, j][valid[i, j]].mean() for j in range(4)]).mean()
        std = torch.stack([((psi[i, j][valid[i, j]] - mean) ** 2).mean() for j in range(4)]).mean().sqrt()
        assert i == 1 or not torch.isclose(mean, psi[i][valid[i]].mean())   # episode 1 (3 steps) weighs as one of 6
        torch.testing.assert_close(m[i, 0, 0], mean)
        for j in range(4):
            torch.testing.assert_close(c[i, j, 0], 1 / ((std + 1e-8) * valid[i, j].sum()))
    normed = (psi - m) * c * valid
    # every task's standardised weights, each episode's averaged over its valid steps, sum to 0 over episodes
    torch.testing.assert_close(normed.sum((-2, -1)), torch.zeros(2), atol=1e-4, rtol=0)


def test_loss_is_pytorch_maml_rls_reinforce_loss_by_hand():
    actor, theta, batch = _batch(tol=0.2)
    loss = PolicyGradientLoss(actor, gamma=0.9, baseline="leave_one_out", normalize_advantages=True)
    th = theta.clone().requires_grad_(True)
    got = torch.autograd.grad(loss(batch, params=th)["loss_objective"], list(th.values(True, True)))
    # by hand: ψ = R - b (leave one out), standardised over each task's valid steps, then per episode the mean
    # over its valid steps of log π · ψ̂, then the mean over episodes, summed over tasks
    reward, valid = loss.rewards(batch)
    assert not valid.all()                                   # some episodes end early (goal_tolerance)
    psi = policy_gradient_weights(reward, 0.9, "leave_one_out", valid=valid)
    th2 = theta.clone().requires_grad_(True)
    lp = loss.log_prob(batch, th2)
    total = 0
    for i in range(lp.shape[0]):
        L = valid[i].sum(-1)
        mean = ((psi[i] * valid[i]).sum(-1) / L).mean()
        std = ((((psi[i] - mean) * valid[i]) ** 2).sum(-1) / L).mean().sqrt()
        a = (psi[i] - mean) / (std + 1e-8)
        per_episode = (lp[i] * a * valid[i]).sum(-1) / valid[i].sum(-1)
        total = total - per_episode.mean()
    want = torch.autograd.grad(total, list(th2.values(True, True)))
    for x, y in zip(got, want):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-6)


def test_normalised_dice_has_the_normalised_estimator_as_first_derivative():
    actor, theta, batch = _batch(tol=0.2)
    for baseline in ("none", "leave_one_out", "linear"):
        loss = PolicyGradientLoss(actor, gamma=0.9, baseline=baseline, normalize_advantages=True)
        th = theta.clone().requires_grad_(True)
        want = torch.autograd.grad(loss(batch, params=th)["loss_objective"], list(th.values(True, True)))
        th2 = theta.clone().requires_grad_(True)
        reward, valid = loss.rewards(batch)
        dice = dice_surrogate(loss.log_prob(batch, th2), reward, 0.9, baseline, valid=valid,
                              observation=loss.observation(batch), normalize=True)
        got = torch.autograd.grad(dice.sum(), list(th2.values(True, True)))
        for x, y in zip(got, want):
            torch.testing.assert_close(x, -y, rtol=1e-4, atol=1e-6)
    assert valid_mask(batch["next", "done"].squeeze(-1)).sum() < batch.numel()
