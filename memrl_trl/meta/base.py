"""What every meta-algorithm offers the trainer and the evaluation, and the meta-step they share."""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase

from memrl_trl.adaptation.proximal import AdaptationResult
from memrl_trl.distributed import TaskShard

__all__ = ["MetaAlgorithm", "MetaStep", "adaptation_metrics"]


@dataclass
class MetaStep:
    """One meta-iteration's outcome.

    Attributes:
        adaptation: the inner solve on the meta-batch (θ̃ ``[B]``, steps, per-step diagnostics).
        meta_gradient: the ascent direction applied to w (for MEMRL, mean_i λ(θ̃_i - w)).
        metrics: scalar diagnostics, already namespaced (``train/...``).
        post_batch: a batch the step already sampled at θ̃ (MAML-TRPO's post-adaptation episodes), which the
            trainer's training metrics then reuse instead of drawing one more; ``None``: it draws one.
    """

    adaptation: AdaptationResult
    meta_gradient: TensorDictBase
    metrics: dict[str, float] = field(default_factory=dict)
    post_batch: TensorDictBase | None = None


def adaptation_metrics(result: AdaptationResult, shard: TaskShard | None = None,
                       extra: dict[str, torch.Tensor] | None = None) -> dict[str, float]:
    """The training metrics of an inner solve: ``train/pre_adaptation_return`` (the sampled return at θ⁰ = w),
    ``train/inner_steps`` and ``train/inner_grad_norm`` (at the last point evaluated), and any ``extra`` per-task
    values ``{name: [tasks]}``, means over the tasks (of the whole meta-batch when its tasks are split across
    processes, ``shard``: one all-reduce for all of them)."""
    shard = TaskShard(len(result.steps)) if shard is None else shard
    return shard.scalar_means({
        "train/pre_adaptation_return": result.history["return"][0],
        "train/inner_steps": result.steps,
        "train/inner_grad_norm": result.grad_norm,
        **(extra or {}),
    })


class MetaAlgorithm:
    """Base class: holds the meta-parameters w (the policy's own parameters, as a TensorDict) and moves them.

    Subclasses implement ``adapt(sampler, steps=None, on_iterate=None)`` (the per-task adaptation used in
    training and at evaluation) and ``step(sampler)`` (one meta-iteration on the tasks currently set in the
    sampler). ``sampler`` is an objective source (:mod:`memrl_trl.adaptation.source`): a trajectory sampler, or
    an exact oracle with ``exact=true``; algorithms read their objectives through ``sampler.estimate`` and never
    ask which one they have. Every algorithm moves w by :meth:`apply_direction`, the meta-step they share:
    w ← w + α · direction, or one step of the ``meta_optimizer`` built by :meth:`init_meta_optimizer`.

    The direction is a mean over the meta-batch's tasks, taken by :meth:`task_mean` through ``shard``
    (:class:`~memrl_trl.distributed.TaskShard`): all B tasks in one process by default; the trainer passes this
    process's share (``shard=``) when the tasks are split across processes, and ``sampler`` then holds only that
    share.
    """

    name = "base"
    #: α, the meta step size of :meth:`apply_direction` (or the meta-optimizer's learning rate)
    alpha: float

    def __init__(self, policy, meta_batch_size: int, shard: TaskShard | None = None):
        # B itself is checked once, by TaskShard (and, naming the config key, by check_run_config before a run)
        self.shard = TaskShard(meta_batch_size) if shard is None else shard
        if self.shard.total != meta_batch_size:
            raise ValueError(f"the shard splits a meta-batch of {self.shard.total} tasks, but "
                             f"algo.meta_batch_size={meta_batch_size!r}; build the shard from the same B.")
        self.policy = policy
        self.meta_batch_size = self.shard.total
        self.meta_optimizer: torch.optim.Optimizer | None = None

    @classmethod
    def batches_per_iteration(cls, steps: int) -> int:
        """How many batches of D trajectories of the B tasks one meta-iteration samples with K = ``steps`` inner
        steps (the transition budget, ``transitions=``, divides by it). MEMRL and Reptile: K (one per inner step)."""
        return int(steps)

    def task_mean(self, per_task):
        """The mean over the meta-batch's B tasks of per-task values ``[tasks of this process, ...]`` (a tensor or a
        TensorDict): all-reduced across processes when the batch is split (:meth:`TaskShard.mean`)."""
        return self.shard.mean(per_task)

    @property
    def w(self) -> TensorDictBase:
        """The meta-parameters w: a TensorDict of the policy's own Parameters (``from_module``, no copy)."""
        raise NotImplementedError

    def adapt(self, sampler, steps: int | None = None,
              on_iterate: Callable[[TensorDictBase], None] | None = None) -> AdaptationResult:
        """Adapt w to every task set in ``sampler``; ``steps`` overrides K.

        ``on_iterate``, when given, is called with a copy of every iterate θ^k ``[B]`` at which the adaptation
        evaluates its objective, in order (θ⁰ = w first): the evaluators' adaptation curves are recorded with it
        (:meth:`~memrl_trl.adaptation.ProximalAscent.solve`'s hook of the same name).
        """
        raise NotImplementedError

    def step(self, sampler) -> MetaStep:
        raise NotImplementedError

    def begin_iteration(self, t: int, iterations: int) -> None:
        """Called by the trainer before step ``t`` of ``iterations`` (t = 1, ..., T): a no-op unless the algorithm
        schedules its step size (:class:`~memrl_trl.meta.MEMRL`'s ``alpha_final``)."""

    def init_meta_optimizer(self, meta_optimizer: Callable[..., torch.optim.Optimizer] | None) -> None:
        """Build ``meta_optimizer(params of w, lr=α)`` (``None``: the plain step). Call once w and α exist."""
        if meta_optimizer is not None:
            self.meta_optimizer = meta_optimizer(list(self.w.values(True, True)), lr=self.alpha)

    @torch.no_grad()
    def apply_direction(self, direction: TensorDictBase) -> None:
        """The meta-step: w ← w + α · direction (an ascent direction shaped like w), or, with a meta-optimizer,
        one step of it with -direction as the gradient of w (SGD with lr α is the plain step)."""
        if self.meta_optimizer is None:
            for p, g in zip(self.w.values(True, True), direction.values(True, True)):
                p.add_(g, alpha=self.alpha)
            return
        for p, g in zip(self.w.values(True, True), direction.values(True, True)):
            p.grad = -g
        with torch.enable_grad():
            self.meta_optimizer.step()
        self.meta_optimizer.zero_grad(set_to_none=True)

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
