"""Meta-algorithms, one small module each."""

from memrl_trl.meta.base import MetaAlgorithm, MetaStep
from memrl_trl.meta.fomaml import FOMAML
from memrl_trl.meta.maml import MAML
from memrl_trl.meta.maml_trpo import MAMLTRPO
from memrl_trl.meta.memrl import MEMRL
from memrl_trl.meta.multitask import MultiTask
from memrl_trl.meta.reptile import Reptile

__all__ = ["FOMAML", "MAML", "MAMLTRPO", "MEMRL", "MetaAlgorithm", "MetaStep", "MultiTask", "Reptile"]
