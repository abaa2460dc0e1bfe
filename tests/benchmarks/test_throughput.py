"""The throughput benchmark compares like with like: both reference loops run the project's algorithm."""

import pytest
import torch

from benchmarks.loops import PerTaskGymLoop, PureTorchMEMRL, as_tensordict, policy_params
from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import ACTIONS, GridNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy
from memrl_trl.objectives import Estimator
from tests.helpers import RecordingSampler, run_quick_benchmark

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow

HYPER = dict(beta=0.05, lam=2.0, alpha=0.1, gamma=0.99)


def _project(goals, D, H, K, backend="direct"):
    actor = make_policy(hidden=8, seed=0)
    algo = MEMRL(actor, ProximalAscent(steps=K, beta=HYPER["beta"]), lam=HYPER["lam"], alpha=HYPER["alpha"],
                 meta_batch_size=len(goals), estimator=Estimator(gamma=HYPER["gamma"]))
    env = GridNavigationEnv(len(goals), D, horizon=H, goals=goals)
    return actor, algo, TrajectorySampler(env, actor, backend=backend)


def test_pure_torch_loop_reaches_the_projects_w(paper_goals):
    """Same seed, same random draws: two meta-iterations of both end at the same w (float tolerance)."""
    D, H, K = 4, 5, 3
    torch.manual_seed(0)
    actor, algo, sampler = _project(paper_goals, D, H, K)
    loop = PureTorchMEMRL(policy_params(actor), paper_goals, D=D, H=H, K=K, **HYPER)
    torch.manual_seed(1)
    for _ in range(2):
        step = algo.step(sampler)
    torch.manual_seed(1)
    for _ in range(2):
        theta = loop.step()
    w_loop = as_tensordict(loop.w, actor)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(w_loop[key], p.data, rtol=1e-5, atol=1e-6)
    theta_loop = as_tensordict(theta, actor)
    for key in theta_loop.keys(True, True):
        torch.testing.assert_close(theta_loop[key], step.adaptation.theta[key], rtol=1e-5, atol=1e-6)
    assert not torch.allclose(theta_loop[key][0], theta_loop[key][1])      # the tasks did adapt apart


def test_per_task_gym_loop_is_the_projects_algorithm(paper_goals):
    """Fed the project's sampled batches, the per-task loop ends at the project's θ̃_i and w."""
    D, H, K = 4, 5, 3
    actor, algo, sampler = _project(paper_goals, D, H, K, backend="collector")
    loop = PerTaskGymLoop(make_policy(hidden=8, seed=0), paper_goals, D=D, H=H, K=K, **HYPER)
    rec = RecordingSampler(sampler)
    step = algo.step(rec)
    calls = {i: 0 for i in range(3)}

    def replay(i, theta):
        batch = rec.batches[calls[i]][i]
        calls[i] += 1
        return batch["observation"], batch["action"], batch["next", "reward"][..., 0]

    loop.rollout = replay
    thetas = loop.step()
    for i in range(3):
        for name, value in thetas[i].items():
            key = ("module", "0", "module", *name.split("."))
            torch.testing.assert_close(value, step.adaptation.theta[key][i], rtol=1e-5, atol=1e-6)
    for name, value in loop.w.items():
        torch.testing.assert_close(value, algo.w[("module", "0", "module", *name.split("."))].data,
                                   rtol=1e-5, atol=1e-6)
    loop.close()


def test_gym_loop_rollouts_follow_the_grid_dynamics(paper_goals):
    loop = PerTaskGymLoop(make_policy(hidden=8, seed=0), paper_goals, D=3, H=6, K=1, **HYPER)
    theta = {n: p.clone() for n, p in loop.w.items()}
    for i, goal in enumerate(paper_goals):
        obs, act, rew = loop.rollout(i, theta)
        assert obs.shape == (3, 6, 2) and act.shape == (3, 6) and rew.shape == (3, 6)
        nxt = (obs + ACTIONS[act]).clamp(-5, 5)
        torch.testing.assert_close(obs[:, 1:], nxt[:, :-1])
        torch.testing.assert_close(rew, torch.exp(-(nxt - goal).abs().sum(-1)))
    loop.close()


def test_quick_throughput_benchmark_writes_json_png_and_markdown(tmp_path):
    stdout, report = run_quick_benchmark("throughput", tmp_path)
    assert "| size | B | D | implementation |" in stdout
    assert {"machine", "setting", "command", "commit", "sizes", "curve", "targets"} <= set(report) and report["quick"]
    impls = {"torchrl/collector", "torchrl/direct", "torchrl/collector+torch-categorical", "pure-torch",
             "gym-per-task"}
    for label in ("(a)", "(b)"):
        results = report["sizes"][label]["results"]
        assert set(results) == impls
        for r in results.values():
            assert r["ms"] > 0 and r["transitions_per_s"] > 0 and r["repeats"] >= 1
    floor = report["sizes"]["(b)"]["floor"]
    assert floor["ms"] > 0 and floor["transitions_per_s"] > 0
    assert set(report["curve"]) == {"1", "4"}
    assert len(report["targets"]) == 10 and all(isinstance(t["met"], bool) for t in report["targets"])
    assert (tmp_path / "throughput.png").read_bytes()[:4] == b"\x89PNG"
    md = (tmp_path / "throughput.md").read_text()
    assert "Targets of issue 4" in md and "matmul floor" in md
