"""The gymnasium version of the grid is the same MDP as the batched TorchRL env."""

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from memrl_trl.envs import ENV_ID, GridNavigationEnv, GridNavigationGymEnv


def test_passes_gymnasiums_env_checker():
    check_env(GridNavigationGymEnv(goal=(4, 4)), skip_render_check=True)
    check_env(GridNavigationGymEnv(goal=(-2, 3), start="uniform"), skip_render_check=True)


@pytest.mark.parametrize("start", [(0, 0), (5, -5)])
def test_transitions_and_rewards_equal_the_batched_env(paper_goals, start):
    H = 12
    env = GridNavigationEnv(num_tasks=3, num_trajectories=1, horizon=H, goals=paper_goals, start=start)
    actions = torch.randint(0, 5, (3, 1, H))
    td = env.reset()
    ref_obs, ref_rew = [], []
    for h in range(H):
        td["action"] = actions[..., h]
        td = env.step(td)
        ref_obs.append(td["next", "observation"][:, 0])
        ref_rew.append(td["next", "reward"][:, 0, 0])
        td = env.step_mdp(td) if h < H - 1 else td
    for i, goal in enumerate(paper_goals.int().tolist()):
        g = GridNavigationGymEnv(goal=goal, horizon=H, start=start)
        obs, _ = g.reset(seed=0)
        assert obs.tolist() == list(start)
        for h in range(H):
            obs, r, terminated, truncated, _ = g.step(int(actions[i, 0, h]))
            np.testing.assert_array_equal(obs, ref_obs[h][i].numpy())
            assert r == pytest.approx(float(ref_rew[h][i]), rel=1e-6)
            assert not terminated and truncated == (h == H - 1)


def test_registered_and_vectorised():
    venv = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ENV_ID, goal=(1, 2), horizon=3)] * 4)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 2)
    obs, r, term, trunc, _ = venv.step(np.array([1, 3, 0, 4]))
    assert obs.tolist() == [[0, 1], [1, 0], [0, 0], [-1, 0]] and r.shape == (4,)
    venv.close()


def test_task_verbs_and_errors():
    g = GridNavigationGymEnv(goal=(1, 1))
    g.set_task((3, -2))
    assert g.get_task().tolist() == [3, -2]
    with pytest.raises(ValueError, match="goal must be an integer cell"):
        g.set_task((9, 0))
    g.reset()
    with pytest.raises(ValueError, match="action must be an index"):
        g.step(7)
    with pytest.raises(ValueError, match="start must be 'uniform'"):
        GridNavigationGymEnv(start="corner")
