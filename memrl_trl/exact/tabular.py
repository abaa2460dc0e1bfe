"""Exact dynamic programming on the navigation grid.

The grid is small (121 states, 5 actions) and its dynamics are deterministic, so the value of a policy is
computable in closed form by propagating the state distribution for H steps:

    d_0 = start distribution,   d_{h+1}(s') = Σ_{s,a} d_h(s) π(a|s) 1[s' = f(s, a)],
    J_i(θ) = Σ_{h<H} γ^h Σ_{s,a} d_h(s) π(a|s; θ) r_i(s, a),

which is the value J_i of Section II (the quantity the paper's estimator, eq. 8-9, estimates). Because every
operation is differentiable, ``torch.autograd`` gives the exact ∇J_i(θ). Finite-horizon value iteration gives
the optimal value J*_i, used to normalise returns (normalized return = J_i(θ) / J*_i).

All functions take any leading batch of tasks: ``probs`` is ``[*T, S, A]`` (stationary) or ``[*T, H, S, A]``
(one policy per time step) and ``goals`` is ``[*T, 2]``, or the task TensorDict ``[*T]`` itself (its ``"goal"``
field), which is how the evaluators pass tasks: they never name a family's fields
(:class:`~memrl_trl.envs.family.TabularModel`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from memrl_trl.envs.grid_actions import ACTIONS

__all__ = ["TabularGrid"]


class TabularGrid:
    """Tabular model of :class:`~memrl_trl.envs.GridNavigationEnv` for exact evaluation.

    Args:
        size: grid half-width (cells ``{-size..size}²``).
        horizon: H.
        gamma: discount γ.
        start: ``"uniform"`` or an ``(x, y)`` start cell, as in the env.

    Attributes:
        states: ``[S, 2]`` float32 coordinates of every cell (S = (2·size+1)²).
        next_state: ``[S, A]`` index of f(s, a), border moves kept on the border.
        start_dist: ``[S]`` the start distribution d_0.
    """

    def __init__(self, size: int = 5, horizon: int = 20, gamma: float = 0.99, start="uniform"):
        self.size, self.horizon, self.gamma = int(size), int(horizon), float(gamma)
        r = torch.arange(-self.size, self.size + 1, dtype=torch.float32)
        self.states = torch.cartesian_prod(r, r)                              # [S, 2], x-major
        nxt = (self.states[:, None, :] + ACTIONS[None]).clamp(-self.size, self.size)   # [S, A, 2]
        self.next_coords = nxt
        self.next_state = self.index(nxt)
        S = len(self.states)
        if isinstance(start, str):
            if start != "uniform":
                raise ValueError(f"start must be 'uniform' or an (x, y) cell; got {start!r}.")
            self.start_dist = torch.full((S,), 1.0 / S)
        else:
            self.start_dist = torch.zeros(S)
            self.start_dist[self.index(torch.tensor(list(start), dtype=torch.float32))] = 1.0
        self.discounts = self.gamma ** torch.arange(self.horizon, dtype=torch.float32)

    @classmethod
    def from_env(cls, env, gamma: float) -> TabularGrid:
        """The tabular model of a :class:`GridNavigationEnv` (same size, horizon and start)."""
        return cls(size=env.size, horizon=env.horizon, gamma=gamma, start=env.start)

    def oracle(self, policy, sampler=None, num_tasks: int | None = None):
        """The exact-gradient oracle of this model (``exact=true``), standing in for ``sampler``."""
        from memrl_trl.exact.oracle import ExactOracle

        return ExactOracle(self, policy, sampler, num_tasks)

    @property
    def num_states(self) -> int:
        return len(self.states)

    def index(self, coords: torch.Tensor) -> torch.Tensor:
        """State index of integer coordinates ``[..., 2]``."""
        c = coords.round().long() + self.size
        return c[..., 0] * (2 * self.size + 1) + c[..., 1]

    @staticmethod
    def goals_of(tasks: TensorDictBase | torch.Tensor) -> torch.Tensor:
        """The goals ``[*T, 2]`` of a task TensorDict ``[*T]`` (its ``"goal"`` field), or ``tasks`` as they are."""
        return tasks.get("goal") if isinstance(tasks, TensorDictBase) else tasks

    def rewards(self, goals: torch.Tensor | TensorDictBase) -> torch.Tensor:
        """r_i(s, a) = exp(-‖f(s, a) - goal_i‖₁) for goals ``[*T, 2]`` (or tasks ``[*T]``): ``[*T, S, A]``."""
        g = torch.as_tensor(self.goals_of(goals), dtype=torch.float32).to(self.next_coords.device)
        return torch.exp(-(self.next_coords - g[..., None, None, :]).abs().sum(-1))

    def policy_probs(self, actor, params: TensorDictBase | None = None) -> torch.Tensor:
        """π(·|s; θ) at every state: ``[S, A]``, or ``[B, S, A]`` for task-stacked params ``[B]``.

        The policy runs where its parameters live (e.g. a GPU); the probabilities come back to the CPU, where
        this small DP runs, through a differentiable copy, so exact gradients still reach θ.
        """
        source = params.values(True, True) if params is not None else actor.parameters()
        device = next(iter(source), self.states).device
        obs = self.states.to(device)
        if params is not None and params.batch_size:
            obs = obs.expand(*params.batch_size, *obs.shape)
        td = TensorDict(observation=obs, batch_size=obs.shape[:-1])
        if params is None:
            return actor.get_dist(td).probs.to(self.states.device)
        with params.to_module(actor, preserve_module_state=False):
            return actor.get_dist(td).probs.to(self.states.device)

    def _state_distributions(self, probs: torch.Tensor, batch: torch.Size, time_dependent: bool):
        """Yield (h, d_h ``[*batch, S]``, d_h(s)π_h(a|s) ``[*batch, S, A]``) for h < H: the state distribution of
        step h and the joint of (s_h, a_h), propagated as d_{h+1}(s') = Σ_{s,a} d_h(s) π(a|s) 1[s' = f(s, a)]."""
        d = self.start_dist.expand(*batch, self.num_states)
        flat_next = self.next_state.reshape(-1)
        for h in range(self.horizon):
            pi = probs[..., h, :, :] if time_dependent else probs
            joint = d.unsqueeze(-1) * pi
            yield h, d, joint
            d = torch.zeros_like(d).index_add_(-1, flat_next, joint.reshape(*batch, -1))

    def expected_return(self, probs: torch.Tensor, goals: torch.Tensor | TensorDictBase,
                        time_dependent: bool = False) -> torch.Tensor:
        """Exact J_i = E[Σ_{h<H} γ^h r_i(s_h, a_h)], differentiable in ``probs``: shape ``[*T]``.

        Args:
            probs: π(a|s), ``[*T, S, A]``; or ``[*T, H, S, A]`` with ``time_dependent=True``.
            goals: ``[*T, 2]`` (broadcast against the leading dims of ``probs``), or tasks ``[*T]``.
        """
        rew = self.rewards(goals)
        batch = torch.broadcast_shapes(probs.shape[:-3] if time_dependent else probs.shape[:-2], rew.shape[:-2])
        J = torch.zeros(batch)
        for h, _, joint in self._state_distributions(probs, batch, time_dependent):
            J = J + self.discounts[h] * (joint * rew).sum((-2, -1))
        return J

    def occupancy(self, probs: torch.Tensor) -> torch.Tensor:
        """Discounted state occupancy Σ_{h<H} γ^h d_h(s) of a stationary policy ``probs`` ``[*T, S, A]``: ``[*T, S]``.

        Σ_s occupancy(s) Σ_a π(a|s) r(s, a) is J; divide by its sum for a distribution over states.
        """
        occ = torch.zeros(*probs.shape[:-2], self.num_states)
        for h, d, _ in self._state_distributions(probs, probs.shape[:-2], False):
            occ = occ + self.discounts[h] * d
        return occ

    def value_iteration(self, goals: torch.Tensor | TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Finite-horizon value iteration V_h(s) = max_a r(s,a) + γ V_{h+1}(f(s,a)), V_H = 0.

        Returns:
            ``(J_star [*T], greedy [*T, H, S])``: the optimal value Σ_s d_0(s) V_0(s) (the discount γ^h of
            the objective factors out of the recursion), and a time-dependent optimal action per state.
        """
        rew = self.rewards(goals)
        V = torch.zeros(rew.shape[:-1])
        greedy = []
        for _ in range(self.horizon):
            Q = rew + self.gamma * V[..., self.next_state]                 # [*T, S, A]
            V, a = Q.max(-1)
            greedy.append(a)
        greedy = torch.stack(greedy[::-1], dim=-2)                          # [*T, H, S], h = 0 first
        return (V * self.start_dist).sum(-1), greedy

    def optimal_return(self, goals: torch.Tensor | TensorDictBase) -> torch.Tensor:
        """J*_i for goals ``[*T, 2]`` (or tasks ``[*T]``)."""
        return self.value_iteration(goals)[0]

    def greedy_path(self, probs: torch.Tensor, start=None) -> torch.Tensor:
        """The H+1 cells visited by the greedy (argmax) policy of ``probs`` ``[S, A]`` from ``start``."""
        if start is None:
            start = self.states[self.start_dist.argmax()]
        s = self.index(torch.as_tensor(start, dtype=torch.float32))
        path = [s]
        actions = probs.argmax(-1)
        for _ in range(self.horizon):
            s = self.next_state[s, actions[s]]
            path.append(s)
        return self.states[torch.stack(path)]
