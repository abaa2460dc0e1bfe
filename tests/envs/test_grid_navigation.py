import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import check_env_specs

from memrl_trl.envs import ACTIONS, GridNavigationEnv

PAUSE, UP, DOWN, RIGHT, LEFT = range(5)


def test_actions_are_the_papers_order():
    assert ACTIONS.tolist() == [[0, 0], [0, 1], [0, -1], [1, 0], [-1, 0]]


@pytest.mark.parametrize("start", [(0, 0), "uniform"])
def test_check_env_specs(start):
    env = GridNavigationEnv(num_tasks=3, num_trajectories=4, horizon=6, start=start, goals=[[1, 1], [2, 2], [3, 3]])
    check_env_specs(env)


def _step(env, td, action):
    td["action"] = torch.full(env.batch_size, action, dtype=torch.long)
    td = env.step(td)
    return td, env.step_mdp(td)


def test_transitions_and_rewards_by_hand():
    env = GridNavigationEnv(num_tasks=1, num_trajectories=1, horizon=10, start=(0, 0), goals=[[2, 1]])
    td = env.reset()
    expected = [  # (action, next cell, reward = exp(-|next - goal|_1))
        (RIGHT, (1, 0), math.exp(-2)),
        (UP, (1, 1), math.exp(-1)),
        (RIGHT, (2, 1), 1.0),
        (PAUSE, (2, 1), 1.0),
        (DOWN, (2, 0), math.exp(-1)),
        (LEFT, (1, 0), math.exp(-2)),
    ]
    for action, cell, reward in expected:
        out, td = _step(env, td, action)
        assert out["next", "observation"][0, 0].tolist() == list(cell)
        assert out["next", "reward"][0, 0, 0].item() == pytest.approx(reward, rel=1e-6)
        assert out["next", "task", "goal"][0, 0].tolist() == [2, 1]


@pytest.mark.parametrize(
    "corner, blocked",
    [((5, 5), (UP, RIGHT)), ((-5, -5), (DOWN, LEFT)), ((5, -5), (DOWN, RIGHT)), ((-5, 5), (UP, LEFT))],
)
def test_moves_off_the_grid_stay_on_the_border(corner, blocked):
    env = GridNavigationEnv(num_tasks=1, num_trajectories=1, horizon=10, start=corner)
    for action in blocked:
        out, _ = _step(env, env.reset(), action)
        assert out["next", "observation"][0, 0].tolist() == list(corner)


def test_fixed_horizon_truncates_at_H_and_never_terminates():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=7)
    r = env.rollout(7, break_when_any_done=False)
    done = r["next", "done"].squeeze(-1)
    assert not done[..., :-1].any() and done[..., -1].all()
    assert not r["next", "terminated"].any()
    assert r["elapsed_steps"][..., 0, 0].eq(0).all()


def test_goals_survive_auto_resets(paper_goals):
    env = GridNavigationEnv(num_tasks=3, num_trajectories=4, horizon=5, start="uniform", goals=paper_goals, seed=1)
    r = env.rollout(3 * 5, break_when_any_done=False)   # three episodes, auto-reset twice
    assert torch.equal(r["task", "goal"], paper_goals[:, None, None].expand(3, 4, 15, 2))
    assert r["elapsed_steps"][..., 5, 0].eq(0).all()       # the second episode really started over


def test_goals_survive_partial_resets(paper_goals):
    # Collectors reset done sub-envs with a td that holds little more than "_reset" and zero-fill whatever
    # _reset omits for them: the reset sub-envs' goals must come back from the env, not as (0, 0).
    env = GridNavigationEnv(num_tasks=3, num_trajectories=4, horizon=5, goals=paper_goals)
    mask = torch.zeros(3, 4, 1, dtype=torch.bool)
    mask[:, ::2] = True
    goals = paper_goals[:, None].expand(3, 4, 2)
    only_mask = env.reset(TensorDict({"_reset": mask}, batch_size=[3, 4]))
    assert torch.equal(only_mask["task", "goal"][:, ::2], goals[:, ::2])
    full = env.reset().set("_reset", mask)
    assert torch.equal(env.reset(full)["task", "goal"], goals)


def test_new_tasks_apply_at_the_next_reset(paper_goals):
    env = GridNavigationEnv(num_tasks=3, num_trajectories=2, horizon=3)
    env.set_task(paper_goals)
    assert torch.equal(env.get_task()["goal"], paper_goals)
    assert torch.equal(env.reset()["task", "goal"][:, 0], paper_goals)


def test_uniform_start_covers_the_grid_and_is_seeded():
    a = GridNavigationEnv(num_tasks=1, num_trajectories=5000, start="uniform", seed=3).reset()["observation"]
    b = GridNavigationEnv(num_tasks=1, num_trajectories=5000, start="uniform", seed=3).reset()["observation"]
    assert torch.equal(a, b)
    assert len(torch.unique(a.reshape(-1, 2), dim=0)) == 121
    assert a.min() == -5 and a.max() == 5


def test_goal_outside_the_grid_is_rejected():
    with pytest.raises(ValueError, match=r"outside the grid.*\[-5, 5\]"):
        GridNavigationEnv(num_tasks=1, goals=[[6, 0]])
    env = GridNavigationEnv(num_tasks=2)
    with pytest.raises(ValueError, match=r"outside the grid"):
        env.set_task([[0, 0], [0, -7]])
    with pytest.raises(ValueError, match=r"2 tasks"):
        env.set_task([[0, 0]])
    with pytest.raises(ValueError, match=r"env.start.*outside the grid"):
        GridNavigationEnv(start=(9, 9))


@pytest.mark.parametrize("bad", [5, -1])
def test_action_outside_range_is_rejected(bad):
    env = GridNavigationEnv(num_tasks=1, num_trajectories=2)
    td = env.reset()
    td["action"] = torch.tensor([[0, bad]])
    with pytest.raises(ValueError, match=r"action indices must be in 0\.\.4"):
        env.step(td)


def test_float_actions_are_rejected():
    env = GridNavigationEnv(num_tasks=1, num_trajectories=1)
    td = env.reset()
    td["action"] = torch.zeros(1, 1)
    with pytest.raises(TypeError, match="integer action indices"):
        env._step(td)


@pytest.mark.parametrize("field", ["horizon", "num_trajectories", "num_tasks"])
def test_sizes_below_one_are_rejected(field):
    with pytest.raises(ValueError, match=rf"env\.{field} must be an integer >= 1"):
        GridNavigationEnv(**{field: 0})
