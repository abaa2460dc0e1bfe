"""Task-stacked parameters for any ``nn.Module``, and any network as a TorchRL actor.

The project runs B tasks at once: θ is a TensorDict with batch ``[B]`` (``TensorDict.from_module(actor)``
expanded and cloned) swapped into the actor with ``params.to_module(actor, preserve_module_state=False)``, and
the observations of task i are row i of a ``[B, D, ...]`` batch. The project's own networks
(:class:`~memrl_trl.modules.policy.PolicyNetwork`, the Gaussian MLP) apply such stacked weights themselves with
batched GEMMs and say so with the class attribute ``task_batched = True``. Any other module -- an
``nn.Sequential`` with a ``LayerNorm``, ``tensordict.nn.AddStateIndependentNormalScale``, a user's own net --
sees a weight ``[B, out, in]`` where it expects ``[out, in]`` and fails or broadcasts wrongly.
:class:`TaskVmap` closes that gap: it maps the module over the task dim with ``torch.vmap`` and
``torch.func.functional_call``, so task i's parameters are applied to input row i, autograd returns per-task
gradients in the matching slices of the stacked tensors (second order included, as MAML needs), and with
unstacked parameters it is the plain module.

:func:`make_actor` wraps a network (wrapped in :class:`TaskVmap` unless it is ``task_batched``) into the
``ProbabilisticActor`` the samplers and losses use: a categorical, a Normal or a TanhNormal policy.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn.parameter import is_lazy
from torchrl.modules import ProbabilisticActor, TanhNormal

from memrl_trl.modules.distributions import InverseCDFCategorical, StreamNormal, StreamTanhNormal

__all__ = ["ACTOR_DISTRIBUTIONS", "TaskVmap", "make_actor"]

log = logging.getLogger(__name__)

_FIX = ("Stack every parameter and buffer along one leading task dim, e.g. "
        "theta = TensorDict.from_module(actor).data.expand(B).clone(), and swap all of it in with "
        "theta.to_module(actor, preserve_module_state=False).")


class TaskVmap(nn.Module):
    """Runs ``module`` with task-stacked parameters: task i's parameters on input row i, via ``torch.vmap``.

    At construction the shapes of ``module``'s parameters and buffers are recorded. At each call the tensors in
    the module now (e.g. swapped in by ``params.to_module(actor, preserve_module_state=False)``) are compared
    with them:

    * all have the recorded shapes: the module is called as it is;
    * all have one extra leading dim of the same size B: ``torch.vmap`` of
      ``torch.func.functional_call(module, θ_i, inputs_i)`` over that dim (``randomness="different"``, so a
      Dropout or a sampler inside draws independently per task). Every input must have the leading dim B; its
      trailing dims are free (``[B, D, obs]``, ``[B, D, H, obs]``). Outputs (a tensor or a tuple of tensors)
      come back with the leading dim B. The call is differentiable in the stacked tensors to any order.

    Anything else (some tensors stacked and others not, two or more extra dims, inputs whose leading dim is not
    B) raises a ``ValueError`` that names the tensor and the fix.

    Under an outer ``vmap`` over tasks (each call sees one task's parameters) the shapes are the recorded ones
    and the module runs as it is, so both ways of batching tasks meet this one interface.

    Args:
        module: any ``nn.Module`` whose parameters are initialised (no lazy layers).

    Raises:
        TypeError: ``module`` is not an ``nn.Module``.
        ValueError: ``module`` has lazy (uninitialised) parameters or buffers.
    """

    #: the module handles task-stacked parameters itself (``make_actor`` does not wrap it again)
    task_batched = True

    def __init__(self, module: nn.Module):
        super().__init__()
        if not isinstance(module, nn.Module):
            raise TypeError(f"TaskVmap wraps an nn.Module; got {type(module).__name__}.")
        lazy = [name for name, t in (*module.named_parameters(), *module.named_buffers()) if is_lazy(t)]
        if lazy:
            raise ValueError(
                f"TaskVmap needs a module whose parameters are initialised, but {type(module).__name__} has lazy "
                f"(uninitialised) tensors {lazy} (e.g. nn.LazyLinear). Give the layers their input sizes "
                "(nn.Linear(in_features, out_features)) or run one forward pass on a sample input before wrapping."
            )
        self.module = module
        # name -> shape of one task's tensor; plain dict so it is not part of the state
        self._shapes: dict[str, torch.Size] = {name: t.shape for name, t in
                                               (*module.named_parameters(), *module.named_buffers())}

    def _current(self) -> dict[str, torch.Tensor]:
        """The module's tensors by name as they are now (``to_module`` may have replaced the Parameters)."""
        out = {}
        for name in self._shapes:
            owner, _, leaf = name.rpartition(".")
            out[name] = getattr(self.module.get_submodule(owner), leaf)
        return out

    def task_dim(self) -> int | None:
        """B if the tensors in the module now are stacked along one leading task dim, ``None`` if unstacked.

        Raises:
            ValueError: the tensors are stacked inconsistently (see the class docstring).
        """
        stacked: dict[str, int] = {}
        plain: list[str] = []
        for name, t in self._current().items():
            shape = self._shapes[name]
            if t.shape == shape:
                plain.append(name)
            elif t.dim() == len(shape) + 1 and t.shape[1:] == shape:
                stacked[name] = t.shape[0]
            elif t.dim() > len(shape) + 1 and t.shape[t.dim() - len(shape):] == shape:
                raise ValueError(
                    f"TaskVmap: {name!r} of {type(self.module).__name__} has shape {tuple(t.shape)}, "
                    f"{t.dim() - len(shape)} leading dims over its own shape {tuple(shape)}; exactly one task dim "
                    "is supported. Flatten the task dims into one (theta.reshape(-1)) and the inputs' leading "
                    "dims likewise."
                )
            else:
                raise ValueError(
                    f"TaskVmap: {name!r} of {type(self.module).__name__} has shape {tuple(t.shape)}, which is "
                    f"neither its own shape {tuple(shape)} nor [B, *{tuple(shape)}]. Swap in parameters taken "
                    "from this module (TensorDict.from_module(actor)), unstacked or stacked along dim 0."
                )
        if not stacked:
            return None
        sizes = set(stacked.values())
        if plain or len(sizes) > 1:
            detail = (f"{sorted(stacked)} are stacked (task dims {sorted(sizes)}) but {plain} are not" if plain
                      else f"the task dims differ: {stacked}")
            raise ValueError(f"TaskVmap: the parameters of {type(self.module).__name__} are stacked "
                             f"inconsistently: {detail}. {_FIX}")
        return sizes.pop()

    def forward(self, *inputs):
        B = self.task_dim()
        if B is None:
            return self.module(*inputs)
        in_dims = []
        for k, x in enumerate(inputs):
            if not isinstance(x, torch.Tensor):
                in_dims.append(None)          # shared by every task
                continue
            if x.dim() == 0 or x.shape[0] != B:
                raise ValueError(
                    f"TaskVmap: the parameters of {type(self.module).__name__} are stacked for B={B} tasks but "
                    f"input {k} has shape {tuple(x.shape)}; every input's leading dim must be the task dim B "
                    "(task i's rows, e.g. an env batch [B, D] and its observations [B, D, obs])."
                )
            in_dims.append(0)
        module = self.module

        def one_task(params, *x):
            return torch.func.functional_call(module, params, x)

        return torch.vmap(one_task, in_dims=(0, *in_dims), randomness="different")(self._current(), *inputs)


#: distributions of :func:`make_actor` by name: (class, the network's output keys)
ACTOR_DISTRIBUTIONS: dict[str, tuple[type, list[str]]] = {
    "categorical": (InverseCDFCategorical, ["logits"]),
    "normal": (StreamNormal, ["loc", "scale"]),
    "tanh_normal": (StreamTanhNormal, ["loc", "scale"]),
}


def _as_module(net) -> nn.Module:
    """``net`` itself, or the module a Hydra node ``{_target_: ..., ...}`` describes."""
    if isinstance(net, nn.Module):
        return net
    if isinstance(net, Mapping) and "_target_" in net:
        from hydra.utils import instantiate

        return _as_module(instantiate(net))
    raise TypeError(f"make_actor's net must be an nn.Module (or a Hydra node with _target_ that builds one); got "
                    f"{type(net).__name__}.")


def _keys(keys) -> list:
    """Keys from Python or Hydra (``ListConfig``): strings, or nested keys as tuples."""
    if isinstance(keys, str):
        return [keys]
    return [k if isinstance(k, str) else tuple(k) for k in keys]


def _distribution(distribution) -> tuple[type, list[str] | None]:
    if isinstance(distribution, type):
        default = ["logits"] if issubclass(distribution, torch.distributions.Categorical) else None
        return distribution, default
    if isinstance(distribution, str) and distribution in ACTOR_DISTRIBUTIONS:
        cls, keys = ACTOR_DISTRIBUTIONS[distribution]
        return cls, list(keys)
    if isinstance(distribution, str) and "." in distribution:     # a class by its dotted path (from a config)
        from hydra.utils import get_class

        return _distribution(get_class(distribution))
    raise ValueError(f"distribution must be one of {sorted(ACTOR_DISTRIBUTIONS)}, a distribution class or its "
                     f"dotted path (Hydra: policy.distribution); got {distribution!r}.")


def _bounds(action_low, action_high, device) -> tuple[torch.Tensor, torch.Tensor]:
    def as_tensor(v):
        if not isinstance(v, torch.Tensor | float | int):
            v = list(v)                                            # ListConfig from Hydra
        return torch.as_tensor(v, dtype=torch.get_default_dtype(), device=device)

    low, high = as_tensor(action_low), as_tensor(action_high)
    if not bool((low < high).all()):
        raise ValueError(f"action_low must be < action_high in every action dim; got action_low={action_low}, "
                         f"action_high={action_high}.")
    return low, high


def make_actor(net: nn.Module, distribution: str | type = "categorical",
               in_keys: Sequence = ("observation",), out_keys: Sequence | None = None,
               action_low: float | Sequence[float] | torch.Tensor | None = None,
               action_high: float | Sequence[float] | torch.Tensor | None = None,
               distribution_kwargs: Mapping | None = None,
               device: str | torch.device | None = None) -> ProbabilisticActor:
    """Any network as a ``ProbabilisticActor`` π(a|s; θ) that accepts task-stacked parameters.

    The actor reads ``in_keys`` (``"observation"``), writes the network's outputs under ``out_keys`` and an
    action sampled from the distribution under ``"action"`` (``return_log_prob=False``: the losses re-score
    the stored actions with ``actor.get_dist(td).log_prob(td["action"])``, eq. 8-9). A network that does not
    set ``task_batched = True`` is wrapped in :class:`TaskVmap` first, so a ``[B]``-stacked θ swapped in with
    ``to_module`` runs task i's policy on row i of the batch.

    Args:
        net: the network, observation -> logits (``"categorical"``) or -> ``(loc, scale)`` (``"normal"``,
            ``"tanh_normal"``), e.g. ``nn.Sequential(nn.Linear(2, 64), nn.Tanh(), nn.Linear(64, 2),
            tensordict.nn.AddStateIndependentNormalScale(2))``. A module instantiated by Hydra, or a Hydra
            node with ``_target_`` that builds one.
        distribution: ``"categorical"`` (:class:`~memrl_trl.modules.distributions.InverseCDFCategorical` over
            ``"logits"``); ``"normal"`` (:class:`~memrl_trl.modules.distributions.StreamNormal`, TorchRL's
            ``IndependentNormal`` drawing from the task streams, over ``"loc"``/``"scale"``: log-prob and
            entropy summed over the action dim, entropy analytic; its defaults ``tanh_loc=False`` keep ``loc`` as
            the network gives it, and the env clips the action if it must); ``"tanh_normal"``
            (:class:`~memrl_trl.modules.distributions.StreamTanhNormal`, TorchRL's ``TanhNormal``, a Normal
            squashed into ``[action_low, action_high]``); or a distribution class (or its dotted path), built as
            ``cls(**{key: output}, **distribution_kwargs)``.
        in_keys: the keys the network reads.
        out_keys: the keys of the network's outputs, in the order it returns them; defaults to ``["logits"]``
            or ``["loc", "scale"]`` for the named distributions (and ``["logits"]`` for a ``Categorical``
            subclass), and other names are passed to those distributions' arguments in that order. Required
            for other classes, whose argument names they then are.
        action_low, action_high: the action bounds of ``"tanh_normal"`` (floats, or one value per action dim),
            required for it and placed on ``device``; not used by the other distributions.
        distribution_kwargs: extra keyword arguments of the distribution (they override the bounds).
        device: if given, the actor is moved there with ``.to(device)``.

    Returns:
        a ``ProbabilisticActor`` ``[TensorDictModule(net), ProbabilisticTensorDictModule]``.

    >>> from torch import nn
    >>> actor = make_actor(nn.Sequential(nn.Linear(2, 8), nn.Tanh(), nn.Linear(8, 5)))
    >>> sorted(actor.out_keys)
    ['action', 'logits']
    """
    net = _as_module(net)
    dist_cls, default_keys = _distribution(distribution)
    if out_keys is None:
        if default_keys is None:
            raise ValueError(f"make_actor needs out_keys (the names of the network's outputs, which are the "
                             f"arguments of {dist_cls.__name__}) for a distribution class other than the named ones "
                             f"{sorted(ACTOR_DISTRIBUTIONS)}.")
        out_keys = default_keys
    out_keys = _keys(out_keys)
    # the distribution's argument names: the named distributions' own, whatever the outputs are called
    dist_in_keys = dict(zip(default_keys, out_keys)) if default_keys and out_keys != default_keys \
        and len(out_keys) == len(default_keys) else out_keys
    kwargs = {}
    if issubclass(dist_cls, TanhNormal):
        if action_low is None or action_high is None:
            raise ValueError("distribution='tanh_normal' squashes actions into [action_low, action_high]: pass both "
                             "action_low and action_high (Hydra: policy.action_low / policy.action_high, e.g. from "
                             "the env's action spec), or use distribution='normal' and let the env clip.")
        kwargs["low"], kwargs["high"] = _bounds(action_low, action_high, device)
    elif action_low is not None or action_high is not None:
        log.debug("make_actor: action_low/action_high are used by tanh_normal only; %s ignores them.",
                  dist_cls.__name__)
    kwargs.update(dict(distribution_kwargs or {}))
    if not getattr(net, "task_batched", False):
        net = TaskVmap(net)
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=_keys(in_keys), out_keys=out_keys),
        in_keys=dist_in_keys,
        out_keys=["action"],
        distribution_class=dist_cls,
        distribution_kwargs=kwargs,
        return_log_prob=False,
    )
    return actor.to(device) if device is not None else actor
