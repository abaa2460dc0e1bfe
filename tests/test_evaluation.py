"""The evaluators: R adaptation draws that leave the run's random stream alone, sampled returns and their CIs by
hand, episode returns that stop at the first done, and the exact evaluator's curve against k."""

import math

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv, PointNavigationEnv
from memrl_trl.envs.family import FIGURE_TASKS
from memrl_trl.evaluators import ExactEvaluator, SampledEvaluator, _positions, episode_returns
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_gaussian_policy, make_policy
from memrl_trl.stats import mean_ci95, t975

GOALS = TensorDict(goal=torch.tensor([[0.2, 0.1], [-0.3, 0.0]]), batch_size=[2])


def _point(D=5, H=6, tol=None, seed=1):
    env = PointNavigationEnv(num_tasks=2, num_trajectories=D, horizon=H, goal_tolerance=tol, seed=seed)
    actor = make_gaussian_policy(hidden=8, seed=0, init_std=0.5)
    algo = MEMRL(actor, ProximalAscent(steps=2, beta=0.05), lam=1.0, alpha=0.1, meta_batch_size=2)
    return env, actor, algo, TrajectorySampler(env, actor, backend="direct")


def test_episode_returns_stop_at_the_first_done():
    reward = torch.tensor([[[1.0, 2.0, 4.0, 8.0]]])                       # [T=1, D=1, H=4]
    done = torch.tensor([[[False, True, False, True]]])
    batch = TensorDict({"next": {"reward": reward.unsqueeze(-1), "done": done.unsqueeze(-1)}}, batch_size=[1, 1, 4])
    assert episode_returns(batch, 0.5, discounted=False).item() == 3.0   # 1 + 2; the restarted episode is ignored
    assert episode_returns(batch, 0.5).item() == 1.0 + 0.5 * 2.0


def test_extra_draws_do_not_touch_the_runs_stream():
    states = []
    for repeats in (1, 3):
        env, actor, algo, sampler = _point()
        torch.manual_seed(0)
        ev = SampledEvaluator(env, actor, gamma=0.9, repeats=repeats, episodes=5)
        entry = ev(algo, sampler, GOALS, iteration=4)
        states.append((torch.get_rng_state(), entry))
    assert torch.equal(states[0][0], states[1][0])
    one, three = states[0][1], states[1][1]
    assert three["repeats"] == 3 and len(three["draws"]["sampled_adapted_return"]) == 3
    assert three["draws"]["sampled_adapted_return"][0] == one["draws"]["sampled_adapted_return"][0]


def test_sampled_returns_and_cis_by_hand():
    env, actor, algo, sampler = _point(D=4)
    torch.manual_seed(0)
    ev = SampledEvaluator(env, actor, gamma=0.9, repeats=3, episodes=8)         # 2 batches of D=4 per point
    entry = ev(algo, sampler, GOALS, iteration=0)
    assert entry["episodes"] == 8 and entry["curve"]["k"] == [0, 1, 2]
    draws = torch.tensor(entry["draws"]["sampled_adapted_return"])                 # [R, N]: per-draw means
    torch.testing.assert_close(torch.tensor(entry["sampled_adapted_return"]), draws.mean(0))
    # per task: Student-t over the 3 draw means; over tasks: over the draws' task means
    m, lo, hi = mean_ci95(draws[:, 1].tolist())
    assert entry["sampled_adapted_return_ci95"][1] == pytest.approx([lo, hi])
    _, lo, hi = mean_ci95(draws.mean(1).tolist())
    assert entry["mean"]["sampled_adapted_return_ci95"] == pytest.approx([lo, hi])
    half = t975(2) * draws.mean(1).std().item() / math.sqrt(3)
    assert hi - lo == pytest.approx(2 * half, rel=1e-5)
    last = entry["curve"]["sampled_undiscounted_return"][-1]
    assert last == pytest.approx(entry["sampled_undiscounted_adapted_return"])
    assert all(u < d for u, d in zip(entry["sampled_undiscounted_adapted_return"], entry["sampled_adapted_return"]))


def test_one_draw_gives_a_ci_over_the_episodes():
    env, actor, algo, sampler = _point(D=6)
    ev = SampledEvaluator(env, actor, gamma=1.0, repeats=1, curve=False)
    entry = ev(algo, sampler, GOALS)
    assert entry["curve"]["k"] == [0, 2]                                       # curve=False: only w and θ̃
    lo, hi = entry["sampled_meta_return_ci95"][0]
    assert lo < entry["sampled_meta_return"][0] < hi


def test_kept_trajectories_hold_their_last_state_after_a_done():
    obs = torch.zeros(1, 1, 4, 2)
    nxt = torch.tensor([[1.0, 0], [2, 0], [0, 0], [1, 0]]).view(1, 1, 4, 2)     # the episode ends at step 1
    done = torch.tensor([False, True, False, False]).view(1, 1, 4, 1)
    batch = TensorDict({"observation": obs, "next": {"observation": nxt, "done": done}}, batch_size=[1, 1, 4])
    assert _positions(batch, 1) == [[[[0, 0], [1, 0], [2, 0], [2, 0], [2, 0]]]]


def test_trajectories_are_kept_for_the_figures_tasks_only():
    """With N above FIGURE_TASKS, the entry (and so every checkpoint and eval_history.json) holds the paths of the
    first FIGURE_TASKS tasks only, the ones the figure draws: the first task's paths as with N = 2."""
    N, D, H = FIGURE_TASKS + 3, 4, 5
    env = PointNavigationEnv(num_tasks=N, num_trajectories=D, horizon=H, seed=1)
    actor = make_gaussian_policy(hidden=8, seed=0, init_std=0.5)
    algo = MEMRL(actor, ProximalAscent(steps=1, beta=0.05), lam=1.0, alpha=0.1, meta_batch_size=2)
    tasks = env.sample_tasks(N, torch.Generator().manual_seed(0))
    entry = SampledEvaluator(env, actor, gamma=0.9, repeats=1, curve=False)(
        algo, TrajectorySampler(env, actor, backend="direct"), tasks)
    paths = torch.tensor(entry["trajectories"])
    assert len(entry["goal"]) == N
    assert paths.shape == (FIGURE_TASKS, env.figure_trajectories, H + 1, 2)


def test_exact_evaluator_curve_is_the_dp_return_of_each_iterate():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=4, horizon=6, seed=0)
    actor = make_policy(hidden=8, seed=0)
    algo = MEMRL(actor, ProximalAscent(steps=3, beta=0.3), meta_batch_size=2)
    ev = ExactEvaluator(env, actor, gamma=0.9, repeats=2)
    tasks = TensorDict(goal=torch.tensor([[2.0, 2.0], [-1.0, 3.0]]), batch_size=[2])
    sampler = TrajectorySampler(env, actor)
    entry = ev(algo, sampler, tasks)
    curve = torch.tensor(entry["curve"]["normalized_return"])                  # [k, N]
    torch.testing.assert_close(curve[0], torch.tensor(entry["normalized_meta_return"]))
    torch.testing.assert_close(curve[-1], torch.tensor(entry["normalized_adapted_return"]))
    assert entry["goal"] == [[2, 2], [-1, 3]] and len(entry["paths"]) == 2
    with pytest.raises(ValueError, match="evaluator=exact needs a tabular task family.*evaluator=sampled"):
        ExactEvaluator(PointNavigationEnv(num_tasks=2), make_gaussian_policy(), gamma=0.9)
    with pytest.raises(ValueError, match=r"evaluator\.repeats"):
        SampledEvaluator(env, actor, gamma=0.9, repeats=0)
