import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import ExactOracle, TabularGrid, is_exact
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy, stack_params

GOALS = torch.tensor([[3.0, 2.0], [-2.0, -3.0]])


def _oracle(hidden=8, horizon=8):
    actor = make_policy(hidden=hidden, seed=0)
    grid = TabularGrid(size=5, horizon=horizon, gamma=0.99)
    oracle = ExactOracle(grid, actor, num_tasks=2)
    oracle.set_tasks(GOALS)
    return oracle, actor, grid


def test_objective_is_the_exact_return_and_its_gradient_is_per_task():
    oracle, actor, grid = _oracle()
    w = stack_params(TensorDict.from_module(actor), 2)
    theta = w.apply(lambda p: p + 0.3 * torch.randn_like(p)).requires_grad_(True)
    out = oracle.objective(theta)
    J = grid.expected_return(grid.policy_probs(actor, theta.detach()), GOALS)
    torch.testing.assert_close(out["return"], J)
    assert out["loss_objective"].item() == pytest.approx(-J.sum().item(), rel=1e-6)
    out["loss_objective"].backward()
    for i in range(2):   # slice i of the stacked gradient is -∇J_i(θ_i) alone
        theta_i = theta.detach()[i].clone().requires_grad_(True)
        J_i = grid.expected_return(grid.policy_probs(actor, theta_i.unsqueeze(0)), GOALS[i:i + 1]).sum()
        grads = torch.autograd.grad(J_i, list(theta_i.values(True, True)))
        for key, g in zip(theta_i.keys(True, True), grads):
            torch.testing.assert_close(theta.grad[key][i], -g)


def test_shared_params_broadcast_over_tasks():
    oracle, actor, _ = _oracle()

    w = TensorDict.from_module(actor).data
    torch.testing.assert_close(oracle.expected_return(w), oracle.expected_return(stack_params(w, 2)))


def test_errors_say_how_to_fix_the_input():
    actor = make_policy(hidden=8, seed=0)
    grid = TabularGrid(size=5, horizon=4)
    with pytest.raises(ValueError, match="sampler it stands in for or num_tasks"):
        ExactOracle(grid, actor)
    oracle = ExactOracle(grid, actor, num_tasks=2)

    w = TensorDict.from_module(actor).data
    with pytest.raises(RuntimeError, match="set_tasks"):
        oracle.expected_return(w)
    with pytest.raises(ValueError, match=r"shape \[2, 2\]"):
        oracle.set_tasks(torch.zeros(3, 2))
    oracle.set_tasks(GOALS)
    with pytest.raises(ValueError, match="task-stacked"):
        oracle.expected_return(stack_params(w, 3))
    with pytest.raises(RuntimeError, match="wraps no sampler"):
        oracle.sample(w)


def test_wrapped_sampler_receives_the_goals_and_gives_sampled_diagnostics():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=5, seed=0)
    actor = make_policy(hidden=8, seed=0)
    oracle = ExactOracle(TabularGrid.from_env(env, gamma=0.99), actor, TrajectorySampler(env, actor))
    assert is_exact(oracle) and oracle.num_tasks == 2
    oracle.set_tasks(GOALS)
    torch.testing.assert_close(env.get_task()["goal"], GOALS)
    batch = oracle.sample()
    assert batch.batch_size == torch.Size([2, 3, 5])
    torch.testing.assert_close(batch["task", "goal"][:, 0, 0], GOALS)
    oracle.close()


def test_memrl_inner_step_with_the_oracle_is_the_exact_proximal_ascent_formula():
    """Algorithm 1, step 6 with exact gradients: θ¹ = w + β(∇J_i(w) - λ(w - w)) = w + β∇J_i(w); θ² adds -λ(θ¹ - w)."""
    oracle, actor, grid = _oracle()
    lam, beta = 2.0, 0.3
    algo = MEMRL(actor, ProximalAscent(steps=2, beta=beta), lam=lam, alpha=0.1)
    w = algo.w.data.clone()
    result = algo.adapt(oracle)
    theta = stack_params(w, 2)
    for _ in range(2):
        t = theta.clone().requires_grad_(True)
        J = oracle.expected_return(t).sum()
        grads = torch.autograd.grad(J, list(t.values(True, True)))
        theta = theta.clone()
        for (key, p), g in zip(t.items(True, True), grads):
            theta.set_(key, p.detach() + beta * (g - lam * (p.detach() - w[key])))
    for key, p in result.theta.items(True, True):
        torch.testing.assert_close(p, theta[key])
    torch.testing.assert_close(result.history["return"][0], oracle.expected_return(stack_params(w, 2)).detach())
