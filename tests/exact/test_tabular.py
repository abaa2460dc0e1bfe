import itertools
import math

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.envs import ACTIONS, GridNavigationEnv
from memrl_trl.exact import TabularGrid
from memrl_trl.modules import make_policy
from memrl_trl.objectives import sampled_return


@pytest.mark.parametrize("start", [(0, 0), "uniform"])
def test_optimum_beats_random_policies_and_equals_its_greedy_policy(paper_goals, start):
    grid = TabularGrid(size=5, horizon=12, gamma=0.95, start=start)
    j_star, greedy = grid.value_iteration(paper_goals)
    for seed in range(5):
        logits = torch.randn(3, grid.num_states, 5, generator=torch.Generator().manual_seed(seed)) * 3
        assert (grid.expected_return(logits.softmax(-1), paper_goals) <= j_star + 1e-5).all()
    one_hot = torch.nn.functional.one_hot(greedy, 5).float()            # [3, H, S, A]
    j_greedy = grid.expected_return(one_hot, paper_goals, time_dependent=True)
    torch.testing.assert_close(j_greedy, j_star)


def test_optimal_value_by_hand():
    # From the goal itself the best is to pause: reward 1 every step, J* = Σ_h γ^h.
    grid = TabularGrid(size=2, horizon=4, gamma=0.5, start=(1, 1))
    assert grid.optimal_return(torch.tensor([[1.0, 1.0]])).item() == pytest.approx(1 + 0.5 + 0.25 + 0.125)
    # One cell away: the first move reaches the goal, then pause.
    assert grid.optimal_return(torch.tensor([[1.0, 2.0]])).item() == pytest.approx(1 + 0.5 + 0.25 + 0.125)
    # Two cells away: e^-1 first, then 1, 1, 1 discounted.
    two = torch.tensor([[-1.0, 1.0]])
    assert grid.optimal_return(two).item() == pytest.approx(torch.e ** -1 + 0.5 + 0.25 + 0.125)


def test_uniform_policy_return_by_hand():
    # One step (H=1) from the centre of a 3x3 grid under the uniform policy: the mean of the 5 rewards.
    grid = TabularGrid(size=1, horizon=1, gamma=0.9, start=(0, 0))
    goal = torch.tensor([[1.0, 0.0]])
    probs = torch.full((grid.num_states, 5), 0.2)
    next_cells = [(0, 0), (0, 1), (0, -1), (1, 0), (-1, 0)]
    expected = sum(torch.exp(-torch.tensor(abs(x - 1) + abs(y))).item() for x, y in next_cells) / 5
    assert grid.expected_return(probs, goal).item() == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("start", [(0, 0), "uniform"])
def test_dp_return_matches_monte_carlo(paper_goals, start):
    gamma, H, D = 0.99, 15, 4000
    actor = make_policy(hidden=16, seed=1)
    grid = TabularGrid(size=5, horizon=H, gamma=gamma, start=start)
    exact = grid.expected_return(grid.policy_probs(actor), paper_goals).detach()
    env = GridNavigationEnv(num_tasks=3, num_trajectories=D, horizon=H, start=start, goals=paper_goals, seed=0)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        batch = env.rollout(H, actor, break_when_any_done=False)
    rewards = batch["next", "reward"].squeeze(-1)
    per_traj = (rewards * gamma ** torch.arange(H)).sum(-1)              # [3, D]
    se = per_traj.std(-1) / D ** 0.5
    mc = sampled_return(batch, gamma)
    torch.testing.assert_close(mc, per_traj.mean(-1))
    assert ((mc - exact).abs() <= 4 * se).all(), (mc, exact, se)


def test_policy_probs_of_stacked_params_match_each_task(paper_goals):
    from tensordict import TensorDict

    from memrl_trl.modules import stack_params

    actor = make_policy(hidden=8, seed=0)
    w = TensorDict.from_module(actor)
    theta = stack_params(w, 3)
    theta.apply_(lambda p: p + 0.3 * torch.randn_like(p))
    grid = TabularGrid()
    stacked = grid.policy_probs(actor, theta)
    for i in range(3):
        torch.testing.assert_close(stacked[i], grid.policy_probs(actor, theta[i]))


@pytest.mark.parametrize("action, cells", [
    (0, [[0, 0]] * 5),                                    # pause
    (1, [[0, 0], [0, 1], [0, 2], [0, 3], [0, 4]]),        # up: +y
    (2, [[0, 0], [0, -1], [0, -2], [0, -3], [0, -4]]),    # down: -y
    (3, [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]),        # right: +x
    (4, [[0, 0], [-1, 0], [-2, 0], [-3, 0], [-4, 0]]),    # left: -x
], ids=["pause", "up", "down", "right", "left"])
def test_greedy_path_follows_the_argmax(action, cells):
    grid = TabularGrid(size=5, horizon=4, start=(0, 0))
    probs = torch.zeros(grid.num_states, 5)
    probs[:, action] = 1.0
    assert grid.greedy_path(probs).tolist() == cells


#: the paper's moves (Section IV) in action order, written out here rather than read from the library
MOVES = [(0, 0), (0, 1), (0, -1), (1, 0), (-1, 0)]          # pause, up, down, right, left; x first


def _brute_force(size, horizon, gamma, start, probs, goal):
    """(J, occupancy) by summing over every start cell and every one of the 5^H action sequences.

    Independent of ``TabularGrid``: moves from :data:`MOVES`, cells indexed x-major as (x + size)·(2·size + 1) +
    (y + size), off-grid moves clipped to the border, r = exp(-‖s' - goal‖₁), P(path) = d_0(s_0) Π_h π_h(a_h|s_h).
    ``probs`` is ``[S, A]`` or ``[H, S, A]`` (one policy per step).
    """
    side = 2 * size + 1
    table = probs.tolist() if probs.dim() == 3 else [probs.tolist()] * horizon
    cells = [(x, y) for x in range(-size, size + 1) for y in range(-size, size + 1)]
    starts = cells if start == "uniform" else [tuple(start)]
    gx, gy = goal
    J, occ = 0.0, [0.0] * side**2
    for x0, y0 in starts:
        for actions in itertools.product(range(5), repeat=horizon):
            p, ret, (x, y), visited = 1.0 / len(starts), 0.0, (x0, y0), []
            for h, a in enumerate(actions):
                s = (x + size) * side + (y + size)
                visited.append(s)
                p *= table[h][s][a]
                x = min(max(x + MOVES[a][0], -size), size)
                y = min(max(y + MOVES[a][1], -size), size)
                ret += gamma**h * math.exp(-(abs(x - gx) + abs(y - gy)))
            J += p * ret
            for h, s in enumerate(visited):     # Σ_h γ^h P(s_h = s), summed over the paths through s
                occ[s] += p * gamma**h
    return J, occ


@pytest.mark.parametrize("time_dependent", [False, True], ids=["stationary", "per_step"])
@pytest.mark.parametrize("start", [(1, -1), "uniform"], ids=["fixed", "uniform"])
def test_return_and_occupancy_equal_a_brute_force_sum_over_action_sequences(start, time_dependent):
    """Every path of a 5×5 grid over H = 3 steps, weighted by its probability: the DP's J_i and occupancy agree.

    The goals and the policy are asymmetric, so swapping two moves (up/down, left/right) changes both.
    """
    size, H, gamma = 2, 3, 0.8
    goals = torch.tensor([[2.0, 1.0], [-1.0, 2.0], [0.0, -2.0]])
    grid = TabularGrid(size=size, horizon=H, gamma=gamma, start=start)
    shape = (3, H, grid.num_states, 5) if time_dependent else (3, grid.num_states, 5)
    probs = torch.softmax(2 * torch.randn(shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64),
                          -1).float()
    J = grid.expected_return(probs, goals, time_dependent=time_dependent)
    for i in range(3):
        J_ref, occ_ref = _brute_force(size, H, gamma, start, probs[i], goals[i].tolist())
        assert J[i].item() == pytest.approx(J_ref, rel=1e-5)
        if not time_dependent:
            torch.testing.assert_close(grid.occupancy(probs[i]), torch.tensor(occ_ref), rtol=1e-5, atol=1e-7)
    if not time_dependent:
        occ = grid.occupancy(probs)                                                  # [3, S]
        torch.testing.assert_close(occ.sum(-1), torch.full((3,), 1 + gamma + gamma**2))   # Σ_s Σ_h γ^h d_h(s)


def test_occupancy_of_two_steps_by_hand():
    grid = TabularGrid(size=5, horizon=2, gamma=0.5, start=(0, 0))
    probs = torch.softmax(torch.randn(grid.num_states, 5, generator=torch.Generator().manual_seed(1)), -1)
    centre = grid.index(torch.tensor([0.0, 0.0]))
    expected = grid.start_dist.clone()                       # d_0: the centre
    for a, move in enumerate(ACTIONS):                       # γ d_1: π(a|centre) on f(centre, a)
        expected[grid.index(move)] += 0.5 * probs[centre, a]
    torch.testing.assert_close(grid.occupancy(probs), expected)


def test_the_model_takes_task_tensordicts_as_the_evaluators_pass_them():
    """The evaluators hand the model the task TensorDict itself (they never name a family's fields)."""
    from tensordict import TensorDict

    tab = TabularGrid(size=2, horizon=4, gamma=0.9)
    goals = torch.tensor([[1.0, 1.0], [-2.0, 0.0]])
    tasks = TensorDict(goal=goals, batch_size=[2])
    probs = torch.full((2, tab.num_states, 5), 0.2)
    assert torch.equal(tab.optimal_return(tasks), tab.optimal_return(goals))
    assert torch.equal(tab.expected_return(probs, tasks), tab.expected_return(probs, goals))
