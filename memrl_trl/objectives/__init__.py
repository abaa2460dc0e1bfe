"""Objectives: the paper's policy-gradient estimator, its baselines and the Moreau proximal inner loss."""

from memrl_trl.objectives.baselines import (
    gae_advantages,
    linear_baseline_features,
    linear_feature_values,
    returns_to_go,
)
from memrl_trl.objectives.estimators import Estimator
from memrl_trl.objectives.moreau import MoreauProximalLoss, envelope_gradient, squared_distance
from memrl_trl.objectives.policy_gradient import (
    BASELINE_FITS,
    BASELINES,
    WEIGHTS,
    PolicyGradientLoss,
    advantage_normalization,
    baseline_values,
    discounted_reward_to_go,
    distribution_class,
    exact_objective,
    masked_rewards,
    policy_gradient_surrogate,
    policy_gradient_weights,
    sampled_return,
    valid_mask,
)

__all__ = ["BASELINES", "BASELINE_FITS", "WEIGHTS", "Estimator", "MoreauProximalLoss",
           "PolicyGradientLoss", "advantage_normalization", "baseline_values",
           "discounted_reward_to_go", "distribution_class", "envelope_gradient", "exact_objective", "gae_advantages",
           "linear_baseline_features", "linear_feature_values", "masked_rewards", "policy_gradient_surrogate",
           "policy_gradient_weights", "returns_to_go", "sampled_return", "squared_distance", "valid_mask"]
