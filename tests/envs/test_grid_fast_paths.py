"""The env's shortcuts agree with the generic TorchRL path they replace."""

import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs

from memrl_trl.envs import GridNavigationEnv


def _stepped(env):
    td = env.reset()
    td["action"] = torch.randint(0, 5, env.batch_size)
    return td


def test_step_post_processing_shortcut_equals_envbase(paper_goals):
    """_step returns reward [*B, 1] and every done key, so EnvBase's generic post-processing changes nothing."""
    env = GridNavigationEnv(3, 4, horizon=3, goals=paper_goals)
    td = _stepped(env)
    ours = env._step_proc_data(env._step(td))
    generic = EnvBase._step_proc_data(env, env._step(td))
    assert set(ours.keys(True, True)) == set(generic.keys(True, True))
    for key in ours.keys(True, True):
        assert ours[key].shape == generic[key].shape and torch.equal(ours[key], generic[key]), key


def test_type_checks_still_run_when_asked(paper_goals):
    env = GridNavigationEnv(3, 4, horizon=3, goals=paper_goals)
    env.run_type_checks = True
    check_env_specs(env)
    out = env.step(_stepped(env))
    assert out["next", "reward"].shape == (3, 4, 1)


def test_transition_is_the_step(paper_goals):
    env = GridNavigationEnv(3, 4, horizon=3, goals=paper_goals, start="uniform", seed=0)
    td = _stepped(env)
    nxt = env._step(td)
    obs, reward, terminated = env.transition(td["observation"], td["action"], td["task", "goal"])
    assert terminated is None                      # the grid never terminates
    assert torch.equal(obs, nxt["observation"]) and torch.equal(reward, nxt["reward"])


def test_check_actions_can_be_turned_off():
    env = GridNavigationEnv(1, 2, horizon=3, check_actions=False)
    td = env.reset()
    td["action"] = torch.tensor([[1, 3]])
    check_env_specs(env)
    assert env.step(td)["next", "observation"].tolist() == [[[0.0, 1.0], [1.0, 0.0]]]
