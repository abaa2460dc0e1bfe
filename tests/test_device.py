"""`device=` and `sampler_backend=` end to end. The CUDA tests skip on machines without a GPU."""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl import trainer
from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy, stack_params
from tests.helpers import TINY, compose_cfg

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_the_run_device_reaches_env_and_policy():
    parts = trainer.build(compose_cfg([*TINY, "device=cpu"]))
    assert parts.train_env.device == parts.eval_env.device == torch.device("cpu")
    assert {p.device for p in parts.policy.parameters()} == {torch.device("cpu")}
    parts.close()


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message shown when there is no GPU")
def test_cuda_without_a_gpu_says_how_to_fix_it():
    with pytest.raises(ValueError, match="no CUDA device.*device=cpu"):
        trainer.build(compose_cfg([*TINY, "device=cuda"]))


@pytest.mark.slow
def test_the_run_does_not_depend_on_the_sampler_backend(tmp_path):
    """The direct backend draws the Collector's batches, so a whole run (training and evaluation) is the same."""
    summaries = [trainer.train(compose_cfg([*TINY, f"sampler_backend={b}", "env.start=uniform"]), tmp_path / b)
                 for b in ("collector", "direct")]
    for key in ("normalized_adapted_return_mean", "normalized_meta_return_mean"):
        assert summaries[0][key] == summaries[1][key]
    assert [t["adapted_return"] for t in summaries[0]["tasks"]] == [t["adapted_return"] for t in summaries[1]["tasks"]]


@cuda
@pytest.mark.parametrize("backend", ["collector", "direct"])
def test_train_runs_on_cuda(tmp_path, backend):
    summary = trainer.train(compose_cfg([*TINY, "device=cuda", f"sampler_backend={backend}"]), tmp_path)
    assert summary["iterations"] == 3
    assert all(0 < t["adapted_return"] <= t["optimal_return"] for t in summary["tasks"])


@cuda
def test_a_meta_iteration_stays_on_the_gpu(paper_goals):
    actor = make_policy(hidden=16, seed=0, device="cuda")
    env = GridNavigationEnv(3, 5, horizon=6, goals=paper_goals, device="cuda")
    algo = MEMRL(actor, ProximalAscent(steps=2, beta=0.05), meta_batch_size=3)
    for backend in ("collector", "direct"):
        sampler = TrajectorySampler(env, actor, backend=backend)
        batch = sampler.sample(stack_params(TensorDict.from_module(actor), 3))
        assert {v.device.type for v in batch.values(True, True)} == {"cuda"}
        step = algo.step(sampler)
        assert {v.device.type for v in step.adaptation.theta.values(True, True)} == {"cuda"}
        assert step.adaptation.steps.device.type == "cuda"
        sampler.close()


@cuda
@pytest.mark.parametrize("start", [(0, 0), "uniform"])
def test_direct_backend_equals_the_collector_on_cuda(paper_goals, start):
    out = []
    for backend in ("collector", "direct"):
        torch.manual_seed(0)
        env = GridNavigationEnv(3, 4, horizon=5, goals=paper_goals, start=start, seed=0, device="cuda")
        actor = make_policy(hidden=8, seed=0, device="cuda")
        out.append(TrajectorySampler(env, actor, backend=backend).sample())
    for key in out[0].keys(True, True):
        assert torch.equal(out[0][key], out[1][key]), key
