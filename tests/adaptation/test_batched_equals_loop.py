"""Vectorised == looped: adapting all B tasks at once gives each task the θ̃ a per-task loop gives it.

The batched run records every batch it samples (and the stacked θ^k it sampled it from). Each task is then
adapted alone, B = 1, by the same solver and loss, replaying its own slice of the recorded batches. Same
samples, so the two must agree to float tolerance at every inner step: the task-stacked layers apply θ_i to
row i only, the loss sums per-task terms, and one backward pass puts task i's gradient in slice i.
"""

import functools

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, SampledSource, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy
from tests.helpers import RecordingSampler


class _Replay(SampledSource):
    """Task i's slices of recorded batches, handed out in order (the per-task loop's 'sampler')."""

    num_tasks = 1

    def __init__(self, recorder, i):
        self.recorder, self.i, self.k = recorder, i, 0
        self.thetas = []

    def sample(self, params):
        self.thetas.append(params.detach().clone())
        batch = self.recorder.batches[self.k][self.i:self.i + 1]
        self.k += 1
        return batch


def _algo(inner, seed=0):
    actor = make_policy(hidden=16, seed=seed)
    algo = MEMRL(actor, inner, lam=2.0, alpha=0.1, meta_batch_size=3)
    with torch.no_grad():                                 # a w away from the symmetric initialisation
        for p in algo.w.values(True, True):
            p.add_(0.3 * torch.randn_like(p))
    return algo, actor


def _close(a: TensorDict, b: TensorDict, **tol):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key], b[key], **tol)


SOLVERS = {
    "sgd": dict(steps=4, beta=0.05),
    "adam": dict(steps=4, beta=0.02, optimizer=functools.partial(torch.optim.Adam, betas=(0.9, 0.99))),
}


@pytest.mark.parametrize("backend", ["collector", "direct"])
@pytest.mark.parametrize("solver", sorted(SOLVERS))
def test_batched_adaptation_equals_per_task_loop(paper_goals, backend, solver):
    inner = ProximalAscent(**SOLVERS[solver])
    algo, actor = _algo(inner)
    env = GridNavigationEnv(num_tasks=3, num_trajectories=6, horizon=8, goals=paper_goals, start="uniform", seed=0)
    rec = RecordingSampler(TrajectorySampler(env, actor, backend=backend))
    batched = algo.adapt(rec)
    assert len(rec.batches) == inner.steps

    w = algo.w.data
    for i in range(3):
        replay = _Replay(rec, i)
        alone = algo.adapt(replay)                       # B = 1: the per-task loop's iteration i
        # the loop visits the same θ_i^k that the batched run sampled its batch k from ...
        for k, theta in enumerate(replay.thetas):
            _close(theta[0], rec.params[k][i], rtol=1e-5, atol=1e-6)
        # ... and ends at the same θ̃_i, after the same number of steps, with the same ‖∇F̃_i‖
        _close(alone.theta[0], batched.theta[i], rtol=1e-5, atol=1e-6)
        assert alone.steps[0] == batched.steps[i]
        torch.testing.assert_close(alone.grad_norm[0], batched.grad_norm[i], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(alone.history["return"][:, 0], batched.history["return"][:, i])
    # the tasks really did move apart (a test that all θ̃_i equal w would pass the checks above vacuously)
    first = next(iter(batched.theta.keys(True, True)))
    assert not torch.allclose(batched.theta[first][0], batched.theta[first][1])
    assert not torch.allclose(batched.theta[first][0], w[first])


def test_batched_policy_is_each_tasks_own_policy(paper_goals):
    """Row i of a batch sampled with stacked θ was drawn from π(·; θ_i): its stored logits are θ_i's."""
    algo, actor = _algo(ProximalAscent(steps=3, beta=0.05))
    env = GridNavigationEnv(num_tasks=3, num_trajectories=5, horizon=6, goals=paper_goals, start="uniform", seed=1)
    rec = RecordingSampler(TrajectorySampler(env, actor))
    algo.adapt(rec)
    for batch, theta in zip(rec.batches, rec.params):
        for i in range(3):
            row = batch[i].exclude("logits")
            with theta[i].to_module(actor, preserve_module_state=False):
                logits = actor.module[0](row)["logits"]          # task i's policy alone, unstacked params
            torch.testing.assert_close(logits, batch[i]["logits"], rtol=1e-5, atol=1e-6)


def test_per_task_stop_rule_matches_the_loop(paper_goals):
    """With ν > 0 tasks stop at different steps; the batched solve still equals the per-task loop."""
    K = 6
    probe, actor = _algo(ProximalAscent(steps=K, beta=0.05))
    env = GridNavigationEnv(num_tasks=3, num_trajectories=6, horizon=8, goals=paper_goals, start="uniform", seed=2)
    torch.manual_seed(1)
    norms = probe.adapt(TrajectorySampler(env, actor)).history["grad_norm"]        # [K, B]
    nu = float(norms[2].median())            # some tasks are at or below it by step 2, some are not

    algo, actor = _algo(ProximalAscent(steps=K, beta=0.05, nu=nu))
    env = GridNavigationEnv(num_tasks=3, num_trajectories=6, horizon=8, goals=paper_goals, start="uniform", seed=2)
    torch.manual_seed(1)
    rec = RecordingSampler(TrajectorySampler(env, actor))
    batched = algo.adapt(rec)
    assert len(set(batched.steps.tolist())) > 1, "the test needs tasks that stop at different steps"
    for i in range(3):
        alone = algo.adapt(_Replay(rec, i))
        assert alone.steps[0] == batched.steps[i]
        _close(alone.theta[0], batched.theta[i], rtol=1e-5, atol=1e-6)
