"""The objective-source protocol: an algorithm runs unchanged on any source, and adaptations report their
iterates through ``on_iterate``.

The source here is new to the library: an exact quadratic J_i(θ) = -½‖θ - c_i‖² over every parameter leaf. It
is neither a sampler nor an :class:`~memrl_trl.exact.ExactOracle`, and it refuses to sample. Every algorithm's
update on it is worked out by hand below. An algorithm that asked which source it has, or an evaluator that
patched the source's methods to see the iterates, would fail here.
"""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ObjectiveSource, ProximalAscent, SampledSource, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.evaluators import adaptation_iterates
from memrl_trl.exact import ExactOracle, TabularGrid
from memrl_trl.meta import FOMAML, MAML, MEMRL, MultiTask, Reptile
from memrl_trl.modules import make_policy

B, K, BETA, LAM, ALPHA = 3, 3, 0.2, 2.0, 0.1


class QuadraticSource:
    """J_i(θ) = -½ Σ_leaves ‖θ_i - c_i‖², exact: ``estimate`` hands J to ``objective.exact``."""

    def __init__(self, centres: TensorDict):
        self.c = centres                                 # [B], shaped like w

    @property
    def num_tasks(self):
        return self.c.batch_size[0]

    def set_tasks(self, tasks):
        pass

    def sample(self, params=None):
        raise AssertionError("an exact source is never sampled by the algorithms")

    def estimate(self, objective, params, **kwargs):
        J = -0.5 * sum((params[k] - self.c[k]).pow(2).flatten(1).sum(-1) for k in self.c.keys(True, True))
        return objective.exact(J, params=params, **kwargs)

    def close(self):
        pass


def _setup():
    actor = make_policy(hidden=4, seed=0)
    w = TensorDict.from_module(actor).data.clone()
    g = torch.Generator().manual_seed(1)
    centres = w.expand(B).apply(lambda p: p + torch.randn(p.shape, generator=g))
    return actor, w, QuadraticSource(centres)


def _by_hand(w, c, steps, lam):
    """θ^0 = w, θ^{k+1} = θ^k + β(∇J_i(θ^k) - λ(θ^k - w)) with ∇J_i(θ) = c_i - θ, per leaf (float64)."""
    w, c = w.double().expand(B), c.double()
    thetas = [w]
    for _ in range(steps):
        t = thetas[-1]
        thetas.append(t + ((c - t) - (t - w) * lam) * BETA)
    return thetas


def _assert_td_close(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a[key].double(), b[key].double(), rtol=1e-5, atol=1e-6)


def test_the_library_sources_and_this_one_follow_the_protocol():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=2, horizon=3, seed=0)
    actor = make_policy(hidden=4, seed=0)
    sampler = TrajectorySampler(env, actor)
    oracle = ExactOracle(TabularGrid.from_env(env, 0.99), actor, sampler)
    for source in (sampler, oracle, _setup()[2]):
        assert isinstance(source, ObjectiveSource)
    assert isinstance(sampler, SampledSource) and not isinstance(oracle, SampledSource)
    oracle.close()


def test_memrl_on_a_new_source_is_algorithm_1_by_hand():
    actor, w, source = _setup()
    algo = MEMRL(actor, ProximalAscent(steps=K, beta=BETA), lam=LAM, alpha=ALPHA, meta_batch_size=B)
    step = algo.step(source)
    theta_tilde = _by_hand(w, source.c, K, LAM)[-1]
    _assert_td_close(step.adaptation.theta, theta_tilde)
    # step 8: w ← (1 - αλ) w + (αλ/B) Σ_i θ̃_i
    _assert_td_close(algo.w.data, w.double() * (1 - ALPHA * LAM) + theta_tilde.mean(0) * (ALPHA * LAM))
    assert step.metrics["train/inner_steps"] == K


@pytest.mark.parametrize("name", ["fomaml", "maml", "multitask", "reptile"])
def test_the_baselines_on_a_new_source_take_their_updates_by_hand(name):
    actor, w, source = _setup()
    inner = ProximalAscent(steps=K, beta=BETA)
    c, w64 = source.c.double(), w.double()
    theta_K = _by_hand(w, source.c, K, 0.0)[-1]          # plain PG steps: θ ← θ + β(c - θ)
    if name == "fomaml":
        algo = FOMAML(actor, inner, alpha=ALPHA, meta_batch_size=B)
        want = w64 + (c - theta_K).mean(0) * ALPHA                       # α mean_i ∇J_i(θ̃_i)
    elif name == "maml":
        algo = MAML(actor, inner, alpha=ALPHA, meta_batch_size=B)
        # θ^K(w) = (1-β)^K w + (1 - (1-β)^K) c, so ∇_w J_i(θ^K_i(w)) = (1-β)^K (c_i - θ^K_i)
        want = w64 + (c - theta_K).mean(0) * (ALPHA * (1 - BETA) ** K)
    elif name == "multitask":
        algo = MultiTask(actor, inner, alpha=ALPHA, meta_batch_size=B)
        want = w64 + (c - w64.expand(B)).mean(0) * ALPHA                  # α mean_i ∇J_i(w)
    else:
        algo = Reptile(actor, inner, epsilon=0.5, meta_batch_size=B)
        want = w64 + (theta_K.mean(0) - w64) * 0.5                        # ε (mean θ̃ - w)
    algo.step(source)
    _assert_td_close(algo.w.data, want)


def test_on_iterate_reports_every_iterate_in_order_and_the_evaluators_curve_uses_it():
    actor, w, source = _setup()
    algo = MEMRL(actor, ProximalAscent(steps=K, beta=BETA), lam=LAM, alpha=ALPHA, meta_batch_size=B)
    seen = []
    result = algo.adapt(source, on_iterate=seen.append)
    want = _by_hand(w, source.c, K, LAM)
    assert len(seen) == K                                 # θ^0 .. θ^{K-1}: where the objective was evaluated
    for got, theta in zip(seen, want):
        _assert_td_close(got, theta)
    _assert_td_close(result.theta, want[-1])
    points, _ = adaptation_iterates(algo, source, steps=K)
    assert len(points) == K + 1
    for got, theta in zip(points, want):
        _assert_td_close(got, theta)
    # the baselines' plain-PG adaptation reports its iterates the same way
    fomaml, plain = FOMAML(actor, ProximalAscent(steps=K, beta=BETA), meta_batch_size=B), []
    fomaml.adapt(source, on_iterate=plain.append)
    for got, theta in zip(plain, _by_hand(w, source.c, K, 0.0)):
        _assert_td_close(got, theta)


def test_a_solve_that_stops_early_reports_only_the_points_it_evaluated():
    actor, w, source = _setup()
    # ‖∇F_i(θ^0)‖ = ‖c_i - w‖ is a few units; ν above it stops every task at θ^0
    algo = MEMRL(actor, ProximalAscent(steps=K, beta=BETA, nu=1e6), lam=LAM, alpha=ALPHA, meta_batch_size=B)
    points, result = adaptation_iterates(algo, source, steps=K)
    assert result.steps.tolist() == [0] * B and len(points) == 2
    _assert_td_close(points[0], w.expand(B))
    _assert_td_close(points[1], w.expand(B))


def test_recording_the_iterates_changes_nothing_in_a_sampled_adaptation():
    results = []
    for record in (False, True):
        torch.manual_seed(0)
        env = GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4, seed=0)
        actor = make_policy(hidden=4, seed=0)
        sampler = TrajectorySampler(env, actor, backend="direct")
        sampler.set_tasks(torch.tensor([[2.0, 1.0], [-1.0, 2.0]]))
        algo = MEMRL(actor, ProximalAscent(steps=K, beta=0.05), meta_batch_size=2)
        result = algo.adapt(sampler, on_iterate=[].append if record else None)
        results.append((result.theta, torch.random.get_rng_state()))
    (a, rng_a), (b, rng_b) = results
    assert all(torch.equal(a[k], b[k]) for k in a.keys(True, True)) and torch.equal(rng_a, rng_b)
