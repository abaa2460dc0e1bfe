"""Checks of a run's config before anything is built or written, and checks that numbers stayed finite.

:func:`check_run_config` refuses a config whose top-level run keys (``iterations``, ``seed``, ``device``, ...) or
whose step sizes and sizes (``algo.meta_batch_size``, ``inner.steps``, ``inner.beta``, every number under
``algo`` and ``inner``) are out of range, with a :class:`ConfigError` that names the key and the allowed values.
The trainer (once per run) and :func:`~memrl_trl.build.build` call it before the run directory is created, so a
refused run writes nothing. The checks are plain code rather than a Hydra structured-config schema, so that the config
groups stay free to add keys (a new env's, a new solver's) without a schema to update. Components check
their own arguments as well (e.g. :class:`~memrl_trl.adaptation.ProximalAscent`); these checks come first and
name the Hydra key.

:class:`NonFiniteError` is what a diverging run raises: a NaN or an Inf in w, in an inner iterate θ^k or θ̃, in a
gradient or in a loss. :func:`nonfinite_entries` and :func:`all_finite` find them; :func:`check_step` and
:func:`check_evaluation` are the trainer's checks after every meta-step and evaluation.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import torch
from omegaconf import DictConfig, OmegaConf

from memrl_trl.loggers import check_logger
from memrl_trl.trust import trust_names

__all__ = ["ConfigError", "MAX_STEP_SIZE", "NonFiniteError", "ON_NONFINITE", "all_finite", "check_device",
           "check_evaluation", "check_run_config", "check_step", "describe_nonfinite", "nonfinite_entries"]

#: what ``on_nonfinite`` may be: ``stop`` the run, or ``skip`` the meta-iteration whose step was not finite
ON_NONFINITE = ("stop", "skip")
#: the largest step size accepted (``inner.beta``, ``algo.alpha``): far beyond any that trains, and below the float32
#: overflow (3.4e38) that a larger one meets in the optimisers' arithmetic (Adam's ``lr / bias_correction``)
MAX_STEP_SIZE = 1e30
#: the largest seed accepted (the run derives further seeds from it, e.g. seed + 1 for the evaluation env)
MAX_SEED = 2**31 - 1
_DEVICE = re.compile(r"(cpu|cuda(:\d+)?)")


class ConfigError(ValueError):
    """A config value outside its allowed range; the message names the key, the value and what is allowed."""


class NonFiniteError(FloatingPointError):
    """A NaN or Inf appeared in the parameters, an iterate, a gradient or a loss; the message names where."""


def _describe(value) -> str:
    return f"{value!r} (a {type(value).__name__})" if isinstance(value, str) else repr(value)


def _integer(key: str, value, low: int, high: int | None = None) -> int:
    """``value`` as an int in [low, high], or a ConfigError naming ``key``."""
    allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
    ok = not isinstance(value, bool) and (
        isinstance(value, int) or (isinstance(value, float) and math.isfinite(value) and value.is_integer()))
    if not ok or value < low or (high is not None and value > high):
        raise ConfigError(f"{key} must be {allowed}; got {_describe(value)}.")
    return int(value)


def _real(key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} must be a finite number; got {_describe(value)}.")
    return float(value)


def _boolean(key: str, value) -> None:
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false; got {_describe(value)}.")


def _select(cfg: DictConfig, key: str):
    return OmegaConf.select(cfg, key, default=None, throw_on_missing=False)


def check_device(key: str, device) -> str:
    """``device`` if it names a device the run can use (``cpu``, ``cuda``, ``cuda:<i>``), else a ConfigError."""
    if not isinstance(device, str) or not _DEVICE.fullmatch(device):
        raise ConfigError(f"{key} must be cpu, cuda or cuda:<index>; got {_describe(device)}.")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"{key}={device} was asked for but torch sees no CUDA device (torch {torch.__version__}); "
                          f"run with device=cpu or install a CUDA build of torch.")
    return device


def check_run_config(cfg: DictConfig) -> None:
    """Refuse a run config with a value out of range, naming the key; returns None when the config is usable.

    Checked: exactly one of ``iterations`` and ``transitions`` set (an integer >= 1; ``transitions`` needs an env
    with ``num_trajectories`` and ``horizon``), ``eval_interval``, ``checkpoint_interval``,
    ``adapted_return_interval`` (integers >= 1), ``seed`` (an integer in [0, 2^31 - 1]), ``gamma`` (in (0, 1]),
    ``num_threads`` (null or an integer >= 1), ``dist_timeout`` (a number of seconds > 0),
    ``device`` and ``env.device`` (cpu, cuda, cuda:<i>), ``resume``, ``progress``, ``exact``, ``keep_freed_memory``
    (booleans),
    ``on_nonfinite`` (stop or skip), ``trust_targets`` (a list of dotted names), ``algo.meta_batch_size`` (an
    integer >= 1), ``inner.steps`` (an integer >= 1), ``inner.beta`` (finite, > 0, at most :data:`MAX_STEP_SIZE`,
    as ``algo.alpha``), ``inner.nu`` (finite, >= 0), every number under ``algo``, ``inner`` and ``env`` (finite),
    the env's cost weights (``env.*cost_weight``, >= 0), and ``env.num_trajectories`` (an integer >= 1; >= 2 with a
    baseline fitted on the other trajectories).
    Launched as several processes (``torchrun``, ``WORLD_SIZE`` > 1): at least one task per process
    (``algo.meta_batch_size`` >= the number of processes) and ``on_nonfinite=stop``.

    Raises:
        ConfigError: the first value out of range (a ``ValueError``).
        ImportError: the configured logger's package is not installed (the message names the extra).
    """
    check_logger(cfg)   # a logger whose package is missing: refused before anything is written
    try:
        trust_names(cfg.get("trust_targets"))
    except ValueError as err:
        raise ConfigError(str(err)) from None
    for key in ("eval_interval", "checkpoint_interval"):
        _integer(key, cfg.get(key), 1)
    if "adapted_return_interval" in cfg:     # absent from configs saved before it
        _integer("adapted_return_interval", cfg.adapted_return_interval, 1)
    _integer("seed", cfg.get("seed"), 0, MAX_SEED)
    iterations, transitions = cfg.get("iterations"), cfg.get("transitions")
    if (iterations is None) == (transitions is None):
        # a preset with a budget (experiment=point_nav) sets iterations: null; a bare iterations=N on top of it
        # would otherwise be overridden by the budget without a word
        raise ConfigError(
            "a run is either a number of meta-iterations or a budget of sampled training transitions: set exactly "
            f"one of iterations and transitions (got iterations={iterations!r}, transitions={transitions!r}). "
            "For a fixed number of iterations on a preset with a budget, add transitions=null; for a budget, add "
            "iterations=null.")
    if iterations is not None:
        _integer("iterations", iterations, 1)
    else:
        _integer("transitions (the budget of sampled training transitions)", transitions, 1)
        env = cfg.get("env")
        if not (isinstance(env, DictConfig) and "num_trajectories" in env and "horizon" in env):
            raise ConfigError("transitions sets the iterations from env.num_trajectories (D) and env.horizon (H); "
                              "this env config has no such keys. Set iterations instead (transitions=null).")
    gamma = _real("gamma", cfg.get("gamma"))
    if not 0.0 < gamma <= 1.0:
        raise ConfigError(f"gamma must be in (0, 1]; got {gamma!r}.")
    if cfg.get("num_threads") is not None:
        _integer("num_threads", cfg.num_threads, 1)
    if "dist_timeout" in cfg and not _real("dist_timeout (seconds)", cfg.dist_timeout) > 0:
        raise ConfigError(f"dist_timeout (seconds a process of a torchrun job waits for the others) must be > 0; "
                          f"got {cfg.dist_timeout!r}.")
    for key in ("resume", "progress", "exact", "keep_freed_memory"):
        if key in cfg:
            _boolean(key, cfg[key])
    on_nonfinite = cfg.get("on_nonfinite", "stop")
    if on_nonfinite not in ON_NONFINITE:
        raise ConfigError(f"on_nonfinite must be one of {', '.join(ON_NONFINITE)}; got {_describe(on_nonfinite)}.")
    check_device("device", cfg.get("device", "cpu"))
    env = cfg.get("env")
    if isinstance(env, DictConfig) and env.get("device") is not None:
        check_device("env.device", env.device)
    algo, inner = cfg.get("algo"), cfg.get("inner")
    if isinstance(algo, DictConfig) and "meta_batch_size" in algo:
        _integer("algo.meta_batch_size (B)", algo.meta_batch_size, 1)
    if isinstance(algo, DictConfig):
        _step_size("algo.alpha (the meta step size α)", algo.get("alpha"))
    if isinstance(inner, DictConfig):
        if "steps" in inner:
            _integer("inner.steps (K)", inner.steps, 1)
        if inner.get("beta") is not None and not _real("inner.beta (the inner step size β)", inner.beta) > 0:
            raise ConfigError(f"inner.beta (the inner step size β) must be > 0; got {inner.beta!r}.")
        _step_size("inner.beta (the inner step size β)", inner.get("beta"))
        if inner.get("nu") is not None and not _real("inner.nu (the stopping tolerance ν)", inner.nu) >= 0:
            raise ConfigError(f"inner.nu (the stopping tolerance ν) must be >= 0; got {inner.nu!r}.")
    for name, node in (("algo", algo), ("inner", inner), ("env", env)):
        if isinstance(node, DictConfig):
            _finite_numbers(name, OmegaConf.to_container(node, resolve=True))
    _check_env(env, cfg.get("estimator"))
    _check_processes(cfg)


def _step_size(key: str, value) -> None:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and MAX_STEP_SIZE < abs(value) < math.inf:
        raise ConfigError(f"{key} must be at most {MAX_STEP_SIZE:g}; got {value!r}, which overflows float32 in the "
                          f"optimiser's arithmetic. Use a step size that trains (e.g. 0.1 or below).")


def _check_env(env, estimator) -> None:
    """The env's physical parameters (finite numbers, checked with ``algo`` and ``inner``; no negative cost
    weight, which would reward the cost) and what the estimator needs of its trajectories."""
    if not isinstance(env, DictConfig):
        return
    for key, value in OmegaConf.to_container(env, resolve=True).items():
        if str(key).endswith("cost_weight") and isinstance(value, (int, float)) and value < 0:
            raise ConfigError(f"env.{key} must be >= 0 (a cost's weight; a negative one rewards the cost); "
                              f"got {value!r}.")
    D = env.get("num_trajectories")
    if D is not None:
        D = _integer("env.num_trajectories", D, 1)
    baseline = estimator.get("baseline") if isinstance(estimator, DictConfig) else None
    in_sample = isinstance(estimator, DictConfig) and estimator.get("baseline_fit") == "in_sample"
    if D is not None and D < 2 and baseline in ("leave_one_out", "linear") and not (baseline == "linear" and in_sample):
        raise ConfigError(f"env.num_trajectories={D}: the estimator.baseline={baseline} baseline needs at least 2 "
                          f"trajectories per task (it is fitted on the task's other trajectories); set "
                          f"env.num_trajectories >= 2 or estimator.baseline=none.")


def _check_processes(cfg: DictConfig) -> None:
    """What a run split across processes (torchrun) needs of its config."""
    from memrl_trl.distributed import launched_world_size

    n = launched_world_size()
    if n <= 1:
        return
    algo = cfg.get("algo")
    B = algo.get("meta_batch_size") if isinstance(algo, DictConfig) else None
    if isinstance(B, int) and B < n:
        raise ConfigError(f"algo.meta_batch_size={B} tasks cannot be split across the {n} processes of this job "
                          f"(each needs at least one task); launch at most {B} processes (torchrun "
                          f"--nproc_per_node={B}) or raise algo.meta_batch_size.")
    if cfg.get("on_nonfinite", "stop") == "skip":
        raise ConfigError("on_nonfinite=skip needs every process to drop the same iterations, which a run split "
                          "across processes does not coordinate; use on_nonfinite=stop (the checkpoint then keeps "
                          "the last finite iteration) or run one process.")


def _finite_numbers(prefix: str, node) -> None:
    """Every float under ``node`` is finite (``inf`` step sizes and ``nan`` weights are refused)."""
    items = node.items() if isinstance(node, Mapping) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        where = f"{prefix}.{key}" if isinstance(node, Mapping) else f"{prefix}[{key}]"
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number; got {value!r}.")
        _finite_numbers(where, value)


# ---------------------------------------------------------------------------------------------------------------
# finiteness of tensors and TensorDicts


def _leaves(obj) -> list[tuple[str, torch.Tensor]]:
    if isinstance(obj, torch.Tensor):
        return [("", obj)]
    if hasattr(obj, "items") and hasattr(obj, "batch_size"):          # a TensorDict
        return [(".".join(k) if isinstance(k, tuple) else str(k), v) for k, v in obj.items(True, True)]
    if isinstance(obj, Mapping):
        return [(str(k), v) for k, v in obj.items() if isinstance(v, torch.Tensor)]
    return [(f"[{i}]", v) for i, v in enumerate(obj) if isinstance(v, torch.Tensor)]


def all_finite(obj) -> bool:
    """Whether every entry of a tensor, a TensorDict or a list of tensors is finite, with one host sync.

    A per-leaf norm (no temporary the size of the parameters) is NaN or Inf exactly when a value is, or when the
    values are so large that their norm overflows, which is divergence as well.
    """
    tensors = [v.detach() for _, v in _leaves(obj) if v.is_floating_point()]
    if not tensors:
        return True
    norms = torch._foreach_norm(tensors)
    return bool(torch.isfinite(torch.stack([n.to(norms[0].device).float() for n in norms])).all())


def nonfinite_entries(obj, batch_dims: int = 0) -> list[str]:
    """``"key: 3 NaN, 1 Inf (tasks [0, 2])"`` for every entry of ``obj`` that holds a NaN or Inf (slow path)."""
    found = []
    for key, value in _leaves(obj):
        if not value.is_floating_point():
            continue
        v = value.detach()
        nan, inf = int(torch.isnan(v).sum()), int(torch.isinf(v).sum())
        if not nan and not inf:
            continue
        parts = [f"{n} {name}" for n, name in ((nan, "NaN"), (inf, "Inf")) if n]
        where = ""
        if batch_dims and v.dim() >= batch_dims:
            bad = (~torch.isfinite(v)).reshape(*v.shape[:batch_dims], -1).any(-1)
            where = f" (tasks {bad.reshape(-1).nonzero().reshape(-1).tolist()})"
        found.append(f"{key or 'value'}: {', '.join(parts)}{where}")
    return found


def describe_nonfinite(obj, batch_dims: int = 0, limit: int = 3) -> str:
    """A short list of the entries of ``obj`` that are not finite, for an error message."""
    found = nonfinite_entries(obj, batch_dims)
    if not found:
        largest = max((float(v.detach().abs().max()) for _, v in _leaves(obj) if v.is_floating_point() and v.numel()),
                      default=float("nan"))
        return f"values up to |{largest:.3g}|, so large that their norm overflows to Inf"
    more = f", and {len(found) - limit} more" if len(found) > limit else ""
    return "; ".join(found[:limit]) + more


def check_step(step, w, post: torch.Tensor | None, inner_hint: str, meta_hint: str) -> None:
    """Raise NonFiniteError when a meta-step (a :class:`~memrl_trl.meta.base.MetaStep`) left a NaN or Inf in θ̃, the
    meta-gradient, w, a metric or ``post`` (the adapted policies' sampled returns; ``None`` on an iteration that
    sampled no batch at θ̃), naming the quantity and the likely cause: ``inner_hint`` or ``meta_hint``, the step
    size to lower."""
    quantities = [("θ̃ (the adapted parameters)", step.adaptation.theta, inner_hint),
                  ("the meta-gradient", step.meta_gradient, meta_hint),
                  ("w (the meta-parameters)", w, meta_hint)]
    for name, value, hint in quantities:
        if value is not None and not all_finite(value):
            raise NonFiniteError(f"{name} is not finite ({describe_nonfinite(value, value.batch_dims)}). "
                                 f"Likely cause: {hint}.")
    for key, value in step.metrics.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise NonFiniteError(f"the metric {key} (a loss or a norm) is {value}. Likely cause: {inner_hint}.")
    if post is not None and not bool(torch.isfinite(post).all()):
        raise NonFiniteError(f"the adapted policies' sampled returns are not finite. Likely cause: {inner_hint}.")


def check_evaluation(entry: dict, headline: str, hint: str) -> None:
    """Raise NonFiniteError when an evaluation's ``headline`` metric (its mean or a task's value) is not finite."""
    values = [entry["mean"].get(headline)] + list(entry.get(headline, []))
    bad = [v for v in values if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise NonFiniteError(f"the evaluation's {headline} is not finite ({bad[0]}) although w is. Likely "
                             f"cause: {hint}.")
