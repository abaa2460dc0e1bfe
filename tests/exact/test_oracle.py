import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import ExactOracle, TabularGrid
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy, stack_params

GOALS = torch.tensor([[3.0, 2.0], [-2.0, -3.0]])
SIZE, GAMMA = 5, 0.99
#: the paper's moves (Section IV) in action order, written out here rather than read from the library
MOVES = torch.tensor([[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0]])    # pause, up, down, right, left; x first


def _oracle(hidden=8, horizon=8):
    actor = make_policy(hidden=hidden, seed=0)
    grid = TabularGrid(size=SIZE, horizon=horizon, gamma=GAMMA)
    oracle = ExactOracle(grid, actor, num_tasks=2)
    oracle.set_tasks(GOALS)
    return oracle, actor, grid


def _policy_value(actor, params, goal, horizon):
    """J(θ) of one task by backward policy evaluation, written independently of ``TabularGrid``:

    V_H = 0,  V_h(s) = Σ_a π(a|s; θ) [r(s, a) + γ V_{h+1}(clip(s + move_a))],  J = mean_s V_0(s) (uniform start),

    with r(s, a) = exp(-‖clip(s + move_a) - goal‖₁) and π the softmax of the network's logits at every cell,
    evaluated with the plain (unstacked) parameters of this one task. Differentiable in ``params``.
    """
    r = torch.arange(-SIZE, SIZE + 1)
    cells = torch.stack(torch.meshgrid(r, r, indexing="ij"), -1).reshape(-1, 2)          # [S, 2]
    nxt = (cells[:, None] + MOVES[None]).clamp(-SIZE, SIZE)                                # [S, A, 2]
    lookup = {tuple(c): i for i, c in enumerate(cells.tolist())}
    nxt_index = torch.tensor([[lookup[tuple(c)] for c in row] for row in nxt.tolist()])  # [S, A]
    reward = torch.exp(-(nxt - torch.as_tensor(goal)).abs().sum(-1))                     # [S, A]
    with params.to_module(actor, preserve_module_state=False):
        pi = torch.softmax(actor.module[0].module(cells.float()), -1)        # the network: observation -> logits
    V = torch.zeros(len(cells))
    for _ in range(horizon):
        V = (pi * (reward + GAMMA * V[nxt_index])).sum(-1)
    return V.mean()


def _grads(value, params):
    return dict(zip(params.keys(True, True), torch.autograd.grad(value, list(params.values(True, True)))))


def test_objective_is_the_exact_return_and_its_gradient_is_per_task():
    oracle, actor, grid = _oracle()
    w = stack_params(TensorDict.from_module(actor), 2)
    theta = w.apply(lambda p: p + 0.3 * torch.randn_like(p)).requires_grad_(True)
    out = oracle.objective(theta)
    out["loss_objective"].backward()
    for i in range(2):   # task i: J_i(θ_i) and slice i of the stacked gradient, -∇J_i(θ_i) alone
        theta_i = theta.detach()[i].clone().requires_grad_(True)
        J_i = _policy_value(actor, theta_i, GOALS[i], grid.horizon)
        assert out["return"][i].item() == pytest.approx(J_i.item(), rel=1e-5)
        for key, g in _grads(J_i, theta_i).items():
            torch.testing.assert_close(theta.grad[key][i], -g, rtol=1e-4, atol=1e-7)
    assert out["loss_objective"].item() == pytest.approx(-out["return"].sum().item(), rel=1e-6)


def test_shared_params_broadcast_over_tasks():
    oracle, actor, grid = _oracle()
    w = TensorDict.from_module(actor).data
    J = oracle.expected_return(w)                       # unstacked w: every task evaluated at the same w
    assert J.shape == (2,)
    for i in range(2):
        assert J[i].item() == pytest.approx(_policy_value(actor, w, GOALS[i], grid.horizon).item(), rel=1e-5)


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
    assert oracle.num_tasks == 2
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
        theta = theta.clone()
        for i in range(2):
            t = theta[i].clone().requires_grad_(True)
            for key, g in _grads(_policy_value(actor, t, GOALS[i], grid.horizon), t).items():
                theta[key][i] = t[key].detach() + beta * (g - lam * (t[key].detach() - w[key]))
    for key, p in result.theta.items(True, True):
        torch.testing.assert_close(p, theta[key])
    # the first recorded return is J_i(θ^0 = w) of each task
    for i in range(2):
        J_i = _policy_value(actor, w, GOALS[i], grid.horizon).item()
        assert result.history["return"][0][i].item() == pytest.approx(J_i, rel=1e-5)
