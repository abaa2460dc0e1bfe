import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import TabularGrid
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import PolicyGradientLoss, discounted_reward_to_go, policy_gradient_surrogate


def _flat(td):
    return torch.cat([v.flatten(td.batch_dims) for v in td.values(True, True)], -1)


def test_reward_to_go_counts_gamma_from_the_episode_start():
    r = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    g = 0.9
    expected = [sum(g**l * r[0, l] for l in range(h, 4)) for h in range(4)]     # γ^l, not γ^(l-h)
    torch.testing.assert_close(discounted_reward_to_go(r, g)[0], torch.tensor(expected))


def test_surrogate_gradient_is_the_papers_estimator_by_hand():
    # g = mean_j Σ_h ∇log π(a_h|s_h) R^h: with log π = θ_h·x (a toy), the gradient is mean_j Σ_h x_jh R_jh.
    theta = torch.randn(3, requires_grad=True)
    x = torch.randn(2, 4, 3)                                                   # [D=2, H=4, d]
    R = torch.rand(2, 4)
    log_prob = (x * theta).sum(-1)
    policy_gradient_surrogate(log_prob, R).backward()
    torch.testing.assert_close(theta.grad, (x * R[..., None]).sum(1).mean(0))


def test_leave_one_out_baseline_by_hand():
    R = torch.tensor([[1.0, 2.0], [3.0, 6.0], [5.0, 1.0]])                     # [D=3, H=2]
    lp = torch.zeros(3, 2, requires_grad=True)
    policy_gradient_surrogate(lp, R, "leave_one_out").backward()
    b = torch.stack([(R.sum(0) - R[j]) / 2 for j in range(3)])
    torch.testing.assert_close(lp.grad, (R - b) / 3)
    with pytest.raises(ValueError, match="baseline must be one of"):
        policy_gradient_surrogate(lp, R, "mean")


@pytest.mark.parametrize("baseline", ["none", "leave_one_out"])
def test_estimator_matches_exact_dp_gradient(baseline):
    """20,000 trajectories: the mean estimate is within 4 standard errors of the exact ∇J, cosine >= 0.99."""
    H, gamma, goal = 10, 0.8, torch.tensor([[3.0, 2.0]])   # γ far from 1, so wrong discounting shows
    chunks, per_chunk = 100, 200                                               # 20,000 trajectories in all
    actor = make_policy(hidden=8, seed=3)
    w = TensorDict.from_module(actor).data
    grid = TabularGrid(size=5, horizon=H, gamma=gamma, start=(0, 0))
    params = w.clone().requires_grad_(True)
    exact = torch.autograd.grad(grid.expected_return(grid.policy_probs(actor, params), goal).sum(),
                                list(params.values(True, True)))
    exact = torch.cat([g.flatten() for g in exact])

    env = GridNavigationEnv(num_tasks=chunks, num_trajectories=per_chunk, horizon=H, start=(0, 0),
                            goals=goal.expand(chunks, 2))
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(H, actor, break_when_any_done=False)               # [100, 200, H]
    # Each chunk gets its own copy of w, so one backward pass returns 100 independent chunk estimates.
    theta = stack_params(w, chunks).requires_grad_(True)
    loss = PolicyGradientLoss(actor, gamma=gamma, baseline=baseline)
    grads = torch.autograd.grad(-loss(batch, params=theta)["loss_objective"], list(theta.values(True, True)))
    per_chunk_grad = torch.cat([g.flatten(1) for g in grads], -1)              # [100, d]
    mean = per_chunk_grad.mean(0)
    se = per_chunk_grad.std(0) / chunks ** 0.5
    cos = torch.nn.functional.cosine_similarity(mean, exact, dim=0)
    assert cos >= 0.99, cos
    assert ((mean - exact).abs() <= 4 * se + 1e-6).all(), ((mean - exact).abs() / se).max()


def test_task_batched_loss_equals_per_task_loop(paper_goals):
    actor = make_policy(hidden=16, seed=0)
    w = TensorDict.from_module(actor).data
    env = GridNavigationEnv(num_tasks=3, num_trajectories=6, horizon=8, goals=paper_goals)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(8, actor, break_when_any_done=False)
    theta = stack_params(w, 3)
    theta.apply_(lambda p: p + 0.2 * torch.randn_like(p))
    theta.requires_grad_(True)
    loss = PolicyGradientLoss(actor, gamma=0.9)
    out = loss(batch, params=theta)
    batched = _flat(TensorDict(dict(zip(theta.keys(True, True), torch.autograd.grad(
        out["loss_objective"], list(theta.values(True, True))))), batch_size=[3]))
    for i in range(3):
        th = theta[i].detach().clone().requires_grad_(True)
        o = loss(batch[i], params=th)
        g = torch.autograd.grad(o["loss_objective"], list(th.values(True, True)))
        torch.testing.assert_close(batched[i], torch.cat([x.flatten() for x in g]))
        torch.testing.assert_close(out["return"][i], o["return"])


def test_gradients_reach_only_the_parameters_passed(paper_goals):
    actor = make_policy(hidden=8, seed=0)
    env = GridNavigationEnv(num_tasks=3, num_trajectories=2, horizon=4, goals=paper_goals)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(4, actor, break_when_any_done=False)
    theta = stack_params(TensorDict.from_module(actor), 3).requires_grad_(True)
    PolicyGradientLoss(actor)(batch, params=theta)["loss_objective"].backward()
    assert all(p.grad is None for p in actor.parameters())
    assert all(v.grad is not None and v.grad.abs().sum() > 0 for v in theta.values(True, True))


def test_keys_are_configurable_and_bad_input_is_explained(paper_goals):
    actor = make_policy(hidden=8, seed=0)
    env = GridNavigationEnv(num_tasks=3, num_trajectories=2, horizon=4, goals=paper_goals)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(4, actor, break_when_any_done=False)
    loss = PolicyGradientLoss(actor)
    ref = loss(batch)["loss_objective"]
    batch.set(("next", "bonus"), batch.get(("next", "reward")))
    loss.set_keys(reward="bonus")
    assert ("next", "bonus") in loss.in_keys
    torch.testing.assert_close(loss(batch)["loss_objective"], ref)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(rewardz="x")
    with pytest.raises(KeyError, match="set_keys"):
        PolicyGradientLoss(actor)(batch.exclude(("next", "reward")))
    with pytest.raises(ValueError, match=r"\[\*tasks, D, H\]"):
        loss(batch[0, 0])
    with pytest.raises(ValueError, match="gamma must be in"):
        PolicyGradientLoss(actor, gamma=1.5)
