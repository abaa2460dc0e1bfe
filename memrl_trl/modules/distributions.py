"""A categorical distribution that is cheap for the policy's few actions: inverse-CDF sampling.

π(a|s; θ) of the paper is a softmax over 5 moves. ``torch.distributions.Categorical`` samples it with
``torch.multinomial`` and normalises with ``logsumexp``/``softmax``, whose CPU kernels are slow along a
last dim of size 5, and the sampler builds and samples one at every step. :class:`InverseCDFCategorical` is the
same distribution with

* normalisation ``log p = l - m - log Σ exp(l - m)`` (m = max l), which is a few elementwise kernels, done
  only when ``logits``/``probs``/``log_prob`` are asked for (sampling does not need it), and
* sampling by inverting the CDF: with weights e_j = exp(l_j - m), F_k = Σ_{j≤k} e_j and u ~ U[0, 1),
  a = #{k : F_k ≤ u·F_n}. P(a = k) = e_k / F_n = π(k), exactly as for ``Categorical`` (tests compare the
  empirical frequencies with π); since u·F_n < F_n, a ≤ n - 1 (a clamp guards float rounding).

It subclasses ``Categorical``, so ``log_prob``, ``entropy``, ``mode`` and every TorchRL consumer behave as
before; only the arithmetic of normalising and sampling changes.

**Task streams.** Inside a :func:`memrl_trl.streams.active` block, every distribution here draws its random
numbers from the active per-task streams (row i of the batch from task slot i's stream) instead of torch's
generator, so that a task's actions do not depend on the other tasks sampled beside it (:mod:`memrl_trl.streams`).
:class:`StreamNormal` and :class:`StreamTanhNormal` are TorchRL's ``IndependentNormal`` and ``TanhNormal`` with
that one change; outside such a block all three sample exactly as their parents do.
"""

from __future__ import annotations

import torch
from torch.distributions import Categorical
from torch.distributions.utils import lazy_property
from torchrl.modules import IndependentNormal, TanhNormal

from memrl_trl import streams as task_streams

__all__ = ["InverseCDFCategorical", "StreamNormal", "StreamTanhNormal", "normal_sample", "normalize_logits"]


def normalize_logits(logits: torch.Tensor) -> torch.Tensor:
    """``logits - logsumexp(logits, -1)``, written with elementwise kernels (fast along a short last dim)."""
    m = logits.detach().amax(-1, keepdim=True)
    shifted = logits - m
    return shifted - shifted.exp().sum(-1, keepdim=True).log()


class InverseCDFCategorical(Categorical):
    """``torch.distributions.Categorical`` over ``logits`` (or ``probs``), sampled by inverse CDF.

    Args:
        logits: unnormalised log-probabilities ``[..., n]``.
        probs: probabilities ``[..., n]`` (instead of ``logits``).
        validate_args: as for torch distributions; ``None`` keeps torch's default.

    Sampling draws exactly one ``torch.rand`` of shape ``[*sample_shape, *batch_shape, 1]`` per call from the
    default generator (of the logits' device), so a seeded run is reproducible; inside a task-streams block the
    same uniforms come from the active streams instead (see the module docstring).

    >>> d = InverseCDFCategorical(logits=torch.tensor([0.0, 0.0, 10.0]))
    >>> int(d.sample())
    2
    """

    def __init__(self, probs: torch.Tensor | None = None, logits: torch.Tensor | None = None,
                 validate_args: bool | None = None):
        if (probs is None) == (logits is None):
            raise ValueError("InverseCDFCategorical takes exactly one of `probs` or `logits`.")
        if logits is None:
            # probs: keep torch's own handling (normalisation by the sum, argument checks)
            super().__init__(probs=probs, validate_args=validate_args)
            return
        if logits.dim() < 1:
            raise ValueError("`logits` parameter must be at least one-dimensional.")
        # Normalising is deferred to the first use of ``logits``/``probs``: sampling does not need it.
        self._raw_logits = logits
        self._param = logits
        self._num_events = logits.size()[-1]
        batch_shape = logits.size()[:-1] if logits.ndimension() > 1 else torch.Size()
        # Categorical.__init__ would normalise with logsumexp; go to Distribution.__init__ directly.
        super(Categorical, self).__init__(batch_shape, validate_args=validate_args)

    @lazy_property
    def logits(self) -> torch.Tensor:
        if "_raw_logits" in self.__dict__:
            return normalize_logits(self._raw_logits)
        return super().logits          # built from probs

    @lazy_property
    def probs(self) -> torch.Tensor:
        # Categorical computes this by softmax; exp of the normalised logits is the same value for much less.
        return self.logits.exp()

    @property
    def deterministic_sample(self) -> torch.Tensor:
        """The most likely action (what TorchRL's DETERMINISTIC exploration type takes)."""
        return self.mode

    def expand(self, batch_shape, _instance=None):
        new = self._get_checked_instance(InverseCDFCategorical, _instance)
        self.logits  # noqa: B018  (materialise the lazy logits that Categorical.expand copies)
        return super().expand(batch_shape, _instance=new)

    def sample(self, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        if "_raw_logits" in self.__dict__ and "probs" not in self.__dict__:
            return self.sample_logits(self._raw_logits, sample_shape)
        return _invert_cdf(self.probs.detach().cumsum(-1), torch.Size(sample_shape))

    @staticmethod
    def sample_logits(logits: torch.Tensor, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        """``InverseCDFCategorical(logits=logits).sample(sample_shape)`` without building the object (the same
        arithmetic and the same random draw; the direct sampler calls it once per step)."""
        raw = logits.detach()
        cdf = (raw - raw.amax(-1, keepdim=True)).exp_().cumsum_(-1)    # unnormalised weights, F_n = their sum
        return _invert_cdf(cdf, sample_shape)


def _invert_cdf(cdf: torch.Tensor, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
    """#{k : F_k ≤ u·F_n} for u ~ U[0, 1): index k with probability (F_k - F_{k-1}) / F_n."""
    shape = (*sample_shape, *cdf.shape[:-1], 1)
    streams = task_streams.current()
    if streams is None:
        u = torch.rand(shape, dtype=cdf.dtype, device=cdf.device)
    else:
        streams.check_shape(shape, "a categorical action")
        u = streams.uniform(shape[1:], cdf.dtype, cdf.device)
    u.mul_(cdf[..., -1:])
    # u < F_n, so the count is at most n - 1; the clamp only guards float rounding.
    return (cdf <= u).sum(-1).clamp_max_(cdf.shape[-1] - 1)


def normal_sample(loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """A draw of N(loc, scale²) (broadcast shapes), without gradients: ``loc + ε·scale`` with ε from the active task
    streams, or ``torch.normal(loc, scale)`` outside a task-streams block. The direct sampler and
    :class:`StreamNormal` both draw with it, so the two sampler backends agree."""
    loc, scale = loc.detach(), scale.detach()
    # the policies expand scale to loc's shape; broadcast_shapes costs ~80 µs a rollout step, so only when needed
    shape = loc.shape if loc.shape == scale.shape else torch.broadcast_shapes(loc.shape, scale.shape)
    streams = task_streams.current()
    if streams is None:
        return torch.normal(loc.expand(shape), scale.expand(shape))
    streams.check_shape(shape, "a Gaussian action")
    return loc + streams.normal(shape[1:], loc.dtype, loc.device) * scale


class StreamNormal(IndependentNormal):
    """TorchRL's ``IndependentNormal`` that draws from the active task streams (:func:`normal_sample`).

    Sampling is without a path gradient (the policy-gradient estimator needs none); outside a task-streams block
    it is ``torch.normal(loc, scale)``, the same draw as the parent's ``sample()``.
    """

    has_rsample = False      # the ProbabilisticActor then calls sample(), the draw below

    def sample(self, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        if tuple(sample_shape):
            return super().sample(sample_shape)
        return normal_sample(self.base_dist.loc, self.base_dist.scale)


class StreamTanhNormal(TanhNormal):
    """TorchRL's ``TanhNormal`` whose pre-tanh Normal draw comes from the active task streams
    (:func:`normal_sample`); outside a task-streams block it samples as the parent does."""

    def sample(self, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        if tuple(sample_shape) or task_streams.current() is None:
            return super().sample(sample_shape)
        normal = self.base_dist.base_dist          # Independent(Normal(loc, scale))
        x = normal_sample(normal.loc, normal.scale)
        for transform in self.transforms:
            x = transform(x)
        return x

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        if tuple(sample_shape) or task_streams.current() is None:
            return super().rsample(sample_shape)
        return self.sample(sample_shape)
