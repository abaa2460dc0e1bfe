"""Exact dynamic programming for tabular tasks: J, ∇J by autograd, J* by value iteration, Moreau envelopes."""

from memrl_trl.exact.envelope import EnvelopeResult, max_curvature, moreau_envelope
from memrl_trl.exact.oracle import ExactOracle
from memrl_trl.exact.tabular import TabularGrid

__all__ = ["EnvelopeResult", "ExactOracle", "TabularGrid", "max_curvature", "moreau_envelope"]
