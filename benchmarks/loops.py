"""Two reference implementations of one MEMRL meta-iteration, for ``benchmarks/throughput.py``.

Both run exactly the project's algorithm (Algorithm 1 with the paper's estimator, eq. 8-9, and plain
proximal ascent): for every task i, K inner steps θ ← θ + β[∇J̃_i(D^k; θ) - λ(θ - w)] from θ⁰ = w, each on a
fresh batch D^k of D trajectories of H steps drawn from π(·; θ), then w ← w + α·mean_i λ(θ̃_i - w). The
policy is the same MLP (2 → width → ... → 5, tanh, inputs scaled by 1/size). They differ in how the work is
laid out:

* :class:`PerTaskGymLoop` — what meta-RL code built on gym environments does (learn2learn's and
  pytorch-maml-rl's examples): a Python loop over tasks, for each a ``gymnasium`` vector env of D copies of
  the task's env (``memrl_trl/GridNavigation-v0``), a torch policy with that task's parameters
  (``torch.func.functional_call``), ``torch.distributions.Categorical`` sampling, NumPy ↔ torch at every step.
* :class:`PureTorchMEMRL` — all B tasks at once like the project's pipeline, but as a minimal loop on plain
  tensors: no TorchRL, no TensorDict, no env or module classes. It is the floor the project's TorchRL
  pipeline is compared with. It computes the same floating-point operations as the project's direct sampler
  and draws the same random numbers in the same order, so from the same seed it reaches the same w (tests).

Parameters are lists ``[W1, b1, W2, b2, ...]`` (weights ``[out, in]``, or ``[B, out, in]`` per task) in the
order of the project's policy (:func:`policy_params`).
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import torch
from tensordict import TensorDict

from memrl_trl.envs import ACTIONS, ENV_ID

__all__ = ["PerTaskGymLoop", "PureTorchMEMRL", "as_tensordict", "load_policy_params", "policy_params"]


def policy_params(actor) -> list[torch.Tensor]:
    """The weights and biases of a :func:`~memrl_trl.modules.make_policy` actor, layer by layer (copies)."""
    net = actor.module[0].module
    return [t.detach().clone() for layer in net._linears for t in (layer.weight, layer.bias)]


def load_policy_params(actor, params: Sequence[torch.Tensor]) -> None:
    """Write ``policy_params``-ordered tensors back into the actor (to compare with the project's w)."""
    net = actor.module[0].module
    flat = [t for layer in net._linears for t in (layer.weight, layer.bias)]
    with torch.no_grad():
        for p, v in zip(flat, params):
            p.copy_(v)


def _discounted_reward_to_go(r: torch.Tensor, gamma: float) -> torch.Tensor:
    """R^h = Σ_{l≥h} γ^l r_l over the last dim (eq. 8; γ^l counted from the episode start)."""
    disc = gamma ** torch.arange(r.shape[-1], dtype=r.dtype, device=r.device)
    return (disc * r).flip(-1).cumsum(-1).flip(-1)


class PureTorchMEMRL:
    """MEMRL on plain tensors, all tasks at once (task-stacked weights ``[B, out, in]`` and batched GEMMs).

    Args:
        w: meta-parameters (``policy_params`` order, unstacked); updated in place by :meth:`step`.
        goals: ``[B, 2]`` goal cells.
        D, H, K: trajectories per task, horizon, inner steps.
        beta, lam, alpha, gamma: β, λ, α, γ of Algorithm 1.
        size: grid half-width; start: the start cell.
    """

    def __init__(self, w: Sequence[torch.Tensor], goals: torch.Tensor, D: int, H: int, K: int = 8,
                 beta: float = 0.02, lam: float = 2.0, alpha: float = 0.1, gamma: float = 0.99, size: int = 5,
                 start: Sequence[int] = (0, 0)):
        self.w = [p.detach().clone() for p in w]
        self.goals = goals.float()
        self.B, self.D, self.H, self.K = goals.shape[0], D, H, K
        self.beta, self.lam, self.alpha, self.gamma, self.size = beta, lam, alpha, gamma, float(size)
        dev = self.goals.device
        self.moves = ACTIONS.to(dev)
        self.start = torch.tensor(start, dtype=torch.float32, device=dev)

    def logits(self, theta: Sequence[torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        """The MLP on ``obs`` ``[B, N, 2]`` with task-stacked ``theta``: one batched GEMM per layer."""
        h = obs / self.size
        n = len(theta) // 2
        for j in range(n):
            h = torch.baddbmm(theta[2 * j + 1].unsqueeze(1), h, theta[2 * j].transpose(1, 2))
            if j < n - 1:
                h = torch.tanh(h)
        return h

    @torch.no_grad()
    def rollout(self, theta: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One episode per (task, trajectory): observations ``[B, D, H, 2]``, actions ``[B, D, H]``, rewards."""
        B, D, H = self.B, self.D, self.H
        obs = self.start.expand(B, D, 2)
        goal = self.goals.unsqueeze(1)
        all_obs, all_act, all_rew = [], [], []
        for _ in range(H):
            logits = self.logits(theta, obs)
            cdf = (logits - logits.amax(-1, keepdim=True)).exp().cumsum(-1)          # inverse-CDF sampling
            u = torch.rand(B, D, 1, device=obs.device) * cdf[..., -1:]
            a = (cdf <= u).sum(-1).clamp_max_(logits.shape[-1] - 1)
            all_obs.append(obs)
            obs = (obs + self.moves[a]).clamp_(-self.size, self.size)
            all_act.append(a)
            all_rew.append(torch.exp(-(obs - goal).abs().sum(-1)))
        return torch.stack(all_obs, 2), torch.stack(all_act, 2), torch.stack(all_rew, 2)

    def inner_step(self, theta: list[torch.Tensor], w: list[torch.Tensor], obs, act, rew) -> None:
        """θ ← θ + β[∇J̃(D; θ) - λ(θ - w)] for every task at once, in place (one backward pass)."""
        B, D, H = act.shape
        logits = self.logits(theta, obs.reshape(B, D * H, 2)).reshape(B, D, H, -1)
        m = logits.detach().amax(-1, keepdim=True)
        logp_all = logits - m - (logits - m).exp().sum(-1, keepdim=True).log()
        logp = logp_all.gather(-1, act.unsqueeze(-1)).squeeze(-1)
        surrogate = (logp * _discounted_reward_to_go(rew, self.gamma)).sum(-1).mean(-1)        # J̃_i, [B]
        prox = sum(((t - p) ** 2).flatten(1).sum(-1) for t, p in zip(theta, w))
        loss = (-surrogate + 0.5 * self.lam * prox).sum()                                       # -Σ_i F̃_i
        grads = torch.autograd.grad(loss, theta)
        with torch.no_grad():
            for t, g in zip(theta, grads):
                t.sub_(self.beta * g)

    def step(self) -> list[torch.Tensor]:
        """One meta-iteration; returns θ̃ ``[B, ...]`` and updates ``self.w`` in place."""
        w = [p.expand(self.B, *p.shape) for p in self.w]
        theta = [p.clone().requires_grad_(True) for p in w]
        for _ in range(self.K):
            self.inner_step(theta, w, *self.rollout(theta))
        with torch.no_grad():
            for p, t in zip(self.w, theta):
                p.add_(self.alpha * self.lam * (t - p).mean(0))
        return [t.detach() for t in theta]


class PerTaskGymLoop:
    """MEMRL as a per-task loop over gymnasium vector envs with a torch policy (learn2learn style).

    Args:
        actor: a :func:`~memrl_trl.modules.make_policy` actor whose network and initial weights are used.
        goals: ``[B, 2]`` goal cells; task i gets a ``SyncVectorEnv`` of D copies of its env.
        D, H, K, beta, lam, alpha, gamma, size, start: as for :class:`PureTorchMEMRL`.
        seed: seed of the vector envs' resets.
    """

    def __init__(self, actor, goals: torch.Tensor, D: int, H: int, K: int = 8, beta: float = 0.02,
                 lam: float = 2.0, alpha: float = 0.1, gamma: float = 0.99, size: int = 5,
                 start: Sequence[int] = (0, 0), seed: int = 0):
        self.net = actor.module[0].module
        self.names = [name for name, _ in self.net.named_parameters()]
        self.w = {n: p.detach().clone() for n, p in self.net.named_parameters()}
        self.D, self.H, self.K = D, H, K
        self.beta, self.lam, self.alpha, self.gamma = beta, lam, alpha, gamma
        self.envs = []
        for g in goals.int().tolist():
            fns = [lambda g=g: gymnasium.make(ENV_ID, goal=g, size=size, horizon=H, start=tuple(start))] * D
            self.envs.append(gymnasium.vector.SyncVectorEnv(fns))
        self.seed = seed

    def policy_logits(self, theta: dict[str, torch.Tensor], obs: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(self.net, theta, (obs,))

    @torch.no_grad()
    def rollout(self, i: int, theta: dict[str, torch.Tensor]):
        """One episode in each of task i's D envs: observations ``[D, H, 2]``, actions ``[D, H]``, rewards."""
        env = self.envs[i]
        obs, _ = env.reset(seed=self.seed)
        self.seed += 1
        all_obs, all_act, all_rew = [], [], []
        for _ in range(self.H):
            o = torch.as_tensor(obs, dtype=torch.float32)
            a = torch.distributions.Categorical(logits=self.policy_logits(theta, o)).sample()
            obs, r, _, _, _ = env.step(a.numpy())
            all_obs.append(o)
            all_act.append(a)
            all_rew.append(torch.as_tensor(r, dtype=torch.float32))
        return torch.stack(all_obs, 1), torch.stack(all_act, 1), torch.stack(all_rew, 1)

    def inner_step(self, theta: dict[str, torch.Tensor], obs, act, rew) -> dict[str, torch.Tensor]:
        """One task's θ + β[∇J̃(D; θ) - λ(θ - w)] (returns new leaf tensors that require grad)."""
        logp = torch.distributions.Categorical(logits=self.policy_logits(theta, obs)).log_prob(act)
        surrogate = (logp * _discounted_reward_to_go(rew, self.gamma)).sum(-1).mean()
        prox = sum(((theta[n] - self.w[n]) ** 2).sum() for n in self.names)
        grads = torch.autograd.grad(-surrogate + 0.5 * self.lam * prox, [theta[n] for n in self.names])
        return {n: (theta[n] - self.beta * g).detach().requires_grad_(True) for n, g in zip(self.names, grads)}

    def step(self) -> list[dict[str, torch.Tensor]]:
        """One meta-iteration, task by task; returns every θ̃_i and updates ``self.w`` in place."""
        thetas = []
        for i in range(len(self.envs)):
            theta = {n: p.clone().requires_grad_(True) for n, p in self.w.items()}
            for _ in range(self.K):
                theta = self.inner_step(theta, *self.rollout(i, theta))
            thetas.append({n: t.detach() for n, t in theta.items()})
        with torch.no_grad():
            for n, p in self.w.items():
                p.add_(self.alpha * self.lam * (torch.stack([t[n] for t in thetas]) - p).mean(0))
        return thetas

    def close(self) -> None:
        for env in self.envs:
            env.close()


def as_tensordict(params: Sequence[torch.Tensor], actor) -> TensorDict:
    """``policy_params``-ordered tensors as a TensorDict keyed like ``TensorDict.from_module(actor)``."""
    ref = TensorDict.from_module(actor)
    keys = [k for k in ref.keys(True, True)]
    net = actor.module[0].module
    order = {id(t): j for j, t in enumerate(t for layer in net._linears for t in (layer.weight, layer.bias))}
    out = TensorDict(batch_size=[])
    for k in keys:
        out.set(k, params[order[id(ref.get(k))]])
    return out
