"""Meta-algorithms, one small module each."""

from memrl_trl.meta.base import MetaAlgorithm, MetaStep
from memrl_trl.meta.memrl import MEMRL

__all__ = ["MEMRL", "MetaAlgorithm", "MetaStep"]
