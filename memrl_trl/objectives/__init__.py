"""Objectives: the paper's policy-gradient estimator and the Moreau proximal inner loss."""

from memrl_trl.objectives.moreau import MoreauProximalLoss, envelope_gradient, squared_distance
from memrl_trl.objectives.policy_gradient import (
    BASELINES,
    PolicyGradientLoss,
    discounted_reward_to_go,
    policy_gradient_surrogate,
    sampled_return,
)

__all__ = ["BASELINES", "MoreauProximalLoss", "PolicyGradientLoss", "discounted_reward_to_go",
           "envelope_gradient", "policy_gradient_surrogate", "sampled_return", "squared_distance"]
