"""TorchRL transforms on a task family's env: the wrapper the trainer builds, and the direct sampler's share of them.

An env option's ``transforms:`` list (``conf/env/<name>.yaml``, or ``+env.transforms=[...]`` on the command line)
names TorchRL transforms (``_target_: torchrl.envs.StepCounter`` ...). The trainer builds every env of a run, the
training and the evaluation env alike, as :func:`transformed_family_env` of the family's env and those
transforms. The families keep their state outside ``"observation"`` (the grid and the point: ``"position"``; the
MuJoCo families: inside the simulator), so an observation transform changes what the policy sees, never the
dynamics.

The direct sampler (``sampler_backend=direct``) has no ``EnvBase.step`` to run transforms in. It applies the
subset that :class:`DirectTransforms` reproduces value for value (``DoubleToFloat``, ``ObservationNorm`` with
fixed ``loc``/``scale``, ``RewardScaling``: functions of one step; ``StepCounter`` without ``max_steps`` and
``RewardSum``: sums over the episode), and refuses any other with a message that names it and says to use
``sampler_backend=collector``: it never drops one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    ObservationNorm,
    RewardScaling,
    RewardSum,
    StepCounter,
    Transform,
    TransformedEnv,
)

__all__ = ["DIRECT_TRANSFORMS", "DirectTransforms", "FamilyTransformedEnv", "changed_keys", "flat_transforms",
           "transformed_family_env"]

#: the transforms the direct sampler applies, with the same keys and values as a Collector's
DIRECT_TRANSFORMS = (DoubleToFloat, ObservationNorm, RewardScaling, StepCounter, RewardSum)
#: those among them that are functions of one step's values (``_call`` on the root and on ``"next"``)
_PER_STEP = (DoubleToFloat, ObservationNorm, RewardScaling)


def flat_transforms(transform: Transform) -> list[Transform]:
    """The transforms of ``transform`` in the order they run (nested ``Compose`` flattened)."""
    if isinstance(transform, Compose):
        return [t for inner in transform.transforms for t in flat_transforms(inner)]
    return [transform]


def _keys(keys) -> list:
    return list(keys or [])


def changed_keys(transform: Transform) -> set:
    """The keys whose values ``transform`` (or any of a ``Compose``'s) rewrites in place: its in-keys that are
    also its out-keys, forward and inverse. A transform that writes new keys (``StepCounter``, ``RewardSum``)
    changes none."""
    out = set()
    for t in flat_transforms(transform):
        out |= set(_keys(t.in_keys)) & set(_keys(t.out_keys))
        out |= set(_keys(getattr(t, "in_keys_inv", None))) & set(_keys(getattr(t, "out_keys_inv", None)))
    return out


class FamilyTransformedEnv(TransformedEnv):
    """A ``TransformedEnv`` of a task family's env. Everything but one capability reaches the family's env
    unchanged (``set_task``, ``horizon``, ``rng``, ... through ``TransformedEnv``'s attribute lookup): its exact
    model (``exact_model``, ``evaluator=exact``, ``exact=true``) computes J_i from the family's own observation and
    reward, so where a transform rewrites either, asking for it raises, naming the transform."""

    def __getattr__(self, attr: str):
        if attr == "exact_model":
            exact_model = super().__getattr__(attr)      # AttributeError where the family has none
            changed = {k for k in changed_keys(self.transform) if k in ("observation", "reward")}
            if changed:
                names = [type(t).__name__ for t in flat_transforms(self.transform) if changed_keys(t) & changed]

                def refuse(gamma):
                    raise ValueError(
                        f"the exact model (evaluator=exact, exact=true) computes J_i from the env's own observation "
                        f"and reward, but env.transforms rewrite {sorted(changed)} ({', '.join(names)}); drop those "
                        f"transforms, or use evaluator=sampled and exact=false.")

                return refuse
            return exact_model
        return super().__getattr__(attr)


def transformed_family_env(env: EnvBase, transforms: list[Transform]) -> EnvBase:
    """``env`` itself without ``transforms``; else ``FamilyTransformedEnv(env, Compose(*transforms))``."""
    if not transforms:
        return env
    return FamilyTransformedEnv(env, Compose(*transforms))


class DirectTransforms:
    """The direct sampler's transforms: the ones of ``transform`` (the env's), run on its plain tensors and its
    batch as ``TransformedEnv.step`` runs them in a Collector, or a ``ValueError`` naming the first it cannot.

    Args:
        transform: the env's transform (``env.transform`` of a ``TransformedEnv``).
        observation_key: the policy's input key, which the sampler feeds through :meth:`observation`.
    """

    def __init__(self, transform: Transform, observation_key="observation"):
        self.transforms = flat_transforms(transform)
        self.observation_key = observation_key
        for t in self.transforms:
            problem = self._unsupported(t)
            if problem:
                raise ValueError(
                    f"sampler_backend=direct cannot apply the env transform {type(t).__name__} ({problem}); it "
                    f"applies only {', '.join(c.__name__ for c in DIRECT_TRANSFORMS)} (the same values as a "
                    f"Collector's). Use sampler_backend=collector, which runs every TorchRL transform.")

    def _unsupported(self, t: Transform) -> str:
        """Why the direct sampler cannot reproduce ``t`` ('' where it can)."""
        if type(t) not in DIRECT_TRANSFORMS:
            return "not one of the transforms it reproduces"
        if _keys(getattr(t, "in_keys_inv", None)):
            return f"it transforms the action {_keys(t.in_keys_inv)} on its way to the env"
        if isinstance(t, StepCounter):
            if t.max_steps is not None:
                return f"max_steps={t.max_steps} truncates episodes; the env's own horizon does that"
            if self.observation_key in t.step_count_keys:
                return "the policy reads its output"
            return ""
        if isinstance(t, RewardSum):
            return "the policy reads its output" if self.observation_key in _keys(t.out_keys) else ""
        if _keys(t.in_keys) != _keys(t.out_keys):
            return f"it writes {_keys(t.out_keys)} from {_keys(t.in_keys)}, not in place"
        if isinstance(t, ObservationNorm) and not t.initialized:
            return "its loc and scale are not set; give them (loc=..., scale=...)"
        return ""

    def observation(self, observation: torch.Tensor) -> torch.Tensor:
        """What the policy reads for the env's own ``observation``: the per-step transforms of its key, in order."""
        for t in self.transforms:
            if isinstance(t, _PER_STEP) and self.observation_key in _keys(t.in_keys):
                observation = t._apply_transform(observation)
        return observation

    def apply(self, batch: TensorDictBase) -> TensorDictBase:
        """The transforms, in order, on a ``[*batch, H]`` batch of the env's own keys (time last), in place.

        A per-step transform rewrites its keys at the root and under ``"next"`` (``TransformedEnv`` runs it on
        every reset's and every step's output). ``StepCounter`` writes the steps since the episode's start (0 at
        the root after a reset) and ``RewardSum`` the episode's sum of the reward as the transforms before it left
        it, both with the Collector's own arithmetic (``prev + 1``, ``prev + reward``, step by step).
        """
        nxt = batch.get("next")
        done = nxt.get("done")
        H = done.shape[batch.batch_dims - 1]
        # start[..., h]: the root at step h follows a reset (the batch's first step, or a done at h - 1)
        start = torch.cat([torch.ones_like(done[..., :1, :]), done[..., :-1, :]], dim=-2)
        for t in self.transforms:
            if isinstance(t, _PER_STEP):
                for td in (batch, nxt):
                    for key in _keys(t.in_keys):
                        if key in td.keys(True):
                            td.set(key, t._apply_transform(td.get(key)))
            elif isinstance(t, StepCounter):
                for key in t.step_count_keys:
                    root, prev = [], None
                    for h in range(H):
                        zero = torch.zeros_like(done[..., h, :], dtype=torch.int64)
                        prev = zero if prev is None else torch.where(~start[..., h, :], prev + 1, 0)
                        root.append(prev)
                    count = torch.stack(root, dim=-2)
                    batch.set(key, count)
                    nxt.set(key, count + 1)
            else:   # RewardSum
                for in_key, out_key in zip(_keys(t.in_keys), _keys(t.out_keys), strict=True):
                    reward = nxt.get(in_key)
                    roots, sums, prev = [], [], None
                    for h in range(H):
                        r = reward[..., h, :]
                        zero = torch.zeros_like(r)
                        root = zero if prev is None else torch.where(start[..., h, :], 0.0, prev)
                        prev = root + r
                        roots.append(root)
                        sums.append(prev)
                    batch.set(out_key, torch.stack(roots, dim=-2))
                    nxt.set(out_key, torch.stack(sums, dim=-2))
        return batch
