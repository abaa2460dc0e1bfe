"""A user's own task family, outside the package: a cart on a rail that must run at a target velocity.

It is written against TorchRL's ``EnvBase`` and the task-family contract of ``memrl_trl.envs.family`` only; nothing
in memrl_trl knows it. It has no fast path (no ``transition``), so it runs through TorchRL's ``Collector``, and its
episodes end early when the cart leaves the rail, so the estimator's done masking matters.

Meta-train it with config alone (``examples/conf`` holds its env, task and policy configs)::

    python train.py --config-dir examples/conf experiment=none env=velocity tasks=velocity \\
        policy=plain_gaussian evaluator=sampled

(``experiment=none``: the groups' default options, without the default grid preset's choices.)

Task i: target velocity v*_i ∈ [-1, 1]. State (x, v), x_0 = 0, v_0 = 0; action a (a force, clipped to [-1, 1]);
v' = v + 0.1 a, x' = x + 0.1 v'; reward -|v' - v*_i| - 0.05 a²; the episode terminates when |x'| > 1.5 (the cart
leaves the rail) and is truncated at H.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class VelocityEnv(EnvBase):
    """Batch ``[num_tasks, num_trajectories]`` of carts; task parameter ``("task", "target_velocity")`` ``[1]``."""

    def __init__(self, num_tasks: int = 1, num_trajectories: int = 8, horizon: int = 40, rail: float = 1.5,
                 device: str = "cpu", seed: int | None = None):
        super().__init__(device=device, batch_size=torch.Size([num_tasks, num_trajectories]))
        self.horizon, self.rail = int(horizon), float(rail)
        bs = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*bs, 2)),
            task=Composite(target_velocity=Bounded(-1.0, 1.0, shape=(*bs, 1)), shape=bs),
            elapsed_steps=Bounded(0, self.horizon, shape=(*bs, 1), dtype=torch.int64),
            shape=bs,
        )
        self.action_spec = Bounded(-1.0, 1.0, shape=(*bs, 1))
        self.reward_spec = Unbounded(shape=(*bs, 1))
        flag = Categorical(2, shape=(*bs, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=bs)
        self.register_buffer("targets", torch.zeros(num_tasks, 1))
        self.set_seed(seed)

    def set_task(self, tasks: TensorDictBase) -> None:
        targets = torch.as_tensor(tasks["target_velocity"], dtype=torch.float32).reshape(-1, 1)
        if len(targets) != self.batch_size[0]:
            raise ValueError(f"set_task got {len(targets)} tasks for an env of {self.batch_size[0]}.")
        self.targets.copy_(targets)

    def get_task(self) -> TensorDictBase:
        return TensorDict(target_velocity=self.targets.clone(), batch_size=self.batch_size[:1])

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator()
        if seed is not None:
            self.rng.manual_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        bs = self.batch_size
        return TensorDict(
            observation=torch.zeros(*bs, 2),
            task=TensorDict(target_velocity=self.targets.unsqueeze(1).expand(*bs, 1).clone(), batch_size=bs),
            elapsed_steps=torch.zeros(*bs, 1, dtype=torch.int64),
            batch_size=bs,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = tensordict["action"].clamp(-1.0, 1.0)
        x, v = tensordict["observation"].unbind(-1)
        v = v + 0.1 * a[..., 0]
        x = x + 0.1 * v
        target = tensordict["task", "target_velocity"]
        reward = -(v.unsqueeze(-1) - target).abs() - 0.05 * a.pow(2)
        elapsed_steps = tensordict["elapsed_steps"] + 1
        terminated = (x.abs() > self.rail).unsqueeze(-1)
        truncated = elapsed_steps >= self.horizon
        return TensorDict(
            observation=torch.stack([x, v], -1),
            task=TensorDict(target_velocity=target, batch_size=tensordict.batch_size),
            elapsed_steps=elapsed_steps, reward=reward, terminated=terminated, truncated=truncated,
            done=terminated | truncated, batch_size=tensordict.batch_size,
        )
