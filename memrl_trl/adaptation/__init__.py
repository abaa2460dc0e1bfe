"""Inner solvers (Algorithm 1, step 6), the trajectory sampler they draw from, and the objective-source protocol."""

from memrl_trl.adaptation.proximal import AdaptationResult, ProximalAscent
from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.adaptation.source import ExactSource, Objective, ObjectiveSource, SampledSource, SamplingSource

__all__ = ["AdaptationResult", "ExactSource", "Objective", "ObjectiveSource", "ProximalAscent", "SampledSource",
           "SamplingSource", "TrajectorySampler"]
