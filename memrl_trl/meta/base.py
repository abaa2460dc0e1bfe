"""What every meta-algorithm offers the trainer and the evaluation."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase

from memrl_trl.adaptation.proximal import AdaptationResult

__all__ = ["MetaAlgorithm", "MetaStep"]


@dataclass
class MetaStep:
    """One meta-iteration's outcome.

    Attributes:
        adaptation: the inner solve on the meta-batch (θ̃ ``[B]``, steps, per-step diagnostics).
        meta_gradient: the ascent direction applied to w (for MEMRL, mean_i λ(θ̃_i - w)).
        metrics: scalar diagnostics, already namespaced (``train/...``).
    """

    adaptation: AdaptationResult
    meta_gradient: TensorDictBase
    metrics: dict[str, float] = field(default_factory=dict)


class MetaAlgorithm:
    """Base class: holds the meta-parameters w (the policy's own parameters, as a TensorDict).

    Subclasses implement ``adapt(sampler, steps=None)`` (the per-task adaptation used in training and at
    evaluation) and ``step(sampler)`` (one meta-iteration on the tasks currently set in the sampler).
    """

    name = "base"

    def __init__(self, policy, meta_batch_size: int):
        if int(meta_batch_size) != meta_batch_size or meta_batch_size < 1:
            raise ValueError(f"algo.meta_batch_size (B) must be an integer >= 1; got {meta_batch_size!r}.")
        self.policy = policy
        self.meta_batch_size = int(meta_batch_size)
        self.meta_optimizer: torch.optim.Optimizer | None = None

    @property
    def w(self) -> TensorDictBase:
        """The meta-parameters w: a TensorDict of the policy's own Parameters (``from_module``, no copy)."""
        raise NotImplementedError

    def adapt(self, sampler, steps: int | None = None) -> AdaptationResult:
        raise NotImplementedError

    def step(self, sampler) -> MetaStep:
        raise NotImplementedError

    def state_dict(self) -> dict:
        """A snapshot (copies, not views): later updates of w or of the optimizer's moments leave it unchanged."""
        return {
            "w": self.w.data.clone(),
            # Optimizer.state_dict() returns the live moment tensors, and load_state_dict keeps them as they are.
            "meta_optimizer": None if self.meta_optimizer is None else copy.deepcopy(self.meta_optimizer.state_dict()),
        }

    def load_state_dict(self, state: dict) -> None:
        self.w.data.update_(state["w"])
        if self.meta_optimizer is not None and state.get("meta_optimizer") is not None:
            self.meta_optimizer.load_state_dict(state["meta_optimizer"])
