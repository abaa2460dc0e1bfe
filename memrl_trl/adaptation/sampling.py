"""Trajectory batches for task-stacked policies: a TorchRL ``Collector`` by default, or a direct loop.

Both backends return the same ``[B, D, H]`` TensorDict (same keys, shapes, dtypes and dim names) and draw
the same random numbers in the same order, so from the same seeds they return *identical* batches (a test
checks this). ``backend="collector"`` is TorchRL's ``Collector`` — the reference, usable with any env and
policy. ``backend="direct"`` runs the same env dynamics and the same policy network and distribution on
plain tensors and builds the TensorDict once per batch; it skips the per-step TensorDict bookkeeping of
``EnvBase.step``, ``step_mdp`` and ``ProbabilisticActor``, which at the paper's small sizes cost more than the
arithmetic (``benchmarks/throughput.py`` times both).

On a ``TransformedEnv`` (an env option's ``transforms:``) the Collector runs every transform; the direct loop
applies the ones it reproduces value for value and refuses any other by name
(:class:`~memrl_trl.envs.transforms.DirectTransforms`), so the two still return the same batches.

With ``streams`` (a :class:`~memrl_trl.streams.TaskStreams`, which the trainer always gives its training
sampler), every batch is drawn inside :func:`memrl_trl.streams.active`: task i's actions and resets come from task
slot i's stream, in both backends, so a task's trajectories are the same whichever tasks are sampled beside it.
"""

from __future__ import annotations

import logging

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictModule, TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from memrl_trl import streams as task_streams
from memrl_trl.adaptation.source import SampledSource
from memrl_trl.envs.family import SupportsDirectStepping
from memrl_trl.envs.transforms import DirectTransforms
from memrl_trl.modules.distributions import InverseCDFCategorical, StreamNormal, normal_sample

__all__ = ["BACKENDS", "TrajectorySampler", "choose_backend"]

#: the sampler backends; ``"auto"`` resolves to one of the first two (:func:`choose_backend`)
BACKENDS = ("collector", "direct", "auto")

log = logging.getLogger(__name__)


def _direct_parts(env, policy) -> tuple[torch.nn.Module, str, list, dict, type, dict]:
    """The network, its keys and the distribution of a ``[TensorDictModule, ProbabilisticModule]`` actor."""
    fix = ("backend='direct' runs actors made of one TensorDictModule (observation -> distribution parameters) and "
           "one ProbabilisticModule (e.g. memrl_trl.modules.make_policy, make_gaussian_policy or make_actor) on envs "
           "with transition(observation, action, **task) and advance_reset_rng() methods, like GridNavigationEnv "
           "and PointNavigationEnv; use backend='collector' (sampler_backend=collector) for other policies or envs.")
    if not isinstance(env, SupportsDirectStepping):
        raise TypeError(f"{type(env).__name__} has no transition()/advance_reset_rng() methods "
                        f"(memrl_trl.envs.family.SupportsDirectStepping). {fix}")
    inner = getattr(policy, "module", None)
    modules = list(inner) if isinstance(inner, torch.nn.ModuleList) else []
    if len(modules) != 2 or not isinstance(modules[0], TensorDictModule) \
            or not isinstance(modules[1], ProbabilisticTensorDictModule):
        raise TypeError(f"{type(policy).__name__} is not a [TensorDictModule, ProbabilisticModule] actor. {fix}")
    net_module, prob = modules
    out_keys = list(net_module.out_keys)
    if len(net_module.in_keys) != 1 or list(prob.out_keys) != ["action"] or prob.return_log_prob \
            or getattr(prob, "num_samples", None) or getattr(prob, "_generator", None) is not None \
            or getattr(prob, "_generator_key", None) is not None or not set(prob.in_keys) <= set(out_keys):
        raise TypeError(f"the actor's modules do not have the expected keys, distribution or sampling options. {fix}")
    # distribution argument -> position in the network's outputs
    dist_args = {dk: out_keys.index(ik) for dk, ik in zip(prob.dist_keys, prob.in_keys)}
    return (net_module.module, net_module.in_keys[0], out_keys, dist_args, prob.distribution_class,
            dict(prob.distribution_kwargs))


def choose_backend(env, policy) -> tuple[str, str]:
    """What ``sampler_backend=auto`` runs for ``env`` and ``policy``: ``("direct" or "collector", why)``.

    ``"direct"`` where it gives the Collector's batches without its per-step cost: an env with the direct-stepping
    hooks (:class:`~memrl_trl.envs.family.SupportsDirectStepping`) and no TorchRL transforms (a ``TransformedEnv``
    changes what ``transition`` would return), and one of the library's own policies (a network of
    :mod:`memrl_trl.modules` that applies task-stacked parameters itself, in a ``[TensorDictModule,
    ProbabilisticModule]`` actor the direct loop can run). Anything else goes to TorchRL's ``Collector``, which runs
    every env and policy. One rule per line, so a new kind of env or policy adds one ``if``.
    """
    from torchrl.envs import TransformedEnv

    if isinstance(env, TransformedEnv):
        return "collector", f"the env has TorchRL transforms ({type(env.transform).__name__})"
    if not isinstance(env, SupportsDirectStepping):
        return "collector", f"{type(env).__name__} has no direct-stepping hooks (transition, advance_reset_rng)"
    try:
        net = _direct_parts(env, policy)[0]
    except TypeError:
        return "collector", f"the policy ({type(policy).__name__}) is not one the direct loop runs"
    if not (getattr(net, "task_batched", False) and type(net).__module__.startswith("memrl_trl.modules")) \
            or type(net).__name__ == "TaskVmap":
        return "collector", f"the policy's network ({type(_unwrap(net)).__name__}) is not one of the library's own"
    return "direct", f"{type(env).__name__} steps directly and the policy is the library's {type(net).__name__}"


def _unwrap(net: torch.nn.Module) -> torch.nn.Module:
    """The user's module inside a :class:`~memrl_trl.modules.TaskVmap` (for messages)."""
    return getattr(net, "module", net) if type(net).__name__ == "TaskVmap" else net


class TrajectorySampler(SampledSource):
    """Collects one episode per sub-env of a ``[B, D]`` env, with per-task parameters θ ``[B]``.

    An objective source (:mod:`memrl_trl.adaptation.source`): ``estimate(objective, θ)`` evaluates an
    algorithm's objective on a fresh batch ``sample(θ)``, the sampled estimator of eq. 8-9.

    With ``backend="collector"`` (the default) a TorchRL ``Collector`` is built once with
    ``reset_at_each_iter=True`` and ``frames_per_batch = B·D·H``, so every batch is exactly one fresh episode
    per sub-env and picks up goals set since the last batch (a collector carries its last tensordict over to the
    next batch, so without the reset a new goal would only take effect after the next reset). ``sample(theta)`` swaps
    the task-stacked parameters into the policy for the duration of the collection; the task-batched layers
    (``memrl_trl.modules``) apply task i's parameters to row i.

    Args:
        env: an env of a task family (``memrl_trl.envs.family``): a ``[B, D]`` batch, ``horizon`` and
            ``set_task``; ``backend="direct"`` also needs its ``transition`` and ``advance_reset_rng``.
        policy: the TorchRL policy whose parameters ``theta`` replaces.
        backend: ``"collector"`` or ``"direct"`` (see the module docstring): the same batches, the second
            without the per-step TensorDict machinery; ``"auto"``: direct where :func:`choose_backend` allows it.
        streams: per-task random streams with one slot per task of ``env`` (:mod:`memrl_trl.streams`), active
            around every batch; their owner calls ``streams.begin(...)`` to key them. ``None``: torch's generators.
    """

    def __init__(self, env, policy, backend: str = "collector", streams: task_streams.TaskStreams | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"sampler backend must be one of {BACKENDS}; got {backend!r}.")
        if streams is not None and streams.num_slots != env.batch_size[0]:
            raise ValueError(f"the sampler's task streams have {streams.num_slots} slots but its env runs "
                             f"{env.batch_size[0]} tasks; give one stream slot per task.")
        if backend == "auto":
            backend, why = choose_backend(env, policy)
            log.debug("sampler_backend=auto: %s (%s)", backend, why)
        self.env, self.policy, self.backend, self.streams = env, policy, backend, streams
        self.collector = None
        if backend == "direct":
            # A TransformedEnv's family env steps on plain tensors; its transforms are applied here, value for
            # value as TransformedEnv.step applies them, or refused by name (memrl_trl.envs.transforms)
            self._base = env.base_env if isinstance(env, TransformedEnv) else env
            (self._net, self._obs_key, self._out_keys, self._dist_args, self._dist_cls,
             self._dist_kwargs) = _direct_parts(self._base, policy)
            self._transforms = (DirectTransforms(env.transform, self._obs_key) if isinstance(env, TransformedEnv)
                                else None)
            self._state_keys = tuple(getattr(self._base, "state_keys", ()))
            # InverseCDFCategorical(logits).sample() without building the object: the same draw, once per step
            plain = not self._dist_kwargs
            if plain and self._dist_cls is InverseCDFCategorical and list(self._dist_args) == ["logits"]:
                self._draw = self._draw_logits
            elif plain and self._dist_cls is StreamNormal and set(self._dist_args) == {"loc", "scale"}:
                self._draw = self._draw_normal
            else:
                self._draw = self._draw_generic
            # A Collector resets its env once when it is built; this backend consumes the env's generator (the
            # uniform start) the same way, which keeps it in step with the Collector's.
            self._base.advance_reset_rng()
            return
        self.collector = Collector(
            env, policy,
            frames_per_batch=env.batch_size.numel() * env.horizon,
            total_frames=-1,
            reset_at_each_iter=True,
            track_traj_ids=False,
            exploration_type=ExplorationType.RANDOM,
            # Keep the raw env: the MLP policy needs no InitTracker, which TorchRL 0.15 asks for (a FutureWarning) on
            # every env without an "is_init" key, and would add as a TransformedEnv from 0.16 on.
            auto_register_policy_transforms=False,
        )
        self._batches = iter(self.collector)

    @property
    def num_tasks(self) -> int:
        return self.env.batch_size[0]

    def set_tasks(self, tasks: TensorDictBase) -> None:
        """Task parameters ``[B]`` (the env's ``set_task``) for the next batches."""
        self.env.set_task(tasks)

    @torch.no_grad()
    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        """A ``[B, D, H]`` batch of trajectories from π(·; θ_i) on task i (``params`` ``[B]`` or shared)."""
        draw = self._batches.__next__ if self.collector is not None else self._rollout
        with task_streams.active(self.streams):
            if params is None:
                return draw()
            with params.detach().to_module(self.policy, preserve_module_state=False):
                return draw()


    def _rollout(self) -> TensorDictBase:
        """One episode per sub-env on plain tensors, in the Collector's order of random draws, as one TensorDict.

        Per step h: outputs = net(s_h); a_h ~ π(·|s_h) by the actor's own distribution (one ``sample()``, as the
        ProbabilisticActor does under RANDOM exploration); (s_{h+1}, r_h, terminated_h) = env.transition(s_h, a_h,
        **task). A sub-env whose episode ends before H restarts from the env's reset state, as a Collector's
        auto-reset does (the estimator masks those steps, :func:`~memrl_trl.objectives.valid_mask`).
        """
        env, H = self._base, self._base.horizon
        bs = env.batch_size
        policy_input = self._transforms.observation if self._transforms is not None else None
        first = env._reset(None)                       # the env's own start state and task data
        obs = first.get(self._obs_key)
        task = dict(first.get("task").items())          # the task fields, passed to transition by name
        # θ is fixed for the whole episode: bind it into the network once rather than at every step
        net = self._net.frozen() if callable(getattr(self._net, "frozen", None)) else self._net
        draw, transition, dev = self._draw, env.transition, obs.device
        step = torch.zeros(*bs, 1, dtype=torch.long, device=dev)
        observations, next_observations, actions, rewards, terminals, steps = [], [], [], [], [], []
        outputs: list[list[torch.Tensor]] = [[] for _ in self._out_keys]
        for h in range(H):
            out = net(obs if policy_input is None else policy_input(obs))
            out = out if isinstance(out, tuple) else (out,)
            action = draw(out)
            nxt, reward, terminated = transition(obs, action, **task)
            observations.append(obs)
            steps.append(step)
            for store, o in zip(outputs, out):
                store.append(o)
            actions.append(action)
            rewards.append(reward)
            next_observations.append(nxt)
            step = step + 1
            done = step >= H
            if terminated is not None:
                terminals.append(terminated)
                done = done | terminated
            if h == H - 1:
                # The Collector resets what the last step ended (every sub-env when the horizon is reached);
                # advance the env's generator (the uniform start) as that reset does.
                if bool(done.any()):
                    env.advance_reset_rng()
            elif terminated is not None and bool(done.any()):
                restart = env._reset(None)              # a partial reset: the env's start state where done
                obs = torch.where(done, restart.get(self._obs_key), nxt)
                step = torch.where(done, torch.zeros_like(step), step)
            else:
                obs = nxt
        full, t = (*bs, H), len(bs)      # t: the time dim, after the batch dims
        step = torch.stack(steps, dim=t)
        next_step = step + 1
        truncated = next_step >= H
        terminated = (torch.stack(terminals, dim=t) if terminals
                      else torch.zeros(*full, 1, dtype=torch.bool, device=dev))
        false = torch.zeros(*full, 1, dtype=torch.bool, device=dev)
        task_h = {k: v.unsqueeze(t).expand(*bs, H, *v.shape[t:]) for k, v in task.items()}
        next_obs, obs = torch.stack(next_observations, dim=t), torch.stack(observations, dim=t)
        nxt = TensorDict(
            {self._obs_key: next_obs, **{k: next_obs.clone() for k in self._state_keys},
             "task": {k: v.clone() for k, v in task_h.items()},
             "elapsed_steps": next_step, "reward": torch.stack(rewards, dim=t), "done": terminated | truncated,
             "terminated": terminated, "truncated": truncated},
            batch_size=full, device=dev,
        )
        out = TensorDict(
            {self._obs_key: obs, **{k: obs.clone() for k in self._state_keys},
             "task": {k: v.clone() for k, v in task_h.items()},
             "elapsed_steps": step, "done": false.clone(), "terminated": false.clone(),
             "truncated": false.clone(), "action": torch.stack(actions, dim=t),
             **{key: torch.stack(store, dim=t) for key, store in zip(self._out_keys, outputs)}, "next": nxt},
            batch_size=full, device=dev,
        )
        if self._transforms is not None:
            self._transforms.apply(out)
        # the Collector's batches carry no device and name the time dim; so do these
        out.clear_device_()
        out.names = [None] * len(bs) + ["time"]
        return out

    def _draw_logits(self, outputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return InverseCDFCategorical.sample_logits(outputs[0])

    def _draw_normal(self, outputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """``StreamNormal(loc, scale).sample()`` without building the object: the same draw
        (:func:`~memrl_trl.modules.distributions.normal_sample`; about 50 µs a step less at 20 × 20 sub-envs)."""
        return normal_sample(outputs[self._dist_args["loc"]], outputs[self._dist_args["scale"]])

    def _draw_generic(self, outputs: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """a ~ π(·|s) from the policy's own distribution class (its sample(), as under RANDOM exploration)."""
        kwargs = {name: outputs[i] for name, i in self._dist_args.items()}
        return self._dist_cls(**kwargs, **self._dist_kwargs).sample()

    def close(self) -> None:
        if self.collector is not None:
            self.collector.shutdown()
