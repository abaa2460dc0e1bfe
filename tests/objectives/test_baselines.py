"""The linear feature baseline (fitted leave-one-trajectory-out) and GAE on it: by hand, unbiased, lower variance."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import TabularGrid
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import (
    PolicyGradientLoss,
    discounted_reward_to_go,
    gae_advantages,
    linear_baseline_features,
    linear_feature_values,
    policy_gradient_surrogate,
    policy_gradient_weights,
    returns_to_go,
    valid_mask,
)


def test_returns_to_go_are_discounted_from_step_h():
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    g = 0.9
    expected = [sum(g ** (l - h) * r[0, l] for l in range(h, 4)) for h in range(4)]     # γ^(l-h)
    torch.testing.assert_close(returns_to_go(r, g)[0], torch.tensor(expected))


def test_features_by_hand():
    obs = torch.tensor([[[[1.0, -2.0], [3.0, 0.5], [0.0, 4.0]]]])               # [T=1, D=1, H=3, 2]
    valid = torch.tensor([[[True, True, False]]])
    x = linear_baseline_features(obs, valid)
    assert x.shape == (1, 1, 3, 8) and x.dtype == torch.float64
    t = 0.01                                                                        # step 1 / 100
    torch.testing.assert_close(x[0, 0, 1], torch.tensor([3.0, 0.5, 9.0, 0.25, t, t**2, t**3, 1.0],
                                                        dtype=torch.float64))
    torch.testing.assert_close(x[0, 0, 0], torch.tensor([1.0, -2.0, 1.0, 4.0, 0, 0, 0, 1.0], dtype=torch.float64))
    assert (x[0, 0, 2] == 0).all()                                                  # an invalid step: a zero row
    # trailing observation dims are flattened
    x3 = linear_baseline_features(obs.reshape(1, 1, 3, 1, 2), valid)
    torch.testing.assert_close(x3, x)


def test_leave_one_out_fit_equals_lstsq_on_the_other_trajectories():
    g = torch.Generator().manual_seed(0)
    T, D, H, reg = 2, 4, 5, 1e-5
    obs = torch.randn(T, D, H, 3, generator=g)
    returns = torch.randn(T, D, H, generator=g)
    done = torch.zeros(T, D, H, dtype=torch.bool)
    done[0, 1, 2] = done[1, 3, 0] = done[1, 0, 3] = True
    valid = valid_mask(done)
    V = linear_feature_values(obs, returns, valid, reg=reg)
    x = linear_baseline_features(obs, valid)
    F = x.shape[-1]
    for i in range(T):
        for j in range(D):
            rows = [(k, h) for k in range(D) if k != j for h in range(H) if valid[i, k, h]]
            X = torch.stack([x[i, k, h] for k, h in rows])
            y = torch.stack([returns[i, k, h].double() for k, h in rows])
            # ridge as least squares on [X; √reg I] β ≈ [y; 0]
            beta = torch.linalg.lstsq(torch.cat([X, reg**0.5 * torch.eye(F, dtype=X.dtype)]),
                                      torch.cat([y, torch.zeros(F, dtype=y.dtype)]).unsqueeze(-1)).solution[:, 0]
            want = torch.where(valid[i, j], x[i, j] @ beta, 0.0)
            torch.testing.assert_close(V[i, j].double(), want, rtol=1e-4, atol=1e-5)
    # trajectory j's values do not depend on its own returns at all
    changed = returns.clone()
    changed[0, 2] += 10.0
    V2 = linear_feature_values(obs, changed, valid, reg=reg)
    assert torch.equal(V2[0, 2], V[0, 2]) and not torch.equal(V2[0, 1], V[0, 1])


def test_linear_baseline_needs_two_trajectories_and_the_observations():
    with pytest.raises(ValueError, match="at least 2 trajectories"):
        linear_feature_values(torch.zeros(1, 1, 3, 2), torch.zeros(1, 1, 3))
    with pytest.raises(ValueError, match="needs the observations"):
        policy_gradient_weights(torch.zeros(1, 2, 3), 0.9, "linear")
    with pytest.raises(ValueError, match="needs the observations"):
        policy_gradient_surrogate(torch.zeros(1, 2, 3), torch.zeros(1, 2, 3), "linear")
    batch = TensorDict({"observation": torch.zeros(1, 1, 3, 2), "action": torch.zeros(1, 1, 3, dtype=torch.long),
                        "next": {"reward": torch.zeros(1, 1, 3, 1)}}, batch_size=[1, 1, 3])
    with pytest.raises(ValueError, match=r"at least 2 trajectories.*num_trajectories"):
        PolicyGradientLoss(make_policy(hidden=4), baseline="linear")(batch)
    with pytest.raises(KeyError, match="set_keys"):
        PolicyGradientLoss(make_policy(hidden=4), baseline="linear")(batch.expand(1, 2, 3).exclude("observation"))


def test_gae_by_hand_with_a_done_and_lambda_one_is_the_plain_baseline():
    g = torch.Generator().manual_seed(1)
    D, H, gamma = 3, 5, 0.9
    reward = torch.rand(1, D, H, generator=g)
    done = torch.zeros(1, D, H, dtype=torch.bool)
    done[0, 0, 1] = True                                        # trajectory 0 ends at step 1, the others at H
    valid = valid_mask(done)
    reward = torch.where(valid, reward, 0)
    values = torch.where(valid, torch.rand(1, D, H, generator=g), 0)
    for lam in (0.0, 0.5, 1.0):
        A = gae_advantages(reward, values, valid, gamma, lam)
        for j in range(D):
            L = int(valid[0, j].sum())
            V = list(values[0, j, :L]) + [0.0]                  # V = 0 after the last valid step
            delta = [reward[0, j, l] + gamma * V[l + 1] - V[l] for l in range(L)]
            for h in range(H):
                want = sum((gamma * lam) ** (l - h) * delta[l] for l in range(h, L)) if h < L else 0.0
                torch.testing.assert_close(A[0, j, h], torch.as_tensor(want, dtype=A.dtype))
    # λ = 1: A_h = G_h - V_h, so γ^h A_h is the plain linear baseline's weight R^h - γ^h V_h
    A1 = gae_advantages(reward, values, valid, gamma, 1.0)
    disc = gamma ** torch.arange(H)
    torch.testing.assert_close(A1, torch.where(valid, returns_to_go(reward, gamma) - values, 0))
    torch.testing.assert_close(disc * A1, torch.where(valid, discounted_reward_to_go(reward, gamma) - disc * values, 0))


def test_loss_weights_with_gae_and_with_lambda_one():
    g = torch.Generator().manual_seed(2)
    T, D, H, gamma = 2, 4, 6, 0.95
    obs = torch.randint(-5, 6, (T, D, H, 2), generator=g).float()
    reward = torch.rand(T, D, H, generator=g)
    R = discounted_reward_to_go(reward, gamma)
    V = linear_feature_values(obs, returns_to_go(reward, gamma))
    disc = gamma ** torch.arange(H)
    plain = policy_gradient_weights(reward, gamma, "linear", observation=obs)
    torch.testing.assert_close(plain, R - disc * V)
    gae = policy_gradient_weights(reward, gamma, "linear", observation=obs, gae_lambda=0.7)
    torch.testing.assert_close(gae, disc * gae_advantages(reward, V, None, gamma, 0.7))
    near_one = policy_gradient_weights(reward, gamma, "linear", observation=obs, gae_lambda=1 - 1e-7)
    torch.testing.assert_close(near_one, plain, rtol=1e-4, atol=1e-5)     # the GAE path at λ → 1 is the same

    # the loss uses those weights: its gradient is Σ_h ∇log π ψ_h
    actor = make_policy(hidden=4, seed=0)
    batch = TensorDict({"observation": obs, "action": torch.randint(0, 5, (T, D, H), generator=g),
                        "next": {"reward": reward.unsqueeze(-1)}}, batch_size=[T, D, H])
    loss = PolicyGradientLoss(actor, gamma=gamma, baseline="linear", gae_lambda=0.7)
    got = torch.autograd.grad(loss(batch)["loss_objective"], list(actor.parameters()))
    want = torch.autograd.grad(-policy_gradient_surrogate(loss.log_prob(batch), gae).sum(), list(actor.parameters()))
    for a, b in zip(got, want):
        torch.testing.assert_close(a, b)
    assert "observation" in loss.in_keys


def test_gae_lambda_needs_the_linear_baseline():
    actor = make_policy(hidden=4)
    for baseline in ("none", "leave_one_out"):
        with pytest.raises(ValueError, match=r"estimator\.gae_lambda.*estimator\.baseline"):
            PolicyGradientLoss(actor, baseline=baseline, gae_lambda=0.95)
    with pytest.raises(ValueError, match=r"gae_lambda.*in \[0, 1\]"):
        PolicyGradientLoss(actor, baseline="linear", gae_lambda=1.5)
    assert PolicyGradientLoss(actor, baseline="linear", gae_lambda=0.95).gae_lambda == 0.95


# --- on the grid: unbiased (against the exact DP gradient) and lower variance than no baseline -----------------

H, GAMMA, GOAL = 10, 0.8, torch.tensor([[3.0, 2.0]])


def _exact_and_actor():
    actor = make_policy(hidden=8, seed=3)
    w = TensorDict.from_module(actor).data
    grid = TabularGrid(size=5, horizon=H, gamma=GAMMA, start=(0, 0))
    params = w.clone().requires_grad_(True)
    exact = torch.autograd.grad(grid.expected_return(grid.policy_probs(actor, params), GOAL).sum(),
                                list(params.values(True, True)))
    return actor, w, torch.cat([g.flatten() for g in exact])


def _chunks(actor, w, chunks, per_chunk):
    """A [chunks, per_chunk, H] batch from π(·; w) and one copy of w per chunk (independent chunk estimates)."""
    env = GridNavigationEnv(num_tasks=chunks, num_trajectories=per_chunk, horizon=H, start=(0, 0),
                            goals=GOAL.expand(chunks, 2))
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(H, actor, break_when_any_done=False)
    return batch, stack_params(w, chunks).requires_grad_(True)


def _per_chunk(theta, objective):
    grads = torch.autograd.grad(objective, list(theta.values(True, True)))
    return torch.cat([g.flatten(1) for g in grads], -1)              # [chunks, d]


def test_linear_baseline_is_unbiased_and_lowers_the_variance_on_the_grid():
    """10,000 trajectories in 100 chunks: within 4 standard errors of the exact ∇J; per-chunk MSE well below none's."""
    actor, w, exact = _exact_and_actor()
    batch, theta = _chunks(actor, w, 100, 100)
    est = {bl: _per_chunk(theta, -PolicyGradientLoss(actor, gamma=GAMMA, baseline=bl)(batch, params=theta)
                          ["loss_objective"]) for bl in ("none", "linear")}
    g = est["linear"]
    mean, se = g.mean(0), g.std(0) / g.shape[0] ** 0.5
    assert torch.nn.functional.cosine_similarity(mean, exact, dim=0) >= 0.99
    assert ((mean - exact).abs() <= 4 * se + 1e-6).all(), ((mean - exact).abs() / se).max()
    mse = {bl: ((e - exact) ** 2).sum(-1).mean() for bl, e in est.items()}      # ≈ trace of the covariance
    assert mse["linear"] < 0.75 * mse["none"], mse


def test_in_sample_fit_is_biased_where_leave_one_out_is_not():
    """pytorch-maml-rl's fit on all D trajectories absorbs part of each one's own return: with D = 5 it shrinks the
    estimate visibly towards 0; the leave-one-out fit does not."""
    actor, w, exact = _exact_and_actor()
    batch, theta = _chunks(actor, w, 2000, 5)
    loss = PolicyGradientLoss(actor, gamma=GAMMA, baseline="linear")
    loo = _per_chunk(theta, -loss(batch, params=theta)["loss_objective"])
    reward = batch["next", "reward"][..., 0]
    X = linear_baseline_features(batch["observation"]).flatten(-3, -2)           # [chunks, D·H, F]
    y = returns_to_go(reward, GAMMA).flatten(-2).double().unsqueeze(-1)
    beta = torch.linalg.solve(X.mT @ X + 1e-5 * torch.eye(X.shape[-1], dtype=X.dtype), X.mT @ y)
    V = (X @ beta).squeeze(-1).reshape(reward.shape).float()
    weights = discounted_reward_to_go(reward, GAMMA) - GAMMA ** torch.arange(H) * V
    in_sample = _per_chunk(theta, policy_gradient_surrogate(loss.log_prob(batch, theta), weights).sum())
    for g, unbiased in ((loo, True), (in_sample, False)):
        mean, se = g.mean(0), g.std(0) / g.shape[0] ** 0.5
        shrink = float(mean @ exact / (exact @ exact))
        if unbiased:
            assert ((mean - exact).abs() <= 4.5 * se + 1e-6).all() and abs(shrink - 1) < 0.05, shrink
        else:
            assert ((mean - exact).abs() / se).max() > 8 and shrink < 0.9, shrink
