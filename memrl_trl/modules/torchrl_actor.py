"""Any TorchRL ``ProbabilisticActor`` as the policy (``policy=`` a node of your own): checked and adapted once.

The library runs B tasks at once by swapping task-stacked parameters ``[B]`` into the actor
(:mod:`memrl_trl.modules.functional`). A network of its own applies them with batched GEMMs; a user's
``nn.Linear`` sees a weight ``[B, out, in]`` and fails (``t() expects a tensor with <= 2 dimensions``). So a
user's actor is adapted here before anything runs:

* every ``TensorDictModule`` inside it whose network does not handle stacked parameters itself gets that network
  wrapped in :class:`~memrl_trl.modules.functional.TaskVmap` (vmap over the task dim; the plain module with
  unstacked parameters), so sampling, the inner steps, the meta-gradient and every evaluator run it;
* list-valued distribution arguments (``low``/``high`` of ``TanhNormal``, from a config) become tensors;
* a one-hot categorical on an env that takes action indices (the grid) is sampled as the same π with index
  actions (:class:`~memrl_trl.modules.distributions.InverseCDFCategorical`);
* a distribution whose log-density is per action dim (``torch.distributions.Normal``) is summed over the action
  dim (``Independent``; ``Normal`` becomes :class:`~memrl_trl.modules.distributions.StreamNormal`, TorchRL's
  ``IndependentNormal``), which is the density of the action vector that the estimator needs.

An actor that cannot be adapted (not a ``ProbabilisticActor``, e.g. a deterministic ``Actor``; no parameters; no
``"action"`` out key; an input neither the env nor an earlier module gives; a failing or mis-shaped probe on the
env's observations) is refused with :data:`NEEDS`, what such a policy must be.
"""

from __future__ import annotations

import logging

import torch
from tensordict.nn import (
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictSequential,
)
from torch import nn
from torch.distributions import Independent
from torch.distributions import OneHotCategorical as TorchOneHot

from memrl_trl.modules.distributions import InverseCDFCategorical, StreamNormal
from memrl_trl.modules.functional import TaskVmap

__all__ = ["NEEDS", "adapt_actor"]

log = logging.getLogger(__name__)

#: what a policy of one's own must be (the paragraph every refusal ends with)
NEEDS = ("A policy of your own must be a TorchRL ProbabilisticActor (or ProbabilisticTensorDictSequential) whose "
         "TensorDictModule(s) read the env's observation (in_keys=['observation']) and write the distribution's "
         "parameters (e.g. out_keys=['loc', 'scale'] with NormalParamExtractor, or ['logits']), whose distribution "
         "reads those keys (in_keys=['loc', 'scale'] / ['logits']) and writes out_keys=['action'], with learnable "
         "parameters (the meta-parameters w), e.g. conf/policy/torchrl_actor.yaml; sizes from the env come in as "
         "${env_spec:obs_dim}, ${env_spec:action_dim,2} (2 x action_dim), ${env_spec:num_actions}, "
         "${env_spec:action_low} / ${env_spec:action_high}. A deterministic actor (no distribution) has no "
         "log-probability for the policy-gradient estimator and cannot be meta-trained here.")


def _refuse(problem: str) -> ValueError:
    return ValueError(f"policy: {problem}. {NEEDS}")


def _one_hot(cls) -> bool:
    from torchrl.modules import OneHotCategorical as TorchRLOneHot

    return isinstance(cls, type) and issubclass(cls, (TorchOneHot, TorchRLOneHot))


def _summed(cls: type) -> type:
    """``cls`` with its log-density summed over the last dim (the action dim)."""
    if cls is torch.distributions.Normal:
        return StreamNormal
    return type(f"Independent{cls.__name__}", (_SummedOverActionDim,), {"base": cls})


class _SummedOverActionDim(Independent):
    """``Independent(base(**params), 1)``, built the way a ProbabilisticTensorDictModule builds a distribution."""

    base: type

    def __init__(self, *args, **kwargs):
        super().__init__(self.base(*args, **kwargs), 1)

    @property
    def deterministic_sample(self) -> torch.Tensor:
        return self.base_dist.mean


def _wrap_networks(actor: nn.Module) -> list[str]:
    """Wrap every TensorDictModule's own network that does not take stacked parameters in TaskVmap."""
    wrapped = []
    for module in list(actor.modules()):
        if not isinstance(module, TensorDictModule) or isinstance(module, TensorDictSequential):
            continue
        net = module.module
        if isinstance(net, nn.Module) and not getattr(net, "task_batched", False) \
                and any(True for _ in net.parameters()):
            module.module = TaskVmap(net)
            wrapped.append(type(net).__name__)
    return wrapped


def _as_tensors(kwargs: dict, device) -> dict:
    out = {}
    for key, value in kwargs.items():
        if isinstance(value, (list, tuple)) and value and all(isinstance(v, (int, float)) for v in value):
            value = torch.as_tensor(value, dtype=torch.get_default_dtype(), device=device)
        out[key] = value
    return out


def adapt_actor(actor, env) -> nn.Module:
    """``actor`` checked against ``env`` and adapted to task-stacked parameters (see the module docstring).

    The library's own actors pass through unchanged (their networks set ``task_batched``). Raises a ValueError that
    names the problem and ends with :data:`NEEDS` when the actor cannot be a policy here.
    """
    if not isinstance(actor, ProbabilisticTensorDictSequential):
        raise _refuse(f"{type(actor).__name__} is not a ProbabilisticActor" +
                      (" (a deterministic actor: it has no distribution)" if isinstance(actor, nn.Module) else ""))
    if not any(p.requires_grad for p in actor.parameters()):
        raise _refuse(f"the {type(actor).__name__} has no learnable parameters")
    if "action" not in actor.out_keys:
        raise _refuse(f"the actor writes {list(actor.out_keys)}, not 'action'")
    given = set(env.observation_spec.keys(True, True))
    missing = [k for k in actor.in_keys if k not in given]
    if missing:
        raise _refuse(f"the actor reads {missing}, which neither the env ({sorted(map(str, given))}) nor an earlier "
                      "module of the actor writes (are the network's out_keys the distribution's in_keys?)")
    prob = [m for m in actor.modules() if isinstance(m, ProbabilisticTensorDictModule)][-1]
    device = next(actor.parameters()).device
    prob.distribution_kwargs = _as_tensors(dict(prob.distribution_kwargs or {}), device)
    action_spec = env.full_action_spec["action"]
    from torchrl.data import Categorical as IndexSpec

    if _one_hot(prob.distribution_class) and isinstance(action_spec, IndexSpec):
        log.info("policy: %s samples one-hot actions and %s takes action indices: sampling the same distribution "
                 "with index actions (InverseCDFCategorical)", prob.distribution_class.__name__, type(env).__name__)
        prob.distribution_class = InverseCDFCategorical
        prob.distribution_kwargs = {}
    wrapped = _wrap_networks(actor)
    if wrapped:
        log.info("policy: %s run task-stacked parameters through TaskVmap (torch.vmap over the tasks)",
                 ", ".join(wrapped))
    _probe(actor, prob, env, action_spec)
    return actor


def _probe(actor, prob, env, action_spec) -> None:
    """Run the actor once on the env's (zero) observations: its action must have the action spec's shape and its
    log-density one value per sub-env (summed over the action dim here if the distribution gives one per dim)."""
    td = env.observation_spec.zero()
    batch = td.batch_size
    want = action_spec.shape
    # the probe's draws must not move the run's generators: the CPU's and, on a GPU, that device's
    devices = [td.device] if td.device is not None and td.device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices), torch.no_grad():
        try:
            dist = actor.get_dist(td)
            action = dist.sample()
            lp = dist.log_prob(action)
        except Exception as err:     # noqa: BLE001 -- any failure of the user's module is reported as a refusal
            raise _refuse(f"running it on the env's observations failed ({type(err).__name__}: {err})") from None
        if action.shape != want:
            raise _refuse(f"its action has shape {tuple(action.shape)} where {type(env).__name__} takes "
                          f"{tuple(want)} ({type(action_spec).__name__} spec)")
        if lp.shape != batch and lp.shape[:len(batch)] == batch and len(lp.shape) == len(batch) + 1:
            log.info("policy: %s gives one log-density per action dim; summing them over the action dim "
                     "(Independent), the density of the action vector", prob.distribution_class.__name__)
            prob.distribution_class = _summed(prob.distribution_class)
            lp = actor.get_dist(td).log_prob(action)
        if lp.shape != batch:
            raise _refuse(f"its log-probability of an action has shape {tuple(lp.shape)}, not one value per sub-env "
                          f"{tuple(batch)}")
