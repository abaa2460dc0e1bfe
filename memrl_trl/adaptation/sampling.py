"""Trajectory batches for task-stacked policies: a TorchRL ``Collector`` by default, or a direct loop.

Both backends return the same ``[B, D, H]`` TensorDict (same keys, shapes, dtypes and dim names) and draw
the same random numbers in the same order, so from the same seeds they return *identical* batches (a test
checks this). ``backend="collector"`` is TorchRL's ``Collector`` — the reference, usable with any env and
policy. ``backend="direct"`` runs the same env dynamics and the same policy network and distribution on
plain tensors and builds the TensorDict once per batch; it skips the per-step TensorDict bookkeeping of
``EnvBase.step``, ``step_mdp`` and ``ProbabilisticActor`` (about 0.25 ms per step on a 2-core CPU, most of
the time of one meta-iteration at the paper's size; ``benchmarks/throughput.py``).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModule
from torch.distributions import Categorical
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType

from memrl_trl.modules.distributions import InverseCDFCategorical

__all__ = ["BACKENDS", "TrajectorySampler"]

BACKENDS = ("collector", "direct")


def _direct_parts(env, policy) -> tuple[torch.nn.Module, str, str, type, dict]:
    """The network, its in/out keys and the distribution of a ``make_policy``-style actor, or a clear error."""
    fix = ("backend='direct' runs policies built like memrl_trl.modules.make_policy (one TensorDictModule that maps "
           "the observation to categorical logits, then a categorical ProbabilisticActor) on envs with "
           "transition(observation, action, goal) and advance_reset_rng() methods, like GridNavigationEnv; use "
           "backend='collector' for other policies or envs.")
    if not all(callable(getattr(env, name, None)) for name in ("transition", "advance_reset_rng")) \
            or not hasattr(env, "horizon"):
        raise TypeError(f"{type(env).__name__} has no transition()/advance_reset_rng() methods. {fix}")
    inner = getattr(policy, "module", None)
    modules = list(inner) if isinstance(inner, torch.nn.ModuleList) else []
    if len(modules) != 2 or not isinstance(modules[0], TensorDictModule) \
            or not isinstance(modules[1], ProbabilisticTensorDictModule):
        raise TypeError(f"{type(policy).__name__} is not a [TensorDictModule, ProbabilisticModule] actor. {fix}")
    net_module, prob = modules
    dist_cls = prob.distribution_class
    if len(net_module.in_keys) != 1 or len(net_module.out_keys) != 1 or not issubclass(dist_cls, Categorical) \
            or list(prob.in_keys) != list(net_module.out_keys) or list(prob.out_keys) != ["action"] \
            or prob.return_log_prob or getattr(prob, "num_samples", None) \
            or getattr(prob, "_generator", None) is not None or getattr(prob, "_generator_key", None) is not None:
        raise TypeError(f"the actor's modules do not have the expected keys, distribution or sampling options. {fix}")
    dist_keys = list(getattr(prob, "dist_keys", ["logits"]))
    if dist_keys != ["logits"]:
        raise TypeError(f"the actor's distribution reads {dist_keys}, not ['logits']. {fix}")
    return net_module.module, net_module.in_keys[0], net_module.out_keys[0], dist_cls, dict(prob.distribution_kwargs)


class TrajectorySampler:
    """Collects one episode per sub-env of a ``[B, D]`` env, with per-task parameters θ ``[B]``.

    With ``backend="collector"`` (the default) a TorchRL ``Collector`` is built once with
    ``reset_at_each_iter=True`` and ``frames_per_batch = B·D·H``, so every batch is exactly one fresh episode
    per sub-env and picks up goals set since the last batch (the torchrl notes, §2.2). ``sample(theta)`` swaps
    the task-stacked parameters into the policy for the duration of the collection; the task-batched layers
    (``memrl_trl.modules``) apply task i's parameters to row i.

    Args:
        env: a :class:`~memrl_trl.envs.GridNavigationEnv` (or any fixed-horizon env with a ``[B, D]`` batch
            and ``horizon``/``set_task``; ``backend="direct"`` also needs its ``transition``).
        policy: the TorchRL policy whose parameters ``theta`` replaces.
        backend: ``"collector"`` or ``"direct"`` (see the module docstring): the same batches, the second
            without the per-step TensorDict machinery.
    """

    def __init__(self, env, policy, backend: str = "collector"):
        if backend not in BACKENDS:
            raise ValueError(f"sampler backend must be one of {BACKENDS}; got {backend!r}.")
        self.env, self.policy, self.backend = env, policy, backend
        self.collector = None
        if backend == "direct":
            self._net, self._obs_key, self._param_key, self._dist_cls, self._dist_kwargs = _direct_parts(env, policy)
            # InverseCDFCategorical(logits).sample() without building the object: the same draw, once per step
            fast = self._dist_cls is InverseCDFCategorical and not self._dist_kwargs
            self._draw = InverseCDFCategorical.sample_logits if fast else self._draw_generic
            # A Collector resets its env once when it is built; this backend consumes the env's generator (the
            # uniform start) the same way, which keeps it in step with the Collector's.
            env.advance_reset_rng()
            return
        self.collector = Collector(
            env, policy,
            frames_per_batch=env.batch_size.numel() * env.horizon,
            total_frames=-1,
            reset_at_each_iter=True,
            track_traj_ids=False,
            exploration_type=ExplorationType.RANDOM,
            # Keep the raw env: the MLP policy needs no InitTracker (see the torchrl notes, §2.4).
            auto_register_policy_transforms=False,
        )
        self._batches = iter(self.collector)

    @property
    def num_tasks(self) -> int:
        return self.env.batch_size[0]

    def set_tasks(self, goals: torch.Tensor) -> None:
        """Goals ``[B, 2]`` for the next batches."""
        self.env.set_task(goals)

    @torch.no_grad()
    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """A ``[B, D, H]`` batch of trajectories from π(·; θ_i) on task i (``params`` ``[B]`` or shared)."""
        draw = self._batches.__next__ if self.collector is not None else self._rollout
        if params is None:
            return draw()
        with params.detach().to_module(self.policy, preserve_module_state=False):
            return draw()

    def _rollout(self) -> TensorDictBase:
        """One episode per sub-env on plain tensors, in the Collector's order of random draws, as one TensorDict.

        Per step h: logits = net(s_h); a_h ~ π(·|s_h) by the actor's own distribution (one ``sample()``, as the
        ProbabilisticActor does under RANDOM exploration); (s_{h+1}, r_h) = env.transition(s_h, a_h, goal).
        """
        env, H = self.env, self.env.horizon
        bs = env.batch_size
        first = env._reset(None)                       # the env's own start state and task data
        obs, goal = first.get(self._obs_key), first.get(("task", "goal"))
        # θ is fixed for the whole episode: bind it into the network once rather than at every step
        net = self._net.frozen() if callable(getattr(self._net, "frozen", None)) else self._net
        draw, transition = self._draw, env.transition
        observations, actions, logits_, rewards = [obs], [], [], []
        for _ in range(H):
            logits = net(obs)
            action = draw(logits)
            obs, reward = transition(obs, action, goal)
            observations.append(obs)
            actions.append(action)
            logits_.append(logits)
            rewards.append(reward)
        # The Collector resets the env once more when the last step ends every episode; advance the env's
        # generator (the uniform start) as that reset does.
        env.advance_reset_rng()
        full = (*bs, H)
        dev = obs.device
        step = torch.arange(H + 1, device=dev).view(H + 1, 1).expand(*bs, H + 1, 1)
        done = step[..., 1:, :] >= H
        false = torch.zeros(*full, 1, dtype=torch.bool, device=dev)
        goal_h = goal.unsqueeze(-2).expand(*full, goal.shape[-1])
        nxt = TensorDict(
            {self._obs_key: torch.stack(observations[1:], dim=-2), "task": {"goal": goal_h.clone()},
             "step_count": step[..., 1:, :].clone(), "reward": torch.stack(rewards, dim=-2), "done": done,
             "terminated": false, "truncated": done.clone()},
            batch_size=full, device=dev,
        )
        out = TensorDict(
            {self._obs_key: torch.stack(observations[:-1], dim=-2), "task": {"goal": goal_h.clone()},
             "step_count": step[..., :-1, :].clone(), "done": false.clone(), "terminated": false.clone(),
             "truncated": false.clone(), "action": torch.stack(actions, dim=-1),
             self._param_key: torch.stack(logits_, dim=-2), "next": nxt},
            batch_size=full, device=dev,
        )
        # the Collector's batches carry no device and name the time dim; so do these
        out.clear_device_()
        out.names = [None] * len(bs) + ["time"]
        return out

    def _draw_generic(self, logits: torch.Tensor) -> torch.Tensor:
        """a ~ π(·|s) from the policy's own distribution class (its sample(), as under RANDOM exploration)."""
        return self._dist_cls(logits=logits, **self._dist_kwargs).sample()

    def close(self) -> None:
        if self.collector is not None:
            self.collector.shutdown()
