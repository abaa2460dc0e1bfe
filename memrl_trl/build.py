"""The components of a run, instantiated from its Hydra config: what :func:`~memrl_trl.trainer.train` trains.

:func:`build` checks a config (:func:`~memrl_trl.validation.check_run_config`) and returns every component as one
:class:`RunComponents`: the task sampler, the training and evaluation envs, the policy (:func:`build_policy`, which
fills the policy's ``???`` sizes from the env's specs), the meta-algorithm with its inner solver and estimator, the
samplers (exact oracles with ``exact=true``) and the evaluator. :func:`apply_transition_budget` turns a budget of
sampled transitions (``transitions=``) into a number of iterations. Nothing here knows a task family: whatever a
family offers beyond :mod:`memrl_trl.envs.family` (an exact model) is reached through its env.
"""

from __future__ import annotations

import copy
import inspect
import logging
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from hydra.errors import InstantiationException
from hydra.utils import get_class, get_method, instantiate
from omegaconf import DictConfig, ListConfig, OmegaConf, open_dict
from tensordict import TensorDict, TensorDictBase

from memrl_trl.adaptation.sampling import TrajectorySampler, choose_backend
from memrl_trl.allocator import keep_freed_memory
from memrl_trl.distributed import TaskShard
from memrl_trl.envs.family import SupportsExactModel, env_facts
from memrl_trl.envs.transforms import transformed_family_env
from memrl_trl.streams import TaskStreams
from memrl_trl.validation import ConfigError, NonFiniteError, all_finite, check_run_config, describe_nonfinite

if TYPE_CHECKING:
    from torchrl.envs import EnvBase

    from memrl_trl.adaptation.source import ObjectiveSource
    from memrl_trl.envs.tasks import TaskSampler
    from memrl_trl.meta.base import MetaAlgorithm

__all__ = ["NonFiniteHints", "RunComponents", "apply_transition_budget", "assemble", "build", "build_policy",
           "env_factory"]

log = logging.getLogger(__name__)


def _instantiate(node, **kwargs):
    """``hydra.utils.instantiate``, but a component's own ValueError/TypeError reaches the user unwrapped: the one
    place where Hydra's InstantiationException is translated, so a component's message names the key to fix."""
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as e:
        if isinstance(e.__cause__, (ValueError, TypeError)):
            raise e.__cause__ from None
        raise


def env_factory(node: DictConfig) -> Callable[..., EnvBase]:
    """The constructor of an env option (``cfg.env``): ``make(num_tasks=..., seed=..., ...)`` builds the family's env
    (the ``_partial_`` node without its ``transforms`` key) and, where ``env.transforms`` lists TorchRL transform
    configs, wraps it in them: :func:`~memrl_trl.envs.transforms.transformed_family_env`, with new transform
    instances for every env (a transform belongs to one env), so the training and the evaluation env get the same."""
    transforms = node.get("transforms") if isinstance(node, DictConfig) else None
    if transforms is None:
        return _instantiate(node)
    if not isinstance(transforms, ListConfig) or not all(
            isinstance(t, DictConfig) and "_target_" in t for t in transforms):
        raise ConfigError(f"env.transforms must be a list of TorchRL transform configs, each with a _target_, e.g. "
                          f"[{{_target_: torchrl.envs.StepCounter}}]; got {OmegaConf.to_yaml(transforms).strip()!r}.")
    family = OmegaConf.to_container(node, resolve=True)
    family.pop("transforms")
    family = _instantiate(OmegaConf.create(family))

    def make(**kwargs) -> EnvBase:
        # _convert_="all": plain lists (in_keys=[observation]) where TorchRL's transforms expect them
        return transformed_family_env(family(**kwargs), [_instantiate(t, _convert_="all") for t in transforms])

    return make


@dataclass(frozen=True)
class NonFiniteHints:
    """What to lower when a number stops being finite, with this config's values: the likely cause that a
    :class:`~memrl_trl.validation.NonFiniteError` names.

    Attributes:
        inner: the inner step size (θ̃, an evaluation, a loss or a sampled return).
        meta: the meta step size (the meta-gradient, w).
        step: either step size (what the sampler says: it cannot tell w from an inner iterate).
    """

    inner: str
    meta: str
    step: str

    @classmethod
    def of(cls, cfg: DictConfig) -> NonFiniteHints:
        beta = cfg.inner.get("beta") if cfg.get("inner") is not None else None
        alpha = cfg.algo.get("alpha")
        free = "(or set estimator.normalize_advantages=true, which makes steps free of reward units)"
        opt = " (the meta-optimizer's learning rate)" if cfg.algo.get("meta_optimizer") else ""
        return cls(
            inner=f"the inner step size inner.beta={beta} is too large for these rewards; lower it {free}",
            meta=f"the meta step size algo.alpha={alpha}{opt} is too large, or θ̃ diverged; lower algo.alpha",
            step=f"a step size too large for these rewards: the meta step algo.alpha={alpha} or the inner step "
                 f"inner.beta={beta}; lower it {free}")


class _FiniteSampler(TrajectorySampler):
    """A :class:`~memrl_trl.adaptation.TrajectorySampler` that refuses to roll out parameters holding a NaN or an
    Inf: every algorithm draws its batches at θ^k through ``sample``, so a diverged iterate stops here with the
    quantity named, before the policy's distribution rejects it with an unrelated message."""

    hint = "a step size is too large"
    #: transitions sampled so far (every batch's B·D·H)
    transitions = 0

    def sample(self, params: TensorDictBase | None = None) -> TensorDictBase:
        if params is not None and not all_finite(params):
            raise NonFiniteError(
                f"the policy parameters handed to the sampler (w, an inner iterate θ^k, or θ̃) are not finite "
                f"({describe_nonfinite(params, params.batch_dims)}). Likely cause: {self.hint}.")
        batch = super().sample(params)
        self.transitions += batch.numel()
        action = batch.get("action", None)
        if isinstance(action, torch.Tensor) and not all_finite(action):
            # finite parameters so large that the policy's distribution overflows (e.g. exp of a huge log-std)
            values = (TensorDict.from_module(self.policy) if params is None else params).values(True, True)
            largest = max(float(v.detach().abs().max()) for v in values)
            raise NonFiniteError(
                f"the policy sampled non-finite actions at finite parameters (the largest |parameter| is "
                f"{largest:.3g}): its distribution overflowed, the parameters diverged. Likely cause: {self.hint}.")
        return batch


#: the env facts of the policy being built (``${env_spec:...}`` inside :func:`build_policy`)
_BUILDING: ContextVar[dict | None] = ContextVar("memrl_env_spec", default=None)
#: env facts by the env node that gave them, for ``${env_spec:...}`` resolved outside a build (a resolved copy of
#: the run config: the trainer's record, ``--cfg job --resolve``)
_FACTS_OF_CONFIG: dict[str, dict] = {}
#: the facts ``${env_spec:KEY}`` offers (the specs themselves are not config values)
ENV_SPEC_KEYS = ("obs_dim", "obs_scale", "num_actions", "action_dim", "action_low", "action_high")


def _env_spec(key: str, times: int | None = None, *, _root_: DictConfig):
    """The OmegaConf resolver ``${env_spec:KEY}`` (``${env_spec:KEY,N}``: N times it): a size of the run's env for
    any node of the policy config, however deep (``in_features: ${env_spec:obs_dim}``, ``out_features:
    ${env_spec:action_dim,2}`` for NormalParamExtractor's loc and scale). Inside :func:`build_policy` it reads the
    env being built for; elsewhere it builds the run's env once (one task) and reads its specs."""
    facts = _BUILDING.get()
    if facts is None:
        env_node = _root_.get("env")
        if env_node is None:
            raise ValueError(f"${{env_spec:{key}}} reads the run's env, but this config has no env node.")
        cache_key = OmegaConf.to_yaml(env_node, resolve=True)
        if cache_key not in _FACTS_OF_CONFIG:
            _FACTS_OF_CONFIG[cache_key] = env_facts(env_factory(env_node)(num_tasks=1, seed=0))  # transforms too
        facts = _FACTS_OF_CONFIG[cache_key]
    if key not in ENV_SPEC_KEYS:
        raise ValueError(f"${{env_spec:{key}}}: no such env fact; known: {', '.join(ENV_SPEC_KEYS)}.")
    if key not in facts:
        kind = "discrete (num_actions)" if "num_actions" in facts else "continuous (action_dim)"
        raise ValueError(f"${{env_spec:{key}}}: this env's actions are {kind}; it has "
                         f"{', '.join(k for k in ENV_SPEC_KEYS if k in facts)}.")
    value = facts[key]
    if times is None:
        return value
    if not isinstance(value, int) or isinstance(times, bool) or not isinstance(times, int):
        raise ValueError(f"${{env_spec:{key},{times}}}: only an integer size can be multiplied, by an integer.")
    return value * times


OmegaConf.register_new_resolver("env_spec", _env_spec, replace=True)


def build_policy(cfg: DictConfig, env, seed: int):
    """The policy of ``cfg.policy`` for ``env``: its ``???`` keys and its ``${env_spec:KEY}`` values (at any
    depth) filled from the env's specs (``obs_dim``, ``obs_scale``, ``num_actions`` or
    ``action_dim``/``action_low``/``action_high``, see :func:`~memrl_trl.envs.family.env_facts`), instantiated
    with ``_convert_: all`` (plain lists, not ListConfig) unless the node says otherwise, checked and adapted to
    task-stacked parameters (:func:`~memrl_trl.modules.torchrl_actor.adapt_actor`: any TorchRL
    ``ProbabilisticActor``; anything else is refused with a ConfigError), its initial weights drawn from
    ``seed`` without disturbing the global generator, on the env's device."""
    from memrl_trl.modules.torchrl_actor import adapt_actor

    node = cfg.policy
    facts = env_facts(env)
    fill = {}
    for key in node:
        if not OmegaConf.is_missing(node, key):
            continue
        if key not in facts:
            offered = sorted(k for k in facts if not k.endswith("_spec"))
            hint = (" The env's actions are continuous: choose a policy for them, e.g. policy=gaussian_mlp."
                    if key == "num_actions" and "action_dim" in facts else
                    " The env's actions are discrete: choose a policy for them, e.g. policy=mlp."
                    if key == "action_dim" and "num_actions" in facts else "")
            raise ValueError(f"policy.{key} is ??? (filled from the env's specs), but {type(env).__name__}'s specs "
                             f"give only {offered}; set policy.{key} yourself.{hint}")
        fill[key] = facts[key]
    try:
        accepted = inspect.signature(get_method(node._target_)).parameters
    except (AttributeError, ValueError, TypeError):
        accepted = {}
    device = str(env.device)
    for key, value in (("seed", int(seed)), ("device", device)):
        if key in accepted and key not in node:
            fill[key] = value
    if "_convert_" not in node:
        fill["_convert_"] = "all"
    token = _BUILDING.set(facts)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            policy = _instantiate(node, **fill)
    except TypeError as err:       # e.g. a constructor given arguments it does not take: refused input
        raise ConfigError(f"policy: {node.get('_target_')} could not be built from policy's keys ({err}).") from None
    finally:
        _BUILDING.reset(token)
    if isinstance(policy, torch.nn.Module):
        policy = policy.to(device)
    try:
        return adapt_actor(policy, env)
    except (TypeError, ValueError) as err:
        raise ConfigError(str(err)) from None


@dataclass(frozen=True)
class RunComponents:
    """Every component of a run, as :func:`build` makes them from a config.

    Attributes:
        tasks: the task sampler (``cfg.tasks``): training meta-batches and the evaluation tasks.
        eval_tasks: the evaluation tasks ``[N]`` (``tasks.eval_tasks()``), already set in ``eval_env``.
        train_env: the training env, ``[B, D]`` (B = ``algo.meta_batch_size``).
        eval_env: the evaluation env, ``[N, D]``.
        policy: the policy; its parameters are the meta-parameters w.
        algo: the meta-algorithm (``cfg.algo``) with its inner solver (``cfg.inner``).
        evaluator: the evaluator (``cfg.evaluator``) of ``eval_env``.
        train_sampler: the objective source of the training tasks: a trajectory sampler, or with
            ``exact=true`` an exact oracle wrapping one (:mod:`memrl_trl.adaptation.source`).
        eval_sampler: the same for the evaluation tasks.
        task_rng: the generator of the training meta-batches (seeded from ``cfg.seed``).
        shard: this process's share of every meta-batch (:class:`~memrl_trl.distributed.TaskShard`; all of it
            with one process): ``train_env``, ``train_sampler`` and ``algo`` run its tasks only.
        train_streams: the per-task random streams of ``train_sampler`` (:mod:`memrl_trl.streams`), one slot per
            task of ``shard``; the trainer keys them by (iteration, phase) before each phase's batches.
        train_trajectories: the trajectory sampler of the training tasks (``train_sampler`` itself, or the one
            inside the exact oracle); its ``transitions`` counts every transition it sampled.
        hints: the step sizes to lower when a number stops being finite (:class:`NonFiniteHints`).

    The fields cannot be reassigned; the components themselves are live objects. :meth:`close` closes both
    samplers (a Collector's workers), which every user of :func:`build` must do when done.
    """

    tasks: TaskSampler
    eval_tasks: TensorDictBase
    train_env: EnvBase
    eval_env: EnvBase
    policy: torch.nn.Module
    algo: MetaAlgorithm
    evaluator: Callable[..., dict]
    train_sampler: ObjectiveSource
    eval_sampler: ObjectiveSource
    task_rng: torch.Generator
    shard: TaskShard
    train_streams: TaskStreams
    train_trajectories: TrajectorySampler
    hints: NonFiniteHints

    def close(self) -> None:
        """Close the training and the evaluation sampler (or oracle)."""
        self.train_sampler.close()
        self.eval_sampler.close()


def build(cfg: DictConfig) -> RunComponents:
    """Check ``cfg`` and instantiate every component of a run from it (raises on bad input before anything runs).

    Returns a :class:`RunComponents`; call its ``close()`` when done. In a process group (torchrun), the training
    env holds this process's share of the meta-batch.
    """
    check_run_config(cfg)
    return assemble(cfg, TaskShard.of_process_group(cfg.algo.meta_batch_size))


def assemble(cfg: DictConfig, shard: TaskShard) -> RunComponents:
    """:func:`build` for a config already checked, with this process's ``shard`` of ``algo.meta_batch_size``."""
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg.num_threads))
    if cfg.get("keep_freed_memory", False):
        keep_freed_memory()      # glibc reuses each iteration's large blocks without page faults (memrl_trl/allocator)
    torch.manual_seed(cfg.seed)
    tasks = _instantiate(cfg.tasks)
    make_env = env_factory(cfg.env)
    B, limit = shard.total, tasks.max_meta_batch_size
    if limit is not None and B > limit:
        raise ValueError(f"algo.meta_batch_size={B} exceeds the {limit} training tasks of the task sampler "
                         f"(tasks are drawn without replacement); set algo.meta_batch_size to a value in [1, {limit}].")
    train_env = make_env(num_tasks=shard.size, seed=cfg.seed)
    tasks.check(train_env)
    eval_tasks = tasks.eval_tasks()
    eval_env = make_env(num_tasks=len(eval_tasks), seed=cfg.seed + 1)
    eval_env.set_task(eval_tasks)
    policy = build_policy(cfg, train_env, cfg.seed)
    algo = _instantiate(cfg.algo)(policy=policy, inner=_instantiate(cfg.inner), estimator=_instantiate(cfg.estimator),
                                  shard=shard)
    hints = NonFiniteHints.of(cfg)
    backend = cfg.get("sampler_backend", "collector")
    if backend == "auto":
        backend, why = choose_backend(train_env, policy)
        log.info("sampler_backend=auto: %s (%s)", backend, why)
    streams = TaskStreams(cfg.seed, shard.slots)
    train_sampler = trajectories = _FiniteSampler(train_env, policy, backend=backend, streams=streams)
    eval_sampler = _FiniteSampler(eval_env, policy, backend=backend)
    train_sampler.hint = eval_sampler.hint = hints.step
    if cfg.get("exact", False):
        # exact=true: algorithms draw exact J_i (and its gradients) from the family's exact model instead of
        # samples; the samplers stay inside the oracles for the sampled diagnostics.
        for env in (train_env, eval_env):
            if not isinstance(env, SupportsExactModel):
                raise ValueError(f"exact=true needs a tabular task family (an env with exact_model(gamma)); "
                                 f"{type(env).__name__} has none. Run with exact=false.")
        train_sampler = train_env.exact_model(cfg.gamma).oracle(policy, train_sampler)
        eval_sampler = eval_env.exact_model(cfg.gamma).oracle(policy, eval_sampler)
    evaluator = _instantiate(cfg.evaluator)(env=eval_env, policy=policy, gamma=cfg.gamma, seed=cfg.seed)
    return RunComponents(tasks=tasks, eval_tasks=eval_tasks, train_env=train_env, eval_env=eval_env, policy=policy,
                         algo=algo, evaluator=evaluator, train_sampler=train_sampler, eval_sampler=eval_sampler,
                         task_rng=torch.Generator().manual_seed(cfg.seed), shard=shard, train_streams=streams,
                         train_trajectories=trajectories, hints=hints)


def apply_transition_budget(cfg: DictConfig) -> DictConfig:
    """``cfg`` itself when ``cfg.transitions`` is null; else a copy whose ``iterations`` the budget sets (and whose
    ``transitions`` is null, so that it is a plain run of that many iterations: the one checkpointed and resumed).

    iterations = transitions // (n · B · D · H), with n the batches of D trajectories of B tasks that one
    meta-iteration of the configured algorithm samples (``batches_per_iteration(K)`` of its class: MEMRL K,
    FO-MAML, MAML and MAML-TRPO K + 1, ...), so that every algorithm gets the same number of sampled training
    transitions (the evaluations and the trainer's diagnostic batch are not counted).
    :func:`~memrl_trl.validation.check_run_config` has made sure that exactly one of the two is set.
    """
    budget = cfg.get("transitions")
    if budget is None:
        return cfg
    algo_cls = get_class(cfg.algo._target_)
    per_iteration = (algo_cls.batches_per_iteration(int(cfg.inner.steps)) * int(cfg.algo.meta_batch_size)
                     * int(cfg.env.num_trajectories) * int(cfg.env.horizon))
    if budget < per_iteration:
        raise ConfigError(f"transitions={budget} is less than one meta-iteration of {algo_cls.__name__} "
                          f"({per_iteration} transitions); raise it or set iterations instead (transitions=null).")
    cfg = copy.deepcopy(cfg)
    with open_dict(cfg):
        cfg.iterations, cfg.transitions = int(budget) // per_iteration, None
    log.info("transitions=%d: %d iterations of %s at %d sampled transitions each", budget, cfg.iterations,
             algo_cls.__name__, per_iteration)
    return cfg
