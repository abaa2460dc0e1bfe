"""Inner solvers (Algorithm 1, step 6) and the trajectory sampler they draw from."""

from memrl_trl.adaptation.proximal import AdaptationResult, ProximalAscent
from memrl_trl.adaptation.sampling import TrajectorySampler

__all__ = ["AdaptationResult", "ProximalAscent", "TrajectorySampler"]
