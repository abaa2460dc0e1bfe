import itertools

import pytest
import torch

from memrl_trl.adaptation import ProximalAscent, SampledSource, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import MoreauProximalLoss


def _algo(**kw):
    actor = make_policy(hidden=8, seed=0)
    return MEMRL(actor, ProximalAscent(steps=kw.pop("K", 3), beta=0.05), **kw), actor


def _perturbed(w, B, scale=0.5):
    theta = stack_params(w, B)
    return theta.apply(lambda p: p + scale * torch.randn_like(p))


@pytest.mark.parametrize("meta_optimizer", [None, torch.optim.SGD])
def test_meta_step_is_the_papers_formula(meta_optimizer):
    """Step 8: w ← (1 - αλ) w + (αλ/B) Σ_i θ̃_i (SGD with lr α on -mean λ(θ̃ - w) is the same update)."""
    lam, alpha, B = 2.0, 0.1, 3
    algo, _ = _algo(lam=lam, alpha=alpha, meta_optimizer=meta_optimizer)
    w0 = algo.w.data.clone()
    theta = _perturbed(w0, B)
    algo.meta_update(theta)
    for key, p in algo.w.items(True, True):
        expected = (1 - alpha * lam) * w0[key] + alpha * lam * theta[key].mean(0)
        torch.testing.assert_close(p.data, expected)


def test_w_is_the_policys_own_parameters():
    algo, actor = _algo()
    algo.meta_update(_perturbed(algo.w.data, 2))
    for p, q in zip(algo.w.values(True, True), actor.parameters()):
        assert p.data_ptr() == q.data_ptr()


class _Spy(SampledSource):
    """A sampler that records, for every batch it hands out, the parameters, the global RNG state before the draw,
    and the batch itself."""

    def __init__(self, sampler):
        self.sampler, self.params, self.rng_states, self.batches = sampler, [], [], []

    @property
    def num_tasks(self):
        return self.sampler.num_tasks

    def sample(self, params=None):
        self.params.append(params.detach().clone())
        self.rng_states.append(torch.random.get_rng_state())
        batch = self.sampler.sample(params)
        self.batches.append(batch.clone())
        return batch


def test_every_inner_step_draws_fresh_trajectories_from_theta_k(paper_goals):
    """Algorithm 1, step 6: inner step k samples a new batch D^k ~ π(·; θ^k) and ascends F̃ on that batch."""
    K, lam, beta = 4, 2.0, 0.05
    algo, actor = _algo(K=K, lam=lam)
    sampler = TrajectorySampler(GridNavigationEnv(3, 4, horizon=5, goals=paper_goals), actor)
    spy = _Spy(sampler)
    w = algo.w.data.clone()
    result = algo.adapt(spy)
    assert len(spy.batches) == K and result.steps.tolist() == [K] * 3
    assert (spy.params[0] == w.expand(3)).all()                                   # θ^0 = w
    # fresh: the random stream moved on between draws, and no two batches share their actions
    assert all(not torch.equal(a, b) for a, b in itertools.combinations(spy.rng_states, 2))
    assert all(not torch.equal(a["action"], b["action"]) for a, b in itertools.combinations(spy.batches, 2))
    # D^k is π(·; θ^k)'s batch: replaying θ^k from the recorded random state gives it back
    for params, state, batch in zip(spy.params, spy.rng_states, spy.batches):
        torch.random.set_rng_state(state)
        assert torch.equal(sampler.sample(params)["action"], batch["action"])
    # and step k ascends F̃ on D^k: θ^{k+1} = θ^k - β ∇(-F̃)(θ^k; D^k); on D^0 instead, θ^{k+1} would differ
    loss = MoreauProximalLoss(actor, lam=lam, gamma=0.99)
    following = [*spy.params[1:], result.theta]
    for k, (theta_k, theta_next) in enumerate(zip(spy.params, following)):
        for p, q in zip(theta_next.values(True, True), _inner_step(loss, theta_k, spy.batches[k], w, beta)):
            torch.testing.assert_close(p, q)
        if k > 0:
            stale = _inner_step(loss, theta_k, spy.batches[0], w, beta)
            assert any(not torch.allclose(p, q) for p, q in zip(theta_next.values(True, True), stale))


def _inner_step(loss, theta, batch, w, beta):
    """θ - β∇(-F̃)(θ; batch): one plain inner step on the given batch."""
    t = theta.clone().requires_grad_(True)
    out = loss(batch, params=t, anchor=w)
    grads = torch.autograd.grad(out["loss_objective"] + out["loss_proximal"], list(t.values(True, True)))
    return [p.detach() - beta * g for p, g in zip(t.values(True, True), grads)]


def test_step_moves_w_toward_the_adapted_parameters(paper_goals):
    algo, actor = _algo(K=2, lam=2.0, alpha=0.1)
    sampler = TrajectorySampler(GridNavigationEnv(2, 4, horizon=5, goals=paper_goals[:2]), actor)
    w0 = algo.w.data.clone()
    out = algo.step(sampler)
    expected = w0 + 0.1 * 2.0 * (out.adaptation.theta - w0.expand(2)).mean(0)
    assert ((algo.w.data - expected).abs() < 1e-6).all()
    assert set(out.metrics) >= {"train/pre_adaptation_return", "train/inner_steps", "train/meta_grad_norm"}


def test_state_dict_round_trip():
    algo, _ = _algo(meta_optimizer=torch.optim.Adam)
    algo.meta_update(_perturbed(algo.w.data, 2))
    state = algo.state_dict()
    other, _ = _algo(meta_optimizer=torch.optim.Adam)
    other.load_state_dict(state)
    assert (other.w.data == algo.w.data).all()
    theta = _perturbed(algo.w.data, 2)
    algo.meta_update(theta)
    other.meta_update(theta)
    assert (other.w.data == algo.w.data).all()                         # optimizer moments restored too


@pytest.mark.parametrize("kwargs, match", [
    ({"alpha": 0.6, "lam": 2.0}, r"algo\.alpha \* algo\.lam must be <= 1.*at most 0\.5"),
    ({"alpha": 0.0}, r"algo\.alpha .* must be > 0"),
    ({"lam": -1.0}, r"lam must be > 0"),
    ({"meta_batch_size": 0}, r"algo\.meta_batch_size \(B\) must be an integer >= 1"),
    ({"alpha_final": 0.0}, r"algo\.alpha_final .* must be > 0"),
    ({"alpha_final": 0.6, "lam": 2.0}, r"algo\.alpha_final \* algo\.lam must be <= 1"),
    ({"alpha_final": 0.01, "alpha_decay_start": 1.0}, r"algo\.alpha_decay_start .* must be in \[0, 1\)"),
])
def test_bad_meta_settings_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _algo(**kwargs)


def test_alpha_schedule_is_constant_then_linear_to_alpha_final():
    """α_t = α while t/T ≤ s, then α + (α_T - α)(t/T - s)/(1 - s): α_T exactly at t = T."""
    algo, _ = _algo(lam=2.0, alpha=0.25, alpha_final=0.025, alpha_decay_start=0.5)
    T = 10
    expected = [0.25] * 5 + [0.25 + (0.025 - 0.25) * (t / T - 0.5) / 0.5 for t in range(6, 11)]
    assert [algo.alpha_at(t, T) for t in range(1, T + 1)] == pytest.approx(expected, rel=1e-12)
    assert algo.alpha_at(T, T) == pytest.approx(0.025, rel=1e-12)
    constant, _ = _algo(lam=2.0, alpha=0.25)
    assert {constant.alpha_at(t, T) for t in range(1, T + 1)} == {0.25}


@pytest.mark.parametrize("meta_optimizer", [None, torch.optim.SGD])
def test_scheduled_meta_step_is_step_8_with_alpha_t(meta_optimizer):
    """After begin_iteration(t, T) step 8 uses α_t: w ← (1 - α_t λ) w + α_t λ mean θ̃ (the SGD meta-optimizer's
    learning rate follows it)."""
    lam, B, T = 2.0, 3, 4
    algo, _ = _algo(lam=lam, alpha=0.25, alpha_final=0.05, meta_optimizer=meta_optimizer)
    for t in range(1, T + 1):
        algo.begin_iteration(t, T)
        alpha = algo.alpha_at(t, T)
        assert algo.alpha == alpha and alpha == pytest.approx(0.25 + (0.05 - 0.25) * t / T)
        w0 = algo.w.data.clone()
        theta = _perturbed(w0, B)
        algo.meta_update(theta)
        for key, p in algo.w.items(True, True):
            torch.testing.assert_close(p.data, (1 - alpha * lam) * w0[key] + alpha * lam * theta[key].mean(0))
