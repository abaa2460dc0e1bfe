"""The gymnasium version of the grid is the same MDP as the batched TorchRL env; `import memrl_trl` registers the
gymnasium ids, and the task verbs are reached through gymnasium's wrappers."""

import importlib
import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from memrl_trl.envs import ENV_ID, POINT_ENV_ID, GridNavigationEnv, GridNavigationGymEnv
from tests.helpers import ROOT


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


# --- registration by `import memrl_trl`, and task setting through gymnasium's wrappers ----------------------------

REGISTRATION_CHILD = r"""
import json, sys
import gymnasium
before = sorted(i for i in gymnasium.registry if i.startswith("memrl_trl/"))
import memrl_trl
after = {i: [gymnasium.registry[i].entry_point, gymnasium.registry[i].max_episode_steps]
         for i in gymnasium.registry if i.startswith("memrl_trl/")}
light = "torchrl" not in sys.modules and "memrl_trl.envs" not in sys.modules
print(json.dumps({"before": before, "after": after, "light": light}))
"""

#: gymnasium's "module:id" form imports memrl_trl itself; then every registered id makes an env that steps
MAKE_CHILD = r"""
import json, sys
import gymnasium
imported_before = "memrl_trl" in sys.modules
env = gymnasium.make("memrl_trl:memrl_trl/GridNavigation-v0", goal=(1, 0))
env.reset(seed=0)
made = {"module form": [imported_before, env.step(3)[1]]}
for env_id in [i for i in gymnasium.registry if i.startswith("memrl_trl/")]:
    env = gymnasium.make(env_id)
    obs, _ = env.reset(seed=0)
    obs, reward, *_ = env.step(env.action_space.sample())
    made[env_id] = [type(env.unwrapped).__name__, list(obs.shape), float(reward)]
    env.close()
print(json.dumps(made))
"""


def _child(code):
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.mark.slow
def test_import_memrl_trl_registers_every_id_and_gymnasium_makes_each():
    from memrl_trl.envs.locomotion import ANT_DIR_ID, CHEETAH_DIR_ID, CHEETAH_VEL_ID

    got = _child(REGISTRATION_CHILD)
    assert got["before"] == []                                 # a fresh interpreter: gymnasium alone knows none
    assert set(got["after"]) == {ENV_ID, POINT_ENV_ID, CHEETAH_VEL_ID, CHEETAH_DIR_ID, ANT_DIR_ID}
    assert got["light"]                                        # registering imported neither torchrl nor the envs
    made = _child(MAKE_CHILD)
    # start (0, 0), action 3 = right: onto the goal (1, 0), reward exp(0), without an explicit import
    assert made.pop("module form") == [False, 1.0]
    assert set(made) == set(got["after"])
    for env_id, (entry_point, max_steps) in got["after"].items():
        module, cls = entry_point.split(":")
        assert made[env_id][0] == cls == getattr(importlib.import_module(module), cls).__name__
        assert max_steps == (1000 if "Cheetah" in env_id or "Ant" in env_id else None)
    assert made[ENV_ID][1] == [2] and made[CHEETAH_VEL_ID][1] == [17] and made[POINT_ENV_ID][1] == [2]


@pytest.mark.parametrize("env_id, wrappers", [
    (ENV_ID, ["OrderEnforcing", "PassiveEnvChecker"]),
    ("memrl_trl/HalfCheetahVel-v0", ["TimeLimit", "OrderEnforcing", "PassiveEnvChecker"]),
])
def test_make_wraps_the_env_and_hides_set_task(env_id, wrappers):
    env = gymnasium.make(env_id)
    chain, inner = [], env
    while isinstance(inner, gymnasium.Wrapper):
        chain.append(type(inner).__name__)
        inner = inner.env
    assert chain == wrappers and inner is env.unwrapped
    with pytest.raises(AttributeError, match="set_task"):
        env.set_task                                                   # noqa: B018 - the access itself fails
    assert env.get_wrapper_attr("set_task") == env.unwrapped.set_task
    env.close()


def test_set_task_through_the_wrappers_changes_the_grid_reward():
    env = gymnasium.make(ENV_ID, goal=(4, 4), horizon=5)
    env.reset(seed=0)
    assert env.step(3)[1] == pytest.approx(np.exp(-7.0))               # (1, 0) is 3 + 4 cells from (4, 4)
    env.unwrapped.set_task((1, 1))
    assert env.step(1)[1] == 1.0                                       # up, onto (1, 1): the new goal
    env.get_wrapper_attr("set_task")((-2, 1))
    assert env.unwrapped.get_task().tolist() == [-2, 1]
    assert env.step(0)[1] == pytest.approx(np.exp(-3.0))               # pause at (1, 1): 3 + 0 cells from (-2, 1)


def test_set_task_through_the_wrappers_changes_the_point_and_cheetah_rewards():
    point = gymnasium.make(POINT_ENV_ID, goal=(0.3, -0.2))
    point.reset(seed=0)
    point.get_wrapper_attr("set_task")((0.1, 0.0))
    assert point.step(np.array([0.1, 0.0], dtype=np.float32))[1] == pytest.approx(0.0, abs=1e-7)   # s' = g
    cheetah = gymnasium.make("memrl_trl/HalfCheetahVel-v0", velocity=1.5)
    rewards = {}
    for velocity in (1.5, 0.25):
        cheetah.unwrapped.set_task(velocity=velocity)
        cheetah.reset(seed=0)                                  # the same start state, so the same x velocity
        _, rewards[velocity], *_, info = cheetah.step(np.zeros(6, dtype=np.float32))
    # zero action: no control cost, r = -|v_x - v_goal|
    assert rewards[1.5] == pytest.approx(-abs(info["x_velocity"] - 1.5))
    assert rewards[0.25] == pytest.approx(-abs(info["x_velocity"] - 0.25))


def test_set_task_through_a_vector_env():
    venv = gymnasium.make_vec(ENV_ID, num_envs=3, vectorization_mode="sync", goal=(4, 4), horizon=5)
    venv.call("set_task", (1, 0))                                      # every copy
    assert [g.tolist() for g in venv.call("get_task")] == [[1, 0]] * 3
    venv.envs[2].unwrapped.set_task((0, 1))                            # one copy its own task
    venv.reset(seed=0)
    _, rewards, *_ = venv.step(np.array([3, 1, 1]))                    # right, up, up from (0, 0)
    assert rewards.tolist() == pytest.approx([1.0, np.exp(-2.0), 1.0])
    venv.close()
