"""The Gaussian MLP policy: N(μ_θ(s), diag σ²) with a learned state-independent log σ, task-batched."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import IndependentNormal, TanhNormal

from memrl_trl.modules.distributions import StreamNormal, StreamTanhNormal
from memrl_trl.modules.gaussian import GaussianPolicyNetwork, make_gaussian_policy
from memrl_trl.modules.policy import stack_params

B, A = 3, 2


def perturbed(module, num_tasks=B, scale=0.3):
    return stack_params(TensorDict.from_module(module), num_tasks).apply(lambda p: p + scale * torch.randn_like(p))


def net_of(actor):
    return actor.module[0].module


def test_loc_and_scale_shapes_unstacked_and_stacked():
    net = GaussianPolicyNetwork(obs_dim=3, action_dim=A, hidden=8, init_std=0.5)
    for obs in (torch.randn(4, 3), torch.randn(5, 4, 3)):
        loc, scale = net(obs)
        assert loc.shape == scale.shape == (*obs.shape[:-1], A)
    theta = perturbed(net)
    with theta.to_module(net, preserve_module_state=False):
        for obs in (torch.randn(B, 4, 3), torch.randn(B, 4, 6, 3)):
            loc, scale = net(obs)
            assert loc.shape == scale.shape == (*obs.shape[:-1], A)


def test_init_std_sets_the_initial_scale_everywhere():
    net = GaussianPolicyNetwork(obs_dim=2, action_dim=3, init_std=0.7)
    _, scale = net(torch.randn(10, 2))
    torch.testing.assert_close(scale, torch.full((10, 3), 0.7))


def test_normal_actor_log_prob_is_the_sum_over_action_dims_and_entropy_is_analytic():
    actor = make_gaussian_policy(obs_dim=2, action_dim=A, hidden=8, init_std=0.7, seed=0)
    assert actor.module[1].distribution_class is StreamNormal  # TorchRL's, drawing from the task streams
    assert issubclass(StreamNormal, IndependentNormal)
    obs, action = torch.randn(4, 6, 2), 2 * torch.randn(4, 6, A)
    td = TensorDict(observation=obs, action=action, batch_size=[4, 6])
    dist = actor.get_dist(td)
    loc, scale = net_of(actor)(obs)
    expected = torch.distributions.Normal(loc, scale).log_prob(action).sum(-1)
    torch.testing.assert_close(dist.log_prob(action), expected)
    # by hand: Σ_j -(a_j - μ_j)²/(2σ²) - log σ - ½ log 2π, with σ = 0.7 in both dims
    by_hand = (-(action - loc) ** 2 / (2 * 0.49) - math.log(0.7) - 0.5 * math.log(2 * math.pi)).sum(-1)
    torch.testing.assert_close(dist.log_prob(action), by_hand)
    # H = Σ_j ½ log(2πe σ_j²), the same at every state
    torch.testing.assert_close(dist.entropy(), torch.full((4, 6), A * (0.5 * math.log(2 * math.pi * math.e) +
                                                                       math.log(0.7))))


def test_stacked_params_equal_the_loop_over_tasks_including_the_log_std():
    actor = make_gaussian_policy(obs_dim=2, action_dim=A, hidden=8, seed=0)
    net = net_of(actor)
    theta = perturbed(actor)
    log_std = theta["module", "0", "module", "log_std"]
    assert log_std.shape == (B, A) and not torch.allclose(log_std[0], log_std[1])
    obs, action = torch.randn(B, 4, 5, 2), torch.randn(B, 4, 5, A)
    td = TensorDict(observation=obs, action=action, batch_size=[B, 4, 5])
    with theta.to_module(actor, preserve_module_state=False):
        loc, scale = net(obs)
        lp = actor.get_dist(td).log_prob(action)
    for i in range(B):
        with theta[i].to_module(actor, preserve_module_state=False):
            loc_i, scale_i = net(obs[i])
            lp_i = actor.get_dist(td[i]).log_prob(action[i])
        torch.testing.assert_close(loc[i], loc_i, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(scale[i], scale_i)
        torch.testing.assert_close(scale[i], log_std[i].exp().expand(4, 5, A))
        torch.testing.assert_close(lp[i], lp_i, rtol=1e-5, atol=1e-5)


def test_log_std_gradient_is_analytic_per_task():
    """∂/∂log σ_j Σ log N(a; μ, σ²) = Σ ((a_j - μ_j)²/σ_j² - 1), each task on its own slice."""
    actor = make_gaussian_policy(obs_dim=2, action_dim=A, hidden=8, seed=1)
    theta = perturbed(actor).requires_grad_(True)
    obs, action = torch.randn(B, 7, 2), torch.randn(B, 7, A)
    td = TensorDict(observation=obs, action=action, batch_size=[B, 7])
    with theta.to_module(actor, preserve_module_state=False):
        actor.get_dist(td).log_prob(action).sum().backward()
        loc, scale = net_of(actor)(obs)
    expected = (((action - loc) / scale) ** 2 - 1).sum(1).detach()
    torch.testing.assert_close(theta.grad["module", "0", "module", "log_std"], expected, rtol=1e-5, atol=1e-5)


def test_frozen_equals_forward_unstacked_and_stacked():
    net = GaussianPolicyNetwork(obs_dim=2, action_dim=A, hidden=8, depth=3, activation="relu")
    obs = torch.randn(4, 5, 2)
    for a, b in zip(net.frozen()(obs), net(obs)):
        assert torch.equal(a, b)
    theta = perturbed(net)
    obs = torch.randn(B, 4, 5, 2)
    with theta.to_module(net, preserve_module_state=False):
        frozen = net.frozen()
        generic_loc = net.mean.net(obs / net.mean.obs_scale)           # TaskBatchedLinear layer by layer
        for a, b in zip(frozen(obs), net(obs)):
            torch.testing.assert_close(a, b)
        torch.testing.assert_close(frozen(obs)[0], generic_loc, rtol=1e-5, atol=1e-6)
        with pytest.raises(ValueError, match="input batch must start with the parameters' batch"):
            frozen(torch.randn(2, 4, 2))


def test_seed_reproduces_the_weights_and_leaves_the_global_generator_alone():
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = TensorDict.from_module(make_gaussian_policy(hidden=8, seed=7))
    assert torch.equal(torch.get_rng_state(), before)
    b = TensorDict.from_module(make_gaussian_policy(hidden=8, seed=7))
    c = TensorDict.from_module(make_gaussian_policy(hidden=8, seed=8))
    key = ("module", "0", "module", "mean", "net", "0", "weight")
    assert torch.equal(a[key], b[key]) and not torch.equal(a[key], c[key])
    assert all(torch.equal(x, y) for x, y in zip(a.values(True, True), b.values(True, True)))


def test_tanh_normal_samples_lie_inside_the_bounds():
    actor = make_gaussian_policy(obs_dim=2, action_dim=A, action_low=[-1.0, 0.0], action_high=[1.0, 0.5],
                                 init_std=3.0, distribution="tanh_normal", seed=0)
    assert actor.module[1].distribution_class is StreamTanhNormal
    assert issubclass(StreamTanhNormal, TanhNormal)
    theta = perturbed(actor, scale=1.0)
    td = TensorDict(observation=5 * torch.randn(B, 500, 2), batch_size=[B, 500])
    with theta.to_module(actor, preserve_module_state=False), set_exploration_type(ExplorationType.RANDOM):
        out = actor(td)
        lp = actor.get_dist(out).log_prob(out["action"])
    a = out["action"]
    assert bool((a[..., 0] >= -1).all() and (a[..., 0] <= 1).all())
    assert bool((a[..., 1] >= 0).all() and (a[..., 1] <= 0.5).all())
    assert a[..., 0].max() > 0.9 and a[..., 1].min() < 0.05      # the wide σ reaches toward both ends
    assert lp.shape == (B, 500) and bool(torch.isfinite(lp).all())


def test_min_std_floors_the_scale():
    net = GaussianPolicyNetwork(obs_dim=2, action_dim=A, min_std=1e-3)
    with torch.no_grad():
        net.log_std.fill_(-50.0)
    _, scale = net(torch.randn(3, 2))
    torch.testing.assert_close(scale, torch.full((3, A), 1e-3))


def test_arguments_are_validated():
    with pytest.raises(ValueError, match=r"init_std must be finite, > 0"):
        GaussianPolicyNetwork(obs_dim=2, action_dim=2, init_std=0.0)
    with pytest.raises(ValueError, match=r"obs_dim and policy.action_dim must be integers >= 1"):
        GaussianPolicyNetwork(obs_dim=2, action_dim=0)
    with pytest.raises(ValueError, match=r"tanh_normal' needs action_low and action_high"):
        make_gaussian_policy(distribution="tanh_normal")
    with pytest.raises(ValueError, match=r"action_high must be a float or have action_dim=2 values"):
        make_gaussian_policy(distribution="tanh_normal", action_low=-1.0, action_high=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match=r"distribution must be one of \['normal', 'tanh_normal'\]"):
        make_gaussian_policy(distribution="categorical")
    with pytest.raises(ValueError, match=r"activation must be one of"):
        GaussianPolicyNetwork(obs_dim=2, action_dim=2, activation="sigmoid")
