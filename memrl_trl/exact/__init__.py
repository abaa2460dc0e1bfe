"""Exact dynamic programming for tabular tasks: J, ∇J by autograd, J* by value iteration."""

from memrl_trl.exact.oracle import ExactOracle, is_exact
from memrl_trl.exact.tabular import TabularGrid

__all__ = ["ExactOracle", "TabularGrid", "is_exact"]
