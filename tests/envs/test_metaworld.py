"""Meta-World ML1 as a task family: each sub-env runs the benchmark task its task id names, rewards and success
flags are Meta-World's (checked against a hand computation from the simulator's state), rollouts are
reproducible, the split is ML1's, a missing package says how to install it, and a tiny run reports success rates.
The success-rate computation of the sampled evaluator is checked on a hand-built batch (no Meta-World needed)."""

import importlib.util
import math
import pickle

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from memrl_trl.envs.metaworld import MetaWorldTaskSampler, import_metaworld
from memrl_trl.evaluators import episode_successes
from tests.helpers import compose_cfg

needs_metaworld = pytest.mark.skipif(importlib.util.find_spec("metaworld") is None,
                                     reason='Meta-World is optional: pip install "memrl-trl[metaworld]"')


def _env(task_ids, D=2, H=10, seed=0, **kwargs):
    from memrl_trl.envs.metaworld import MetaWorldML1Env

    return MetaWorldML1Env(num_tasks=len(task_ids), num_trajectories=D, horizon=H, seed=seed,
                           tasks={"task_id": [float(t) for t in task_ids]}, **kwargs)


def _rand_vec(task) -> np.ndarray:
    return pickle.loads(task.data)["rand_vec"]


# ---- the success rate of the sampled evaluator (any family) ---------------------------------------------------
def test_episode_success_counts_only_steps_up_to_the_first_done():
    # [T=1, D=4, H=4]: success at step 1 | never | only after the first done (step 1) | at the done step itself
    success = torch.tensor([[[0., 1., 0., 0.], [0., 0., 0., 0.], [0., 0., 1., 1.], [0., 0., 1., 0.]]])
    done = torch.tensor([[[False, False, False, True], [False, False, False, True],
                          [False, True, False, True], [False, False, True, False]]])
    batch = TensorDict({"next": {"success": success.unsqueeze(-1), "done": done.unsqueeze(-1),
                                 "reward": torch.zeros(1, 4, 4, 1)}}, batch_size=[1, 4, 4])
    assert episode_successes(batch).tolist() == [[1.0, 0.0, 0.0, 1.0]]
    # the rate over the 4 episodes is 1/2; a batch without the key has none
    assert episode_successes(batch).mean().item() == 0.5
    assert episode_successes(batch.exclude(("next", "success"))) is None


# ---- the task sampler (ids only, no Meta-World needed) ----------------------------------------------------------
def test_sampler_trains_on_ids_0_to_49_and_evaluates_on_the_first_test_ids():
    s = MetaWorldTaskSampler(num_eval_tasks=10)
    assert s.train_tasks["task_id"].squeeze(-1).tolist() == list(range(50))
    assert s.eval_tasks()["task_id"].squeeze(-1).tolist() == list(range(50, 60))
    assert MetaWorldTaskSampler().eval_tasks()["task_id"].squeeze(-1).tolist() == list(range(50, 100))
    assert MetaWorldTaskSampler(num_eval_tasks=3, eval_split="train").eval_tasks()["task_id"].squeeze(-1).tolist() \
        == [0, 1, 2]
    draw = s.sample(20, torch.Generator().manual_seed(0))["task_id"].squeeze(-1)
    assert len(draw.unique()) == 20 and bool((draw < 50).all())      # distinct training tasks, never a test task
    with pytest.raises(ValueError, match=r"tasks\.num_eval_tasks must be an integer in \[1, 50\]"):
        MetaWorldTaskSampler(num_eval_tasks=51)
    with pytest.raises(ValueError, match=r"tasks\.eval_split must be 'test'"):
        MetaWorldTaskSampler(eval_split="val")


def test_a_missing_package_names_the_install_command(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "metaworld", None)             # `import metaworld` now raises ImportError
    with pytest.raises(ImportError, match=r'pip install "memrl-trl\[metaworld\]"'):
        import_metaworld()
    from memrl_trl.envs.metaworld import MetaWorldML1Env

    with pytest.raises(ImportError, match=r"env=metaworld_ml1 needs the optional Meta-World package"):
        MetaWorldML1Env(benchmark_seed=12345)                      # a benchmark not built (cached) before


def test_a_mujoco_meta_world_cannot_run_on_names_the_pin(monkeypatch):
    import mujoco

    monkeypatch.setattr(mujoco, "__version__", "4.0.0")
    with pytest.raises(ImportError, match=r"fails to build its envs on mujoco 4\.0\.0.*pip install mujoco==3\.3\.0"):
        import_metaworld()


# ---- the env -----------------------------------------------------------------------------------------------------
@pytest.mark.slow
@needs_metaworld
def test_each_sub_env_runs_the_benchmark_task_of_its_row():
    from memrl_trl.envs.metaworld import ml1_benchmark

    bench = ml1_benchmark("reach-v3", 0)
    env = _env([49, 57], D=2)
    td = env.reset()
    assert td["task", "task_id"].squeeze(-1).tolist() == [[49, 49], [57, 57]]
    expected = [bench.train_tasks[49], bench.test_tasks[7]]
    for i, sim in enumerate(env._sims):
        vec = _rand_vec(expected[i // 2])
        np.testing.assert_array_equal(sim._last_rand_vec, vec)
        np.testing.assert_array_equal(sim._target_pos, vec[-3:])     # reach's goal: the task vector's last 3
    # the goal is hidden from the policy (ML1), and a new task takes effect at the next reset
    assert bool((td["observation"][..., 36:] == 0).all())
    env.set_task(TensorDict(task_id=torch.tensor([[0.0], [99.0]]), batch_size=[2]))
    env.reset()
    np.testing.assert_array_equal(env._sims[1]._target_pos, _rand_vec(bench.train_tasks[0])[-3:])
    np.testing.assert_array_equal(env._sims[3]._target_pos, _rand_vec(bench.test_tasks[49])[-3:])


@needs_metaworld
def test_rewards_and_success_are_metaworlds_reach_terms_of_the_state():
    """A scripted reach towards the (hidden) goal succeeds; every step's reward is 10·tolerance(d) of the
    fingers' distance d to the goal, by hand (long-tail sigmoid, value 0.1 at the margin), and success is d ≤ 5 cm."""
    from memrl_trl.envs.metaworld import ml1_benchmark

    env = _env([0, 60], D=1, H=60)
    goals = [_rand_vec(t)[-3:] for t in (ml1_benchmark("reach-v3", 0).train_tasks[0],
                                         ml1_benchmark("reach-v3", 0).test_tasks[10])]
    td = env.reset()
    successes, distances = [], []
    for _ in range(60):
        hand = td["observation"][..., :3].double().numpy()                            # [2, 1, 3]
        action = np.concatenate([np.clip(20.0 * (np.stack(goals)[:, None] - hand), -1.0, 1.0),
                                 np.zeros((2, 1, 1))], axis=-1)                  # gripper: no effort
        td["action"] = torch.as_tensor(action, dtype=torch.float32)
        td = env.step(td)
        for b, sim in enumerate(env._sims):
            tcp = (sim.data.site("rightEndEffector").xpos + sim.data.site("leftEndEffector").xpos) / 2
            d = float(np.linalg.norm(tcp - goals[b]))
            margin = float(np.linalg.norm(np.array([0.0, 0.6, 0.2]) - goals[b]))      # from the hand's start
            x = max(d - 0.05, 0.0) / margin
            assert td["next", "reward"][b, 0, 0].item() == pytest.approx(10.0 / ((3.0 * x) ** 2 + 1.0), rel=1e-5)
            assert td["next", "success"][b, 0, 0].item() == float(d <= 0.05)
            # Meta-World's own recomputation for the same state and action agrees
            reward, info = sim.evaluate_state(sim._last_stable_obs, td["action"][b, 0].double().numpy())
            assert td["next", "reward"][b, 0, 0].item() == pytest.approx(reward, rel=1e-6)
            distances.append(d)
        successes.append(td["next", "success"].reshape(2))
        td = td["next"]
    successes = torch.stack(successes)                                                   # [H, 2]
    assert set(successes.unique().tolist()) <= {0.0, 1.0}
    assert bool(successes[-1].all()) and not bool(successes[0].any())   # starts > 5 cm away, ends within it


@needs_metaworld
def test_identical_seeds_give_identical_rollouts_whatever_the_history():
    a, b = _env([2, 70], D=1), _env([2, 70], D=1)
    torch.manual_seed(0)
    ra = a.rollout(10, break_when_any_done=False)
    torch.manual_seed(0)
    rb = b.rollout(10, break_when_any_done=False)
    assert (ra == rb).all()
    assert set(ra["next", "success"].unique().tolist()) <= {0.0, 1.0}
    # a reset after an episode starts where a fresh env starts (Meta-World's resets depend on the task only)
    torch.manual_seed(0)
    again = a.rollout(10, break_when_any_done=False)
    assert (again == ra).all()
    assert not torch.equal(ra["observation"][0, 0, 0], ra["observation"][1, 0, 0])     # two tasks, two starts


@needs_metaworld
def test_skipping_the_collectors_repeated_reset_changes_no_batch(monkeypatch):
    """The Collector resets each sub-env after its last step and again at the next batch; the env keeps the first
    reset's state instead (one simulator reset per sub-env and batch), and the batches equal those of resetting
    twice, across a task change too."""
    from memrl_trl.adaptation.sampling import TrajectorySampler
    from memrl_trl.envs.metaworld import _SkipRepeatedReset, ml1_benchmark
    from memrl_trl.modules.gaussian import make_gaussian_policy

    def batches(env):
        policy = make_gaussian_policy(obs_dim=39, action_dim=4, hidden=8, seed=0)
        sampler = TrajectorySampler(env, policy)
        torch.manual_seed(0)
        out = [sampler.sample(), sampler.sample()]
        sampler.set_tasks(TensorDict(task_id=torch.tensor([[5.0], [1.0]]), batch_size=[2]))
        return out + [sampler.sample()]

    calls = {"n": 0}
    reach = ml1_benchmark("reach-v3", 0).train_classes["reach-v3"]
    real_reset = reach.reset

    def counted(self, *args, **kwargs):
        calls["n"] += 1
        return real_reset(self, *args, **kwargs)

    monkeypatch.setattr(reach, "reset", counted)
    skipped = batches(_env([0, 1], D=1, H=5))
    # 2 sub-envs: the Collector's first reset, one per batch, and sub-env 0's task change (task 1 stays)
    assert calls["n"] == 2 * (1 + 3) + 1
    monkeypatch.setattr(_SkipRepeatedReset, "reset", lambda self, *, seed=None, options=None:
                        self.env.reset(seed=seed, options=options))
    calls["n"] = 0
    twice = batches(_env([0, 1], D=1, H=5))
    assert calls["n"] == 2 * (1 + 2 * 3)
    for a, b in zip(skipped, twice):
        assert (a == b).all()
    assert not torch.equal(skipped[1]["observation"][0, 0, 0], skipped[2]["observation"][0, 0, 0])  # task 0 -> 5


@needs_metaworld
@pytest.mark.parametrize("kwargs, match", [
    ({"horizon": 501}, r"env\.horizon must be <= 500"),
    ({"env_name": "reach-v9"}, r"env\.env_name='reach-v9' is not a Meta-World v3 env"),
    ({"tasks": {"task_id": [100.0]}}, r"set_task\.task_id \[\[100\.0\]\] lie outside the allowed range \[0, 99\]"),
    ({"tasks": {"task_id": [2.5]}}, r"tasks\.task_id must be integers \(0-49: the benchmark's train tasks"),
])
def test_invalid_settings_say_what_to_change(kwargs, match):
    from memrl_trl.envs.metaworld import MetaWorldML1Env

    with pytest.raises(ValueError, match=match):
        MetaWorldML1Env(num_tasks=1, num_trajectories=1, **kwargs)


@pytest.mark.slow
@needs_metaworld
def test_a_tiny_run_reports_success_rates(tmp_path):
    from memrl_trl.trainer import train

    cfg = compose_cfg(["env=metaworld_ml1", "tasks=metaworld_ml1", "policy=gaussian_mlp", "evaluator=sampled",
                       "sampler_backend=collector", "algo.meta_batch_size=2", "env.num_trajectories=2",
                       "env.horizon=10", "tasks.num_eval_tasks=2", "iterations=1", "eval_interval=1",
                       "evaluator.repeats=1", "inner.steps=1", "policy.hidden=8", "progress=false"])
    summary = train(cfg, tmp_path)
    assert [t["task_id"] for t in summary["tasks"]] == [[50], [51]]          # ML1's first two test tasks
    for key in ("sampled_meta_success_mean", "sampled_adapted_success_mean"):
        assert 0.0 <= summary[key] <= 1.0
        assert key in summary["initial"]
    for task in summary["tasks"]:
        # a rate over 2 episodes: 0, 1/2 or 1
        assert task["sampled_adapted_success"] in (0.0, 0.5, 1.0)
        assert math.isfinite(task["sampled_adapted_return"])
    assert (tmp_path / "metrics" / "scalars" / "eval" / "sampled_adapted_success.csv").exists()
