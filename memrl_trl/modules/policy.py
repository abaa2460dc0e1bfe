"""The paper's policy: a 2-layer MLP with a softmax over the 5 moves, as a TorchRL ``ProbabilisticActor``.

The layers accept *task-stacked* parameters: when ``TensorDict.from_module(actor)`` is expanded to a batch
``[B]`` and swapped in with ``to_module``, each linear layer sees weights of shape ``[B, out, in]`` and applies
task i's weights to the inputs of task i (inputs ``[B, ...]``). One forward pass then runs B different
policies, with no ``vmap`` and no Python loop over tasks, and autograd returns per-task gradients in the
matching ``[B]`` slices. With ordinary (unstacked) parameters the layers are plain ``nn.Linear``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Categorical as CategoricalSpec
from torchrl.modules import ProbabilisticActor

from memrl_trl.modules.distributions import InverseCDFCategorical
from memrl_trl.modules.fast_tanh import FastTanh, fast_tanh

__all__ = ["DISTRIBUTIONS", "TaskBatchedLinear", "PolicyNetwork", "TabularSoftmaxNetwork", "make_policy",
           "make_tabular_policy", "stack_params"]

_ACTIVATIONS = {"tanh": nn.Tanh, "fast_tanh": FastTanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
_ACTIVATION_FNS = {"tanh": torch.tanh, "fast_tanh": fast_tanh, "relu": torch.relu, "elu": nn.functional.elu,
                   "silu": nn.functional.silu}


class TaskBatchedLinear(nn.Linear):
    """``nn.Linear`` whose weight may carry leading task dims: ``[*P, out, in]`` applied to inputs ``[*P, ..., in]``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.weight, self.bias
        p = w.dim() - 2
        if p == 0:
            return nn.functional.linear(x, w, b)
        lead = w.shape[:p]
        if x.shape[:p] != lead:
            raise ValueError(
                f"task-stacked parameters have task dims {tuple(lead)} but the input's leading dims are "
                f"{tuple(x.shape[:p])}; the input batch must start with the parameters' batch (e.g. env [B, D])."
            )
        # One batched GEMM per layer: flatten the task dims to one and the rest of the batch to rows, and
        # fuse the bias into it (baddbmm), which beats matmul + add at every size we run (benchmarks/).
        n = lead.numel()
        xf = x.reshape(n, -1, x.shape[-1])
        wt = w.reshape(n, w.shape[-2], w.shape[-1]).transpose(-1, -2)
        if b is None:
            y = torch.bmm(xf, wt)
        else:
            y = torch.baddbmm(b.reshape(n, 1, b.shape[-1]), xf, wt)
        return y.view(*x.shape[:-1], w.shape[-2])


class PolicyNetwork(nn.Module):
    """Logits of π(a|s; θ): the grid coordinates are scaled to [-1, 1], then ``depth`` hidden layers.

    Args:
        num_actions: number of discrete actions (5 on the grid).
        obs_scale: coordinates are divided by this (the grid half-width) so inputs lie in [-1, 1].
        hidden: width of each hidden layer.
        depth: number of hidden layers (the paper's MLP has 2).
        activation: ``tanh``, ``fast_tanh`` (tanh as 2σ(2x) − 1, faster where ``torch.tanh`` is slow; other
            floats, :mod:`memrl_trl.modules.fast_tanh`), ``relu``, ``elu`` or ``silu``.
        obs_dim: input size (2 for (x, y)).
    """

    #: applies task-stacked parameters itself (``make_actor`` does not wrap it in ``TaskVmap``)
    task_batched = True

    def __init__(self, num_actions: int = 5, obs_scale: float = 5.0, hidden: int = 64, depth: int = 2,
                 activation: str = "tanh", obs_dim: int = 2):
        super().__init__()
        if activation not in _ACTIVATIONS:
            raise ValueError(f"policy.activation must be one of {sorted(_ACTIVATIONS)}; got {activation!r}.")
        if hidden < 1 or depth < 1:
            raise ValueError(f"policy.hidden and policy.depth must be >= 1; got hidden={hidden}, depth={depth}.")
        self.obs_scale = float(obs_scale)
        sizes = [obs_dim] + [hidden] * depth
        layers: list[nn.Module] = []
        for n_in, n_out in zip(sizes[:-1], sizes[1:]):
            layers += [TaskBatchedLinear(n_in, n_out), _ACTIVATIONS[activation]()]
        layers.append(TaskBatchedLinear(sizes[-1], num_actions))
        self.net = nn.Sequential(*layers)
        self._activation = _ACTIVATION_FNS[activation]
        # plain list (not registered again): the same layer objects, so parameters swapped in by to_module show
        self._linears = [m for m in self.net if isinstance(m, TaskBatchedLinear)]

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if self._linears[0].weight.dim() != 3:
            return self.net(observation / self.obs_scale)
        # One task dim (the [B] stacks of the adaptation): the same layers' arithmetic as one fused batched-GEMM
        # chain, without the per-layer module calls and reshapes (a third of a policy step at the paper's size,
        # [2, 10]). The sub-layers' forward hooks, if anyone registers some, run only for unstacked parameters.
        return self.frozen()(observation)

    def frozen(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """``forward`` with the parameters in place now bound once, for loops that call it many times with the
        same θ (a rollout: H calls). Call it inside the ``to_module`` context that swaps θ in; ``forward`` of
        task-stacked parameters is this function built and called once.
        """
        w0 = self._linears[0].weight
        if w0.dim() != 3:
            return self.forward
        B = w0.shape[0]
        *hidden, (b_last, w_last) = [(m.bias.unsqueeze(1), m.weight.transpose(1, 2)) for m in self._linears]
        act, scale = self._activation, self.obs_scale

        def forward(observation: torch.Tensor) -> torch.Tensor:
            x = observation / scale
            if x.shape[0] != B:
                raise ValueError(f"task-stacked parameters have task dims {(B,)} but the input's leading dims are "
                                 f"{(x.shape[0],)}; the input batch must start with the parameters' batch.")
            h = x.reshape(B, -1, x.shape[-1])
            for b, wt in hidden:
                h = act(torch.baddbmm(b, h, wt))
            h = torch.baddbmm(b_last, h, w_last)
            return h.view(*x.shape[:-1], h.shape[-1])

        return forward


class TabularSoftmaxNetwork(nn.Module):
    """Logits of the tabular softmax policy π(a|s; θ) = softmax(θ[s, :]): one free logit per cell and action.

    Not the paper's policy; the parameterisation under which the paper's Assumption (J_i L-smooth, so that
    λ > L̂ makes every inner problem strongly concave) holds globally: softmax logits have bounded first and
    second derivatives, so ∇²J_i is bounded on all of θ-space, unlike the MLP, whose curvature grows as it
    sharpens. ``experiments/theorem1.py`` checks Theorem 1 with it.

    The table accepts task-stacked parameters like :class:`TaskBatchedLinear`: a table ``[B, S, A]`` answers
    the observations ``[B, ...]`` of task i from slice i.

    Args:
        size: grid half-width (cells ``{-size..size}²``, S = (2·size+1)²; the cell index is x-major, as in
            :class:`~memrl_trl.exact.TabularGrid`).
        num_actions: number of discrete actions.
        init_std: standard deviation of the initial logits (0: the uniform policy).
    """

    #: applies task-stacked parameters itself (``make_actor`` does not wrap it in ``TaskVmap``)
    task_batched = True

    def __init__(self, size: int = 5, num_actions: int = 5, init_std: float = 0.0):
        super().__init__()
        if size < 1 or size != int(size):
            raise ValueError(f"TabularSoftmaxNetwork needs an integer grid half-width size >= 1; got {size!r}.")
        if init_std < 0:
            raise ValueError(f"policy.init_std must be >= 0; got {init_std}.")
        self.size, self.side = int(size), 2 * int(size) + 1
        self.logits = nn.Parameter(init_std * torch.randn(self.side**2, num_actions))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        c = observation.round().long() + self.size
        if bool(((c < 0) | (c >= self.side)).any()):
            raise ValueError(f"observations must be cells of the {self.side}x{self.side} grid "
                             f"({{-{self.size}..{self.size}}}²); got values in "
                             f"[{observation.min().item()}, {observation.max().item()}].")
        idx = c[..., 0] * self.side + c[..., 1]                                   # [*batch]
        table = self.logits
        if table.dim() == 2:
            return table[idx]
        B = table.shape[0]
        if idx.shape[0] != B:
            raise ValueError(f"task-stacked parameters have task dims {(B,)} but the input's leading dims are "
                             f"{(idx.shape[0],)}; the input batch must start with the parameters' batch.")
        flat = idx.reshape(B, -1, 1).expand(-1, -1, table.shape[-1])
        return table.gather(1, flat).view(*idx.shape, table.shape[-1])


#: action distributions of the policy: the same categorical π, sampled differently (see modules/distributions.py)
DISTRIBUTIONS = {"inverse_cdf": InverseCDFCategorical, "torch": torch.distributions.Categorical}


def _seeded(seed: int | None, build: Callable[[], nn.Module]) -> nn.Module:
    """``build()`` under ``torch.manual_seed(seed)`` without disturbing the global generator afterwards."""
    if seed is None:
        return build()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build()


def _actor(net: nn.Module, num_actions: int, distribution: str, device) -> ProbabilisticActor:
    """``net`` (observation -> logits) as a categorical ``ProbabilisticActor`` on ``device``."""
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"policy.distribution must be one of {sorted(DISTRIBUTIONS)}; got {distribution!r}.")
    if device is not None:
        net = net.to(device)
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"],
        out_keys=["action"],
        spec=CategoricalSpec(num_actions, device=device),
        distribution_class=DISTRIBUTIONS[distribution],
        return_log_prob=False,
    )


def make_policy(num_actions: int = 5, obs_scale: float = 5.0, hidden: int = 64, depth: int = 2,
                activation: str = "tanh", seed: int | None = None, distribution: str = "inverse_cdf",
                device: str | torch.device | None = None, obs_dim: int = 2) -> ProbabilisticActor:
    """The paper's softmax MLP policy as a ``ProbabilisticActor`` (reads ``"observation"``, writes ``"action"``).

    Args:
        num_actions, obs_scale, hidden, depth, activation, obs_dim: see :class:`PolicyNetwork`.
        seed: if given, the initial weights are drawn from ``torch.manual_seed(seed)`` without
            disturbing the global generator's state afterwards.
        distribution: ``"inverse_cdf"`` (default) for :class:`~memrl_trl.modules.InverseCDFCategorical`, or
            ``"torch"`` for ``torch.distributions.Categorical``; both are the same softmax distribution π(·|s; θ),
            the first samples it several times faster.
        device: where the parameters live (the env's device); the weights are drawn on the CPU first, so a
            seed gives the same initial policy on every device.

    Returns:
        a ``ProbabilisticActor`` with a categorical distribution over ``"logits"``.

    >>> actor = make_policy(hidden=16)
    >>> sorted(actor.out_keys)
    ['action', 'logits']
    """
    net = _seeded(seed, lambda: PolicyNetwork(num_actions, obs_scale, hidden, depth, activation, obs_dim))
    return _actor(net, num_actions, distribution, device)


def make_tabular_policy(num_actions: int = 5, obs_scale: float = 5.0, init_std: float = 0.0,
                        seed: int | None = None, distribution: str = "inverse_cdf",
                        device: str | torch.device | None = None) -> ProbabilisticActor:
    """The tabular softmax policy (:class:`TabularSoftmaxNetwork`) as a ``ProbabilisticActor``.

    Takes the same arguments as :func:`make_policy` where they apply (``policy=tabular`` in the config);
    ``obs_scale`` is the grid half-width, which the trainer passes to both.

    >>> actor = make_tabular_policy(obs_scale=5)
    >>> next(actor.parameters()).shape
    torch.Size([121, 5])
    """
    if obs_scale != int(obs_scale):
        raise ValueError(f"the tabular policy needs an integer grid half-width as obs_scale; got {obs_scale}.")
    net = _seeded(seed, lambda: TabularSoftmaxNetwork(int(obs_scale), num_actions, init_std))
    return _actor(net, num_actions, distribution, device)


def stack_params(params: TensorDictBase, num_tasks: int) -> TensorDictBase:
    """B independent copies of ``params`` as a ``[num_tasks]`` TensorDict (the θ⁰ = w of every task)."""
    return params.detach().expand(num_tasks).clone()
