"""Gaussian policies: the estimator against the analytic gradient of a linear-Gaussian bandit, per-dimension
log-probs summed, and the entropy bonus for continuous distributions (analytic, sampled, or refused)."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import Delta, IndependentNormal, ProbabilisticActor, TanhNormal

from memrl_trl.modules import stack_params
from memrl_trl.modules.policy import TaskBatchedLinear
from memrl_trl.objectives import PolicyGradientLoss, distribution_class

C = torch.tensor([0.7, -0.4])          # the bandit's target: r = -‖a - c‖²
GAMMA = 0.9


class _LinearGaussian(nn.Module):
    """loc = W o + b, scale = exp(log σ) per action dim; accepts task-stacked parameters ([B, ...] leaves)."""

    def __init__(self, obs_dim=1, act_dim=2):
        super().__init__()
        self.loc = TaskBatchedLinear(obs_dim, act_dim)
        self.log_std = nn.Parameter(torch.tensor([-0.3, 0.2])[:act_dim])

    def forward(self, observation):
        loc = self.loc(observation)
        ls = self.log_std
        ls = ls.reshape(*ls.shape[:-1], *[1] * (loc.dim() - ls.dim()), ls.shape[-1])
        return loc, ls.exp().expand_as(loc)


def _actor(distribution_class, seed=0):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = _LinearGaussian()
    return ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
                              in_keys=["loc", "scale"], out_keys=["action"], distribution_class=distribution_class,
                              return_log_prob=False)


def _bandit_batch(actor, T, D, H, seed=0):
    """[T, D, H] steps of a ~ N(μ, σ²) at a constant observation, r = -‖a - c‖², done at the last step."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.ones(T, D, H, 1)
    with torch.no_grad():
        loc, scale = actor.module[0].module(obs)
        action = loc + scale * torch.randn(loc.shape, generator=g)
    reward = -((action - C) ** 2).sum(-1, keepdim=True)
    done = torch.zeros(T, D, H, 1, dtype=torch.bool)
    done[..., -1, :] = True
    return TensorDict({"observation": obs, "action": action, "next": {"reward": reward, "done": done}},
                      batch_size=[T, D, H])


def _analytic_gradient(actor, H):
    """∇J for J = Σ_{h<H} γ^h E[-‖a - c‖²] = Σ_h γ^h (-‖μ - c‖² - Σ_k σ_k²), μ = W·1 + b, by autograd on the formula.

    (By hand: ∇_μ J = -2 S (μ - c) and ∂J/∂log σ_k = -2 S σ_k², S = Σ_h γ^h.)
    """
    params = TensorDict.from_module(actor).data.clone().requires_grad_(True)
    S = sum(GAMMA**h for h in range(H))
    with params.to_module(actor, preserve_module_state=False):
        net = actor.module[0].module
        mu = net.loc.weight[:, 0] + net.loc.bias
        J = S * (-((mu - C) ** 2).sum() - (2 * net.log_std).exp().sum())
        by_hand = torch.cat([-2 * S * (mu - C), -2 * S * (mu - C), -2 * S * (2 * net.log_std).exp()]).detach()
    grads = torch.autograd.grad(J, list(params.values(True, True)))
    flat = torch.cat([g.flatten() for g in grads])
    torch.testing.assert_close(torch.sort(flat).values, torch.sort(by_hand).values)   # the formula, checked
    return flat


def _per_chunk_gradients(actor, batch, **loss_kwargs):
    T = batch.batch_size[0]
    theta = stack_params(TensorDict.from_module(actor).data, T).requires_grad_(True)
    out = PolicyGradientLoss(actor, gamma=GAMMA, **loss_kwargs)(batch, params=theta)
    grads = torch.autograd.grad(-out["loss_objective"], list(theta.values(True, True)))
    return torch.cat([g.flatten(1) for g in grads], -1)                               # [T, d]


@pytest.mark.parametrize("H", [1, 3])
def test_gaussian_estimator_matches_the_analytic_gradient(H):
    """200 chunks of 50 trajectories: the mean estimate is within 4 standard errors of ∇J, with and without the
    linear baseline, and the baseline cuts the variance (the reward's large constant part)."""
    actor = _actor(IndependentNormal)
    exact = _analytic_gradient(actor, H)
    batch = _bandit_batch(actor, T=200, D=50, H=H)
    mse = {}
    for baseline in ("none", "linear"):
        g = _per_chunk_gradients(actor, batch, baseline=baseline)
        mean, se = g.mean(0), g.std(0) / g.shape[0] ** 0.5
        assert ((mean - exact).abs() <= 4 * se).all(), (baseline, ((mean - exact).abs() / se).max())
        mse[baseline] = ((g - exact) ** 2).sum(-1).mean()
    assert mse["linear"] < 0.5 * mse["none"], mse


def test_normal_and_independent_normal_give_the_same_loss_and_gradient():
    """torch's Normal returns per-dimension log-probs [T, D, H, A]; the loss sums them like IndependentNormal."""
    a, b = _actor(torch.distributions.Normal), _actor(IndependentNormal)
    batch = _bandit_batch(a, T=2, D=4, H=3)
    la = PolicyGradientLoss(a, gamma=GAMMA, baseline="linear", entropy_coeff=0.1)
    lb = PolicyGradientLoss(b, gamma=GAMMA, baseline="linear", entropy_coeff=0.1)
    assert la.log_prob(batch).shape == (2, 4, 3)
    oa, ob = la(batch), lb(batch)
    for key in ("loss_objective", "loss_entropy", "entropy", "return"):
        torch.testing.assert_close(oa[key], ob[key])
    # the analytic entropy of a factorised Gaussian: Σ_k ½ log(2πe σ_k²) per step
    ls = a.module[0].module.log_std.detach()
    torch.testing.assert_close(oa["entropy"], (0.5 * math.log(2 * math.pi * math.e) + ls).sum().expand(2))
    ga = torch.autograd.grad(oa["loss_objective"] + oa["loss_entropy"], list(a.parameters()))
    gb = torch.autograd.grad(ob["loss_objective"] + ob["loss_entropy"], list(b.parameters()))
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y)


def _tanh_normal_entropy(loc, scale, n=64):
    """H of tanh(x), x ~ N(loc, scale²), per dim summed: H(x) + E[log(1 - tanh² x)] by Gauss-Hermite quadrature."""
    import numpy as np

    z, w = (torch.as_tensor(v, dtype=torch.float64) for v in np.polynomial.hermite.hermgauss(n))
    x = loc.double().unsqueeze(-1) + math.sqrt(2) * scale.double().unsqueeze(-1) * z
    log_jac = 2 * (math.log(2) - x - nn.functional.softplus(-2 * x))               # log(1 - tanh² x)
    gauss = 0.5 * math.log(2 * math.pi * math.e) + scale.double().log()
    return (gauss + (w * log_jac).sum(-1) / math.sqrt(math.pi)).sum(-1)


def test_tanh_normal_sampled_entropy_and_its_gradient_are_unbiased():
    """TanhNormal has no analytic entropy: the loss uses -log π(ã|s), ã = rsample(). Its mean matches a large
    Monte Carlo of -log p and the quadrature value, and its mean gradient the gradient of the quadrature value."""
    torch.manual_seed(0)
    actor = _actor(TanhNormal)
    assert distribution_class(actor) is TanhNormal
    T, D = 200, 100
    batch = _bandit_batch(actor, T=T, D=D, H=1)
    batch["action"] = batch["action"].tanh()
    theta = stack_params(TensorDict.from_module(actor).data, T).requires_grad_(True)
    loss = PolicyGradientLoss(actor, gamma=GAMMA, entropy_coeff=1.0)
    out = loss(batch, params=theta)
    net = actor.module[0].module
    with torch.no_grad():
        loc, scale = net(torch.ones(1))
        dist = TanhNormal(loc, scale)
        mc = -dist.log_prob(dist.sample((200_000,)))
    exact = _tanh_normal_entropy(loc, scale)
    est = out["entropy"]                                                             # [T], one per chunk
    se = est.std() / T**0.5
    assert abs(est.mean() - mc.mean()) < 4 * se + 4 * mc.std() / len(mc) ** 0.5
    assert abs(est.mean() - exact) < 4 * se
    # gradient: loss_entropy = -c Σ_i mean_D H_i, so each chunk's -∂/∂θ_i estimates ∇H
    grads = torch.autograd.grad(-out["loss_entropy"], list(theta.values(True, True)))
    g = torch.cat([x.flatten(1) for x in grads], -1)
    params = TensorDict.from_module(actor).data.clone().requires_grad_(True)
    with params.to_module(actor, preserve_module_state=False):
        want = torch.autograd.grad(_tanh_normal_entropy(*net(torch.ones(1))), list(params.values(True, True)))
    want = torch.cat([x.flatten() for x in want]).float()
    mean, se = g.mean(0), g.std(0) / T**0.5
    assert ((mean - want).abs() <= 4 * se + 1e-6).all(), ((mean - want).abs() / se).max()


def test_entropy_bonus_refuses_a_distribution_with_neither_entropy_nor_rsample():
    actor = ProbabilisticActor(TensorDictModule(nn.Linear(1, 2), in_keys=["observation"], out_keys=["param"]),
                               in_keys=["param"], out_keys=["action"], distribution_class=Delta)
    with pytest.raises(ValueError, match=r"estimator\.entropy_coeff.*Delta has neither"):
        PolicyGradientLoss(actor, entropy_coeff=0.1)
    assert PolicyGradientLoss(actor).entropy_coeff == 0.0                          # no bonus: nothing to refuse


def test_entropy_that_fails_at_run_time_without_rsample_is_refused_then():
    """Poisson inherits an entropy() that raises NotImplementedError and has no rsample(): refused at forward."""
    net = nn.Sequential(nn.Linear(1, 1), nn.Softplus())
    actor = ProbabilisticActor(TensorDictModule(net, in_keys=["observation"], out_keys=["rate"]),
                               in_keys=["rate"], out_keys=["action"], distribution_class=torch.distributions.Poisson)
    loss = PolicyGradientLoss(actor, entropy_coeff=0.1)
    batch = TensorDict({"observation": torch.ones(1, 2, 3, 1), "action": torch.ones(1, 2, 3, 1),
                        "next": {"reward": torch.zeros(1, 2, 3, 1)}}, batch_size=[1, 2, 3])
    with pytest.raises(ValueError, match=r"estimator\.entropy_coeff.*Poisson has neither"):
        loss(batch)
