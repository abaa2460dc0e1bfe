"""The policy-gradient estimator as one component: its settings, chosen once and handed to every algorithm.

Every algorithm estimates ∇J_i from trajectories the same way, so the settings live here and not on each
algorithm: ``conf/estimator/<name>.yaml`` is instantiated once per run and passed as ``estimator=`` to the
meta-algorithm, which builds its losses with :meth:`Estimator.loss` (and MEMRL with :meth:`Estimator.moreau_loss`).

Two estimators matter for comparisons with the literature:

* ``estimator=paper`` (:meth:`Estimator.paper`), eq. 8-9 of the paper: g_i(τ) = Σ_h ∇log π(a_h|s_h) R^h with
  R^h = Σ_{l≥h} γ^l r_l (γ^l from the episode start), the mean over the D trajectories.
* ``estimator=peers`` (:meth:`Estimator.peers`), pytorch-maml-rl's ``reinforce_loss``
  (``maml_rl/utils/reinforcement_learning.py``, ``episode.py``, ``baseline.py``): advantages G_h - V_h from the
  returns-to-go G_h = Σ_{l≥h} γ^{l-h} r_l counted from step h, minus the linear feature baseline fitted on the
  same batch, through GAE(γ, λ = 1), standardised per task (:func:`~memrl_trl.objectives.advantage_normalization`),
  and the loss as the mean over episodes of each episode's mean over its valid steps. The two differ by the γ^h
  factor, the baseline, the normalisation and the averaging; the peers' is biased (the in-sample baseline and
  the normalisation use the batch itself) and has a lower variance.

Tests: ``tests/objectives/test_peers_estimator.py`` checks ``peers`` against a reimplementation of
pytorch-maml-rl's formulas, on a batch with early terminations; the paper's estimator is checked against the exact
DP gradient in ``tests/objectives/test_policy_gradient.py``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from memrl_trl.objectives.moreau import MoreauProximalLoss
from memrl_trl.objectives.policy_gradient import BASELINE_FITS, BASELINES, WEIGHTS, PolicyGradientLoss

__all__ = ["Estimator"]


@dataclass(frozen=True)
class Estimator:
    """The settings of the policy-gradient estimator that every algorithm of a run shares.

    Attributes:
        gamma: the discount γ (Hydra: ``${gamma}``, the run's).
        weights: ``"discounted"`` (eq. 8, γ^h from the episode start) or ``"advantage"`` (pytorch-maml-rl).
        baseline: ``"none"``, ``"leave_one_out"`` or ``"linear"`` (the linear feature baseline).
        baseline_fit: ``"leave_one_out"`` (unbiased) or ``"in_sample"`` (pytorch-maml-rl) for the linear baseline.
        gae_lambda: λ of GAE on the linear baseline's values (1: the plain baseline).
        normalize_advantages: standardise the weights per task and average them over each episode's steps.
        entropy_coeff: c ≥ 0 of an entropy bonus on the sampled states (not in the paper; 0 leaves it out).

    See :class:`~memrl_trl.objectives.PolicyGradientLoss` for what each does; invalid values raise there, when the
    algorithm builds its loss, and here, when the estimator is built.
    """

    gamma: float = 0.99
    weights: str = "discounted"
    baseline: str = "none"
    baseline_fit: str = "leave_one_out"
    gae_lambda: float = 1.0
    normalize_advantages: bool = False
    entropy_coeff: float = 0.0

    def __post_init__(self):
        for name, allowed in (("weights", WEIGHTS), ("baseline", BASELINES), ("baseline_fit", BASELINE_FITS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"estimator.{name} must be one of {allowed}; got {getattr(self, name)!r}.")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"estimator.gamma (the discount γ; Hydra: gamma) must be in (0, 1]; got {self.gamma!r}.")

    @classmethod
    def paper(cls, gamma: float = 0.99) -> Estimator:
        """Eq. 8-9 as written: γ^h-weighted returns-to-go, no baseline, no normalisation."""
        return cls(gamma=gamma)

    @classmethod
    def peers(cls, gamma: float = 0.99) -> Estimator:
        """pytorch-maml-rl's ``reinforce_loss`` (see the module docstring)."""
        return cls(gamma=gamma, weights="advantage", baseline="linear", baseline_fit="in_sample",
                   normalize_advantages=True)

    def settings(self) -> dict:
        """The keyword arguments of :class:`~memrl_trl.objectives.PolicyGradientLoss` these settings stand for."""
        return asdict(self)

    def loss(self, actor) -> PolicyGradientLoss:
        """-Σ_i J̃_i with these settings, for ``actor``."""
        return PolicyGradientLoss(actor, **self.settings())

    def moreau_loss(self, actor, lam: float) -> MoreauProximalLoss:
        """MEMRL's inner objective -Σ_i F̃_i with these settings and proximal weight λ = ``lam``."""
        return MoreauProximalLoss(actor, lam=lam, **self.settings())
