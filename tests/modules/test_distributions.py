"""InverseCDFCategorical is torch's Categorical π, sampled by inverting the CDF."""

import math

import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Categorical

from memrl_trl.modules import InverseCDFCategorical, make_policy, normalize_logits


def _chi2_pvalue(counts: torch.Tensor, probs: torch.Tensor) -> float:
    """Pearson's χ² goodness-of-fit p-value (Wilson-Hilferty normal approximation of the χ² tail)."""
    n = counts.sum()
    keep = probs > 0
    expected = n * probs[keep]
    stat = float(((counts[keep] - expected) ** 2 / expected).sum())
    k = int(keep.sum()) - 1
    z = ((stat / k) ** (1 / 3) - (1 - 2 / (9 * k))) / math.sqrt(2 / (9 * k))
    return 0.5 * math.erfc(z / math.sqrt(2))


def test_sample_frequencies_match_the_probabilities():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(6, 5, generator=g) * 2.0
    logits[2, 1] = -float("inf")                     # a zero-probability action is never drawn
    torch.manual_seed(0)
    n = 40_000
    draws = InverseCDFCategorical(logits=logits).sample((n,))          # [n, 6]
    assert draws.shape == (n, 6) and draws.dtype == torch.int64
    probs = torch.softmax(logits, -1)
    for row in range(6):
        counts = torch.bincount(draws[:, row], minlength=5).double()
        assert _chi2_pvalue(counts, probs[row].double()) > 1e-3, (row, counts / n, probs[row])
        # and the frequencies are within 4 standard errors of π
        se = (probs[row] * (1 - probs[row]) / n).sqrt()
        assert ((counts / n - probs[row]).abs() <= 4 * se + 1e-9).all()
    assert not (draws[:, 2] == 1).any()


PROBS = [0.1, 0.2, 0.3, 0.25, 0.15]
CDF = [0.1, 0.3, 0.6, 0.85, 1.0]                     # F_k = Σ_{j≤k} π_j, by hand


@pytest.mark.parametrize("make", [
    lambda: InverseCDFCategorical(logits=torch.tensor(PROBS).log() + 3.0),    # unnormalised logits
    lambda: InverseCDFCategorical(probs=torch.tensor(PROBS)),
], ids=["logits", "probs"])
def test_each_draw_is_the_inverse_cdf_of_its_uniform(make):
    """Draw n is min{k : u_n < F_k} for the n-th uniform of the one ``torch.rand`` call a sample makes."""
    n = 2000
    torch.manual_seed(0)
    u = torch.rand(n, 1).squeeze(-1).tolist()
    torch.manual_seed(0)
    draws = make().sample((n,)).tolist()
    expected = [next(k for k, F in enumerate(CDF) if x < F) for x in u]
    # away from the F_k (float rounding of F decides those), every draw is the hand-computed one
    clear = [i for i, x in enumerate(u) if min(abs(x - F) for F in CDF) > 1e-6]
    assert len(clear) > 0.99 * n
    assert [draws[i] for i in clear] == [expected[i] for i in clear]
    assert sorted(set(draws)) == [0, 1, 2, 3, 4]


def test_the_frequency_check_rejects_draws_of_another_distribution():
    """The χ² check has power: the sampler's draws from π do not pass as draws from π shifted by one action."""
    torch.manual_seed(0)
    draws = InverseCDFCategorical(probs=torch.tensor(PROBS)).sample((40_000,))
    counts = torch.bincount(draws, minlength=5).double()
    assert _chi2_pvalue(counts, torch.tensor(PROBS).double()) > 1e-3
    assert _chi2_pvalue(counts, torch.tensor(PROBS).roll(1).double()) < 1e-6


def test_same_distribution_as_torch_categorical():
    logits = torch.randn(3, 4, 5) * 3
    ours, ref = InverseCDFCategorical(logits=logits), Categorical(logits=logits)
    torch.testing.assert_close(ours.logits, ref.logits)
    torch.testing.assert_close(ours.probs, ref.probs)
    torch.testing.assert_close(ours.entropy(), ref.entropy())
    a = torch.randint(0, 5, (3, 4))
    torch.testing.assert_close(ours.log_prob(a), ref.log_prob(a))
    assert torch.equal(ours.mode, ref.mode) and torch.equal(ours.deterministic_sample, ref.mode)
    via_probs = InverseCDFCategorical(probs=ref.probs)
    torch.testing.assert_close(via_probs.log_prob(a), ref.log_prob(a))
    assert via_probs.sample((7,)).shape == (7, 3, 4)


def test_log_prob_gradient_equals_torch():
    logits = torch.randn(4, 5, requires_grad=True)
    a = torch.randint(0, 5, (4,))
    g1, = torch.autograd.grad(InverseCDFCategorical(logits=logits).log_prob(a).sum(), logits)
    g2, = torch.autograd.grad(Categorical(logits=logits).log_prob(a).sum(), logits)
    torch.testing.assert_close(g1, g2)


def test_extreme_logits_neither_overflow_nor_leave_the_support():
    logits = torch.tensor([[1000.0, 0.0, -1000.0, 999.0, 0.0], [-1e4, -1e4, -1e4, -1e4, -1e4 + 50]])
    torch.manual_seed(0)
    draws = InverseCDFCategorical(logits=logits).sample((2000,))
    assert set(draws[:, 0].unique().tolist()) <= {0, 3}
    assert draws[:, 1].eq(4).all()
    torch.testing.assert_close(normalize_logits(logits), torch.log_softmax(logits, -1))


def test_expand_keeps_the_class_and_values():
    d = InverseCDFCategorical(logits=torch.randn(4, 5)).expand((3, 4))
    assert isinstance(d, InverseCDFCategorical) and d.batch_shape == (3, 4)
    assert d.sample().shape == (3, 4)


def test_one_uniform_draw_per_sample_call():
    """Reproducibility contract: a sample consumes exactly one torch.rand of shape [*batch, 1]."""
    logits = torch.randn(2, 3, 5)
    torch.manual_seed(5)
    InverseCDFCategorical(logits=logits).sample()
    after = torch.rand(1)
    torch.manual_seed(5)
    torch.rand(2, 3, 1)
    assert torch.equal(torch.rand(1), after)


@pytest.mark.parametrize("distribution", ["inverse_cdf", "torch"])
def test_policies_with_either_sampler_score_actions_identically(distribution):
    actor = make_policy(hidden=8, seed=0, distribution=distribution)
    ref = make_policy(hidden=8, seed=0, distribution="torch")
    td = TensorDict(observation=torch.randint(-5, 6, (4, 2)).float(), action=torch.randint(0, 5, (4,)),
                    batch_size=[4])
    torch.testing.assert_close(actor.get_dist(td.clone()).log_prob(td["action"]),
                               ref.get_dist(td.clone()).log_prob(td["action"]))


def test_unknown_distribution_is_refused():
    with pytest.raises(ValueError, match="policy.distribution must be one of"):
        make_policy(distribution="gumbel")


def test_normal_sample_broadcasts_a_smaller_scale_as_its_expanded_copy():
    """The same-shape fast path and the broadcast path give the same draw, in and outside a task-streams block."""
    from memrl_trl import streams as task_streams
    from memrl_trl.modules.distributions import normal_sample

    loc = torch.randn(3, 4, 2)
    scale = torch.tensor([0.5, 2.0])
    draws = []
    for s in (scale, scale.expand_as(loc)):
        streams = task_streams.TaskStreams(seed=0, slots=3)
        with task_streams.active(streams):
            inside = normal_sample(loc, s)
        torch.manual_seed(0)
        draws.append((inside, normal_sample(loc, s)))
    assert draws[0][0].shape == loc.shape
    assert torch.equal(draws[0][0], draws[1][0]) and torch.equal(draws[0][1], draws[1][1])
    assert not torch.equal(draws[0][0], loc)                                   # a draw, not the mean
