"""estimator=peers is pytorch-maml-rl's ``reinforce_loss``: its gradient against a reimplementation of their formulas.

The reference below is written from pytorch-maml-rl's ``maml_rl/baseline.py`` (``LinearFeatureBaseline``: features
[s, s², t/100, (t/100)², (t/100)³, 1] on valid steps, ridge 1e-5, fitted on the batch it is applied to),
``maml_rl/episode.py`` (``compute_advantages``: GAE on the masked values, then ``weighted_normalize``) and
``maml_rl/utils/reinforcement_learning.py`` / ``torch_utils.py`` (``reinforce_loss``: minus the mean over episodes of
each episode's ``weighted_mean`` of log π · A over its valid steps). It works time-major per task, as they do, with
zero-padded steps after each episode's end, and shares no code with the library.
"""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.envs import PointNavigationEnv
from memrl_trl.modules import make_gaussian_policy, stack_params
from memrl_trl.objectives import Estimator, PolicyGradientLoss


def _peers_task_loss(log_probs, rewards, observations, lengths, gamma, gae_lambda=1.0, reg=1e-5):
    """pytorch-maml-rl's reinforce_loss for one task; tensors time-major ``[H, D]`` (``[H, D, O]``), padded with 0."""
    H, D = rewards.shape
    mask = (torch.arange(H).view(-1, 1) < lengths.view(1, -1)).float()
    # episode.returns: discounted returns-to-go from step h
    returns = torch.zeros_like(rewards)
    acc = torch.zeros(D)
    for i in range(H - 1, -1, -1):
        acc = gamma * acc + rewards[i] * mask[i]
        returns[i] = acc
    # LinearFeatureBaseline.fit / forward, in float64 (they solve the same regularised normal equations)
    ones = mask.unsqueeze(2)
    t = torch.arange(H).view(-1, 1, 1) * ones / 100.0
    feats = torch.cat([observations, observations ** 2, t, t ** 2, t ** 3, ones], dim=2).double()
    flat, y = feats.reshape(-1, feats.shape[-1]), returns.double().reshape(-1, 1)
    keep = mask.flatten().nonzero().flatten()
    X, Y = flat[keep], y[keep]
    coeffs = torch.linalg.lstsq(X.t() @ X + reg * torch.eye(X.shape[1], dtype=X.dtype), X.t() @ Y).solution
    values = (flat @ coeffs).reshape(H, D).float()
    # episode.compute_advantages(baseline, gae_lambda, normalize=True)
    values = torch.nn.functional.pad(values * mask, (0, 0, 0, 1))
    deltas = rewards * mask + gamma * values[1:] - values[:-1]
    adv = torch.zeros_like(rewards)
    gae = torch.zeros(D)
    for i in range(H - 1, -1, -1):
        gae = gae * gamma * gae_lambda + deltas[i]
        adv[i] = gae

    def weighted_mean(x):
        return (x * mask).sum(0) / lengths.float()

    mean = weighted_mean(adv)
    out = (adv - mean.mean()) * mask
    std = torch.sqrt(weighted_mean(out ** 2).mean())
    adv = out / (std + 1e-8)
    return -weighted_mean(log_probs * adv).mean()


def _batch(seed=0):
    torch.manual_seed(seed)
    goals = torch.tensor([[0.05, 0.02], [-0.12, 0.08], [0.1, -0.1]])
    env = PointNavigationEnv(num_tasks=3, num_trajectories=6, horizon=30, goal_tolerance=0.05, seed=seed)
    env.set_task(goals)
    actor = make_gaussian_policy(hidden=8, seed=seed, init_std=0.5, init="xavier")
    theta = stack_params(TensorDict.from_module(actor).data, 3)
    theta = theta.apply(lambda p: p + 0.1 * torch.randn_like(p))
    batch = TrajectorySampler(env, actor, backend="direct").sample(theta)
    return actor, theta, batch


@pytest.mark.parametrize("gae_lambda", [1.0, 0.9])
def test_peers_gradient_equals_pytorch_maml_rls_reinforce_loss(gae_lambda):
    actor, theta, batch = _batch()
    est = Estimator(**{**Estimator.peers(gamma=0.95).settings(), "gae_lambda": gae_lambda})
    loss = est.loss(actor)
    th = theta.clone().requires_grad_(True)
    got = torch.autograd.grad(loss(batch, params=th)["loss_objective"], list(th.values(True, True)))

    reward, valid = loss.rewards(batch)                               # [B, D, H], zero after each first done
    lengths = valid.sum(-1)
    assert (lengths < batch.shape[-1]).any() and (lengths == batch.shape[-1]).any()   # early ends and full episodes
    th2 = theta.clone().requires_grad_(True)
    log_prob = loss.log_prob(batch, th2)
    obs = torch.where(valid.unsqueeze(-1), batch["observation"], 0)  # their episodes are zero-padded
    total = sum(_peers_task_loss(log_prob[i].T, reward[i].T, obs[i].transpose(0, 1), lengths[i], 0.95, gae_lambda)
                for i in range(3))
    want = torch.autograd.grad(total, list(th2.values(True, True)))
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)
    assert max(float(w.abs().max()) for w in want) > 1e-2              # a gradient worth comparing


def test_peers_differs_from_the_papers_estimator_and_both_are_selectable():
    actor, theta, batch = _batch()
    grads = []
    for est in (Estimator.paper(gamma=0.95), Estimator.peers(gamma=0.95)):
        th = theta.clone().requires_grad_(True)
        grads.append(torch.autograd.grad(est.loss(actor)(batch, params=th)["loss_objective"],
                                         list(th.values(True, True))))
    assert any(not torch.allclose(a, b, rtol=1e-2) for a, b in zip(*grads))
    loss = Estimator.peers().loss(actor)
    assert (loss.weights, loss.baseline, loss.baseline_fit, loss.normalize_advantages) == \
        ("advantage", "linear", "in_sample", True)


def test_in_sample_fit_is_one_regression_per_task():
    """baseline_fit=in_sample subtracts the values of one fit on all D trajectories (pytorch-maml-rl, rllab)."""
    actor, theta, batch = _batch()
    loss = PolicyGradientLoss(actor, gamma=0.95, baseline="linear", weights="advantage", baseline_fit="in_sample")
    reward, valid = loss.rewards(batch)
    from memrl_trl.objectives import linear_feature_values, returns_to_go

    G = returns_to_go(reward, 0.95)
    psi = loss.weights_of(batch, reward, valid)
    V = linear_feature_values(batch["observation"], G, valid, in_sample=True)
    torch.testing.assert_close(psi, torch.where(valid, G - V, 0))
    loo = linear_feature_values(batch["observation"], G, valid)
    assert not torch.allclose(V, loo)
    with pytest.raises(ValueError, match="baseline_fit"):
        PolicyGradientLoss(actor, baseline="linear", baseline_fit="bogus")
    with pytest.raises(ValueError, match="estimator.weights"):
        Estimator(weights="bogus")
