"""MAML's 2-D point navigation: dynamics and rewards by hand, termination, partial resets, task verbs, gymnasium."""

import math

import gymnasium
import matplotlib
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import check_env_specs

import memrl_trl.envs.gym_point  # noqa: F401  (registers POINT_ENV_ID)
from memrl_trl.envs.gym_point import POINT_ENV_ID, PointNavigationGymEnv
from memrl_trl.envs.point_navigation import PointNavigationEnv

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

GOALS = torch.tensor([[0.2, 0.0], [-0.3, 0.1]])


def _step(env, td, action):
    td["action"] = torch.as_tensor(action, dtype=torch.float32).expand(*env.batch_size, 2).clone()
    out = env.step(td)
    return out, env.step_mdp(out)


def test_dynamics_and_rewards_by_hand():
    goal = (0.3, -0.2)
    env = PointNavigationEnv(num_tasks=1, num_trajectories=1, horizon=10, goals=[goal])
    td = env.reset()
    assert td["observation"].tolist() == [[[0.0, 0.0]]]
    expected = [  # (raw action, position after clip(a, -0.1, 0.1) is added)
        ((0.05, -0.02), (0.05, -0.02)),    # inside the box: unchanged
        ((0.5, 0.0), (0.15, -0.02)),       # x clipped to +0.1
        ((-0.3, -0.07), (0.05, -0.09)),    # x clipped to -0.1, y inside
        ((1.0, -1.0), (0.15, -0.19)),      # both clipped, opposite signs
        ((-0.02, -7.0), (0.13, -0.29)),    # y clipped to -0.1
    ]
    for action, pos in expected:
        out, td = _step(env, td, action)
        assert out["next", "observation"][0, 0].tolist() == pytest.approx(pos, abs=1e-6)
        reward = -math.hypot(pos[0] - goal[0], pos[1] - goal[1])
        assert out["next", "reward"].shape == (1, 1, 1)
        assert out["next", "reward"].item() == pytest.approx(reward, abs=1e-6)
        # the stored action is the policy's raw one, so its log-prob is the one the policy sampled
        assert out["action"][0, 0].tolist() == pytest.approx(action)
        assert out["next", "task", "goal"][0, 0].tolist() == pytest.approx(goal)
        assert not out["next", "done"].any() and not out["next", "terminated"].any()


def test_truncated_exactly_at_H_and_never_terminated_by_default():
    H = 6
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=H, goals=GOALS)
    r = env.rollout(H, break_when_any_done=False)
    assert r.batch_size == (2, 3, H)
    assert r["observation"].shape == (2, 3, H, 2) and r["action"].shape == (2, 3, H, 2)
    assert r["next", "reward"].shape == (2, 3, H, 1) and r["next", "done"].shape == (2, 3, H, 1)
    done = r["next", "done"].squeeze(-1)
    assert not done[..., :-1].any() and done[..., -1].all()
    assert torch.equal(r["next", "truncated"], r["next", "done"]) and not r["next", "terminated"].any()
    assert r["elapsed_steps"][..., :, 0].tolist() == [[list(range(H))] * 3] * 2
    # a policy that always heads to the goal at full speed ends its episode there without terminating
    td = env.reset()
    for h in range(H):
        out, td = _step(env, td, torch.tensor([0.1, -0.1]))
        assert out["next", "done"].all() == (h == H - 1)


@pytest.mark.parametrize("tol", [None, 0.05])
def test_check_env_specs(tol):
    env = PointNavigationEnv(num_tasks=3, num_trajectories=4, horizon=5, goal_tolerance=tol, seed=0)
    env.set_task(env.sample_tasks())
    check_env_specs(env)
    env.run_type_checks = True
    out = env.step(env.reset().set("action", torch.zeros(3, 4, 2)))
    assert out["next", "reward"].shape == (3, 4, 1)


def test_step_post_processing_shortcut_equals_envbase():
    env = PointNavigationEnv(2, 3, horizon=4, goals=GOALS, goal_tolerance=0.05)
    td = env.reset().set("action", torch.randn(2, 3, 2))
    ours = env._step_proc_data(env._step(td))
    generic = EnvBase._step_proc_data(env, env._step(td))
    assert set(ours.keys(True, True)) == set(generic.keys(True, True))
    for key in ours.keys(True, True):
        assert ours[key].shape == generic[key].shape and torch.equal(ours[key], generic[key]), key


@pytest.mark.parametrize("tol", [None, 0.3])
def test_transition_is_the_step(tol):
    env = PointNavigationEnv(2, 5, horizon=4, goals=GOALS, goal_tolerance=tol)
    td = env.reset().set("action", 0.2 * torch.randn(2, 5, 2))
    td["position"] = 0.3 * torch.randn(2, 5, 2)                 # the state _step reads (not "observation")
    nxt = env._step(td)
    obs, reward, terminated = env.transition(td["position"], td["action"], td["task", "goal"])
    assert torch.equal(obs, nxt["observation"]) and torch.equal(reward, nxt["reward"])
    if tol is None:
        assert terminated is None and not nxt["terminated"].any()
    else:
        assert terminated.shape == (2, 5, 1) and torch.equal(terminated, nxt["terminated"])
        assert 0 < terminated.sum() < 10  # both outcomes occur in this batch


def test_terminates_at_the_goal_and_not_before():
    env = PointNavigationEnv(num_tasks=1, num_trajectories=1, horizon=10, goal_tolerance=0.01, goals=[[0.2, 0.1]])
    td = env.reset()
    out, td = _step(env, td, (0.1, 0.05))     # (0.1, 0.05): x still 0.1 away
    assert not out["next", "terminated"].any() and not out["next", "done"].any()
    out, td = _step(env, td, (0.1, 0.05))     # (0.2, 0.1): at the goal
    assert out["next", "terminated"].all() and out["next", "done"].all() and not out["next", "truncated"].any()
    # one coordinate within tolerance is not enough
    env.set_task([[0.2, 0.5]])
    td = env.reset()
    for _ in range(2):
        out, td = _step(env, td, (0.1, 0.0))
    assert not out["next", "terminated"].any()


def _homing(td):
    """Column 0 of every task heads to its goal at full speed (terminating early); the others stand still."""
    action = (td["task", "goal"] - td["observation"]).clamp(-0.1, 0.1)
    action[:, 1:] = 0.0
    return td.set("action", action)


def _check_goals_survive_early_ends(r, T):
    # task 0 reaches (0.2, 0) in 2 steps, task 1 reaches (-0.3, 0.1) in 3 steps, then restart at the origin
    goals = GOALS[:, None, None].expand(2, 3, T, 2)
    assert torch.equal(r["task", "goal"], goals) and torch.equal(r["next", "task", "goal"], goals)
    term = r["next", "terminated"][..., 0]
    for i, length in enumerate((2, 3)):
        ends = [t for t in range(T) if (t + 1) % length == 0]
        assert term[i, 0].nonzero().flatten().tolist() == ends
        assert not term[i, 1:].any()
        for t in (ends[:-1] if ends[-1] == T - 1 else ends):
            assert r["observation"][i, 0, t + 1].tolist() == [0.0, 0.0]
            assert r["elapsed_steps"][i, 0, t + 1].item() == 0
    assert r["elapsed_steps"][:, 1:, -1].eq(T - 1).all()      # the others never reset


def test_goals_and_start_survive_partial_resets_in_rollout():
    T = 9
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=20, goal_tolerance=0.02, goals=GOALS)
    r = env.rollout(T, _homing, break_when_any_done=False)
    _check_goals_survive_early_ends(r, T)


def test_goals_survive_partial_resets_in_a_collector():
    T = 9
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=20, goal_tolerance=0.02, goals=GOALS)
    policy = TensorDictModule(_homing_actions, in_keys=["observation", ("task", "goal")], out_keys=["action"])
    collector = Collector(env, policy, frames_per_batch=6 * T, total_frames=6 * T,
                          auto_register_policy_transforms=False)
    try:
        r = next(iter(collector))
    finally:
        collector.shutdown()
    _check_goals_survive_early_ends(r, T)


def _homing_actions(observation, goal):
    action = (goal - observation).clamp(-0.1, 0.1)
    action[:, 1:] = 0.0
    return action


def test_partial_reset_with_only_the_mask_keeps_goals():
    env = PointNavigationEnv(num_tasks=2, num_trajectories=4, horizon=5, goals=GOALS, goal_tolerance=0.01)
    mask = torch.zeros(2, 4, 1, dtype=torch.bool)
    mask[:, ::2] = True
    goals = GOALS[:, None].expand(2, 4, 2)
    # what a collector passes: little more than the mask; the reset sub-envs' goals come from the env
    only_mask = env.reset(TensorDict({"_reset": mask}, batch_size=[2, 4]))
    assert torch.equal(only_mask["task", "goal"][:, ::2], goals[:, ::2])
    full = env.reset().set("_reset", mask)
    full["observation"] += 0.25
    out = env.reset(full)
    assert torch.equal(out["task", "goal"], goals)
    assert out["observation"][:, ::2].eq(0).all() and out["observation"][:, 1::2].eq(0.25).all()


def test_set_task_get_task_round_trip_and_next_reset():
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4)
    assert env.get_task()["goal"].tolist() == [[0.0, 0.0], [0.0, 0.0]]
    for tasks in (GOALS, GOALS.tolist(), {"goal": GOALS}, TensorDict(goal=GOALS, batch_size=[2])):
        env.set_task(torch.zeros(2, 2))
        env.set_task(tasks)
        got = env.get_task()
        assert got.batch_size == (2,) and torch.equal(got["goal"], GOALS)
    assert torch.equal(env.reset()["task", "goal"], GOALS[:, None].expand(2, 3, 2))
    got["goal"].zero_()                        # a copy: editing it does not move the env's goals
    assert torch.equal(env.goals, GOALS)
    env.set_task(env.sample_tasks())           # what sample_tasks returns is accepted as is


def test_set_task_errors():
    env = PointNavigationEnv(num_tasks=2)
    with pytest.raises(ValueError, match=r"shape \[num_tasks, 2\].*got shape \(2, 3\)"):
        env.set_task(torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"shape \[num_tasks, 2\].*got shape \(2,\)"):
        env.set_task(torch.zeros(2))
    with pytest.raises(ValueError, match=r"got 3 goals for an env of 2 tasks.*num_tasks=3"):
        env.set_task(torch.zeros(3, 2))
    with pytest.raises(ValueError, match=r"finite goal"):
        env.set_task([[0.0, float("nan")], [0.0, 0.0]])
    with pytest.raises(ValueError, match=r"finite goal"):
        env.set_task([[0.0, 0.0], [float("inf"), 0.0]])
    with pytest.raises(ValueError, match=r"without a 'goal' entry"):
        env.set_task({"position": torch.zeros(2, 2)})
    with pytest.raises(ValueError, match=r"2 tasks"):
        PointNavigationEnv(num_tasks=2, goals=[[0.1, 0.1]])


@pytest.mark.parametrize("kwargs, pattern", [
    ({"num_tasks": 0}, r"env\.num_tasks must be an integer >= 1"),
    ({"num_trajectories": 2.5}, r"env\.num_trajectories must be an integer >= 1"),
    ({"horizon": 0}, r"env\.horizon must be an integer >= 1"),
    ({"max_action": 0.0}, r"env\.max_action must be a finite number > 0"),
    ({"max_action": float("inf")}, r"env\.max_action must be a finite number > 0"),
    ({"goal_tolerance": -0.01}, r"env\.goal_tolerance must be None .* or a number > 0"),
])
def test_constructor_arguments_are_validated(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        PointNavigationEnv(**kwargs)


def test_sample_tasks_bounds_and_determinism():
    env = PointNavigationEnv(num_tasks=3, seed=5)
    tasks = env.sample_tasks(2000, generator=torch.Generator().manual_seed(0))
    g = tasks["goal"]
    assert tasks.batch_size == (2000,) and g.shape == (2000, 2) and g.dtype == torch.float32
    assert g.min() >= -0.5 and g.max() <= 0.5
    assert g.min() < -0.49 and g.max() > 0.49 and g.mean().abs() < 0.02      # spans U[-0.5, 0.5]
    again = env.sample_tasks(2000, generator=torch.Generator().manual_seed(0))["goal"]
    assert torch.equal(g, again)
    # without a generator: the env's own, seeded by `seed`
    a = env.sample_tasks()["goal"]
    b = PointNavigationEnv(num_tasks=3, seed=5).sample_tasks()["goal"]
    assert a.shape == (3, 2) and torch.equal(a, b) and not torch.equal(a, env.sample_tasks()["goal"])
    with pytest.raises(ValueError, match=r"num_tasks to be an integer >= 1"):
        env.sample_tasks(0)


def test_reset_is_deterministic_and_advance_reset_rng_draws_nothing():
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, seed=0)
    state = env.rng.get_state()
    env.advance_reset_rng()
    env.reset()
    assert torch.equal(env.rng.get_state(), state)


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value is:UserWarning")
def test_gymnasium_make_and_env_checker():
    g = gymnasium.make(POINT_ENV_ID, goal=(0.3, -0.2))
    obs, _ = g.reset(seed=0)
    assert obs.tolist() == [0.0, 0.0] and obs.dtype == np.float32
    assert g.unwrapped.get_task().tolist() == pytest.approx([0.3, -0.2])
    assert g.action_space.high.tolist() == pytest.approx([0.1, 0.1])
    obs, r, term, trunc, _ = g.step(np.array([0.5, -0.05], dtype=np.float32))
    assert obs.tolist() == pytest.approx([0.1, -0.05]) and r == pytest.approx(-math.hypot(0.2, 0.15), abs=1e-6)
    g.close()
    check_env(PointNavigationGymEnv(goal=(0.1, 0.4)), skip_render_check=True)


@pytest.mark.parametrize("tol", [None, 0.02])
def test_gymnasium_env_equals_the_batched_env(tol):
    torch.manual_seed(0)
    H, D, goal = 15, 6, (0.3, -0.2)
    env = PointNavigationEnv(num_tasks=1, num_trajectories=D, horizon=H, goal_tolerance=tol, goals=[goal])
    td = env.reset()
    actions, obs, rew, term, trunc = [], [], [], [], []
    for _ in range(H):
        # head for the goal with noise: clipped early on (both signs), small near the goal
        a = td["task", "goal"] - td["observation"] + 0.02 * torch.randn(1, D, 2)
        a[..., 0, :] = 0.3 * torch.randn(2)   # one trajectory acts at random, mostly outside the box
        out, td = _step(env, td, a)
        actions.append(a[0])
        obs.append(out["next", "observation"][0])
        rew.append(out["next", "reward"][0, :, 0])
        term.append(out["next", "terminated"][0, :, 0])
        trunc.append(out["next", "truncated"][0, :, 0])
    if tol is not None:
        assert torch.stack(term).any()
    for j in range(D):
        g = PointNavigationGymEnv(goal=goal, horizon=H, goal_tolerance=tol)
        g.reset(seed=0)
        for h in range(H):
            o, r, te, tr, _ = g.step(actions[h][j].numpy())
            np.testing.assert_allclose(o, obs[h][j].numpy(), rtol=0, atol=1e-7)
            assert r == pytest.approx(float(rew[h][j]), abs=1e-6)
            assert te == bool(term[h][j]) and tr == bool(trunc[h][j]) == (h == H - 1)


def test_gymnasium_task_verbs_and_errors():
    g = PointNavigationGymEnv(goal=(0.1, 0.1))
    g.set_task((0.4, -0.3))
    assert g.get_task().tolist() == pytest.approx([0.4, -0.3])
    with pytest.raises(ValueError, match=r"goal must be a finite position"):
        g.set_task((0.1, float("nan")))
    with pytest.raises(ValueError, match=r"goal must be a finite position"):
        g.set_task((0.1, 0.2, 0.3))
    g.reset()
    with pytest.raises(ValueError, match=r"action must be a velocity of shape \(2,\)"):
        g.step(np.zeros(3))
    with pytest.raises(ValueError, match=r"max_action must be a finite number > 0"):
        PointNavigationGymEnv(max_action=-1.0)
    with pytest.raises(ValueError, match=r"goal_tolerance must be None"):
        PointNavigationGymEnv(goal_tolerance=0.0)


def test_plot_trajectories_draws_each_task_in_its_colour():
    env = PointNavigationEnv(num_tasks=3, num_trajectories=2, horizon=5, goals=[[0.2, 0.0], [-0.3, 0.1], [0.0, 0.4]])
    r = env.rollout(5, break_when_any_done=False)
    paths = torch.cat([r["observation"], r["next", "observation"][..., -1:, :]], dim=-2)   # [N, n, H+1, 2]
    fig, ax = plt.subplots()
    try:
        env.plot_trajectories(ax, env.goals, paths, title="adapted policies")
        # 3 tasks × 2 paths, one star per goal, one start square
        assert len(ax.lines) == 3 * 2 + 3 + 1
        stars = [ln for ln in ax.lines if ln.get_marker() == "*"]
        assert [ln.get_xydata().tolist() for ln in stars] == [[g] for g in env.goals.tolist()]
        for i, star in enumerate(stars):
            task_lines = ax.lines[3 * i: 3 * i + 2]
            assert all(ln.get_color() == star.get_color() for ln in task_lines)
            assert len(task_lines[0].get_xdata()) == 6
        assert [ln.get_marker() for ln in ax.lines].count("s") == 1
        assert ax.get_title() == "adapted policies" and ax.get_aspect() == 1.0
        # nested lists work too
        ax.clear()
        env.plot_trajectories(ax, env.goals.tolist(), paths.tolist())
        assert len(ax.lines) == 10
    finally:
        plt.close(fig)
