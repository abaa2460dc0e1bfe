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


def test_greedy_path_follows_the_argmax():
    grid = TabularGrid(size=5, horizon=4, start=(0, 0))
    probs = torch.zeros(grid.num_states, 5)
    probs[:, 3] = 1.0                                                     # always right
    path = grid.greedy_path(probs)
    assert path.tolist() == [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]]


@pytest.mark.parametrize("start", ["uniform", (0, 0)])
def test_occupancy_weights_the_rewards_into_the_return(paper_goals, start):
    grid = TabularGrid(size=5, horizon=7, gamma=0.9, start=start)
    probs = torch.softmax(torch.randn(3, grid.num_states, 5, generator=torch.Generator().manual_seed(0)), -1)
    occ = grid.occupancy(probs)                                                  # [3, S]
    assert occ.shape == (3, grid.num_states) and bool((occ >= 0).all())
    torch.testing.assert_close(occ.sum(-1), grid.discounts.sum().expand(3))     # Σ_s Σ_h γ^h d_h(s)
    J = (occ.unsqueeze(-1) * probs * grid.rewards(paper_goals)).sum((-2, -1))
    torch.testing.assert_close(J, grid.expected_return(probs, paper_goals))


def test_occupancy_of_two_steps_by_hand():
    grid = TabularGrid(size=5, horizon=2, gamma=0.5, start=(0, 0))
    probs = torch.softmax(torch.randn(grid.num_states, 5, generator=torch.Generator().manual_seed(1)), -1)
    centre = grid.index(torch.tensor([0.0, 0.0]))
    expected = grid.start_dist.clone()                       # d_0: the centre
    for a, move in enumerate(ACTIONS):                       # γ d_1: π(a|centre) on f(centre, a)
        expected[grid.index(move)] += 0.5 * probs[centre, a]
    torch.testing.assert_close(grid.occupancy(probs), expected)
