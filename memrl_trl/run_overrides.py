"""A saved run's config with a command's overrides: what ``python -m memrl_trl.evaluate RUN KEY=VALUE ...`` and
:func:`~memrl_trl.evaluate.evaluate_run` apply before they rebuild the run.

``eval.*`` keys are the evaluation's own options (:data:`EVAL_DEFAULTS`); every other override changes the run's
config as on train.py's command line: a value (``inner.beta=0.01``), a new key (``+tasks.x=1``), or a whole group
option composed by Hydra with its own defaults list (``inner=tuned``).
"""

from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from memrl_trl.cli import CONFIG_DIR as CONF_DIR  # the packaged configs in a wheel install

__all__ = ["EVAL_DEFAULTS", "apply_overrides", "parse_overrides"]

_ABSENT = object()
EVAL_DEFAULTS = {"max_steps": None, "repeats": 3, "goals": "eval", "init": "run", "seed": None, "out": None,
                 "name": "adaptation_curve", "evaluator": None, "episodes": None}

def parse_overrides(overrides: list[str]) -> tuple[list[str], dict]:
    """Split command-line overrides into run-config overrides and the ``eval.*`` options."""
    run, opts = [], dict(EVAL_DEFAULTS)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not key=value (e.g. tasks=uniform or eval.max_steps=32).")
        key, value = item.split("=", 1)
        if key.startswith("eval."):
            name = key[len("eval."):]
            if name not in EVAL_DEFAULTS:
                raise ValueError(f"unknown evaluation option {key!r}; known: "
                                 f"{', '.join('eval.' + k for k in EVAL_DEFAULTS)}.")
            opts[name] = value
        else:
            run.append(item)
    for name in ("max_steps", "repeats", "seed", "episodes"):
        if opts[name] is not None:
            try:
                opts[name] = int(opts[name])
            except ValueError:
                raise ValueError(f"eval.{name} must be an integer; got {opts[name]!r}.") from None
    for name, low in (("max_steps", 1), ("episodes", 1), ("seed", 0)):
        if opts[name] is not None and opts[name] < low:
            raise ValueError(f"eval.{name} must be >= {low}; got {opts[name]}.")
    if opts["repeats"] < 1:
        raise ValueError(f"eval.repeats must be >= 1; got {opts['repeats']}.")
    if opts["goals"] not in ("eval", "train"):
        raise ValueError(f"eval.goals must be 'eval' or 'train'; got {opts['goals']!r}.")
    if opts["evaluator"] not in (None, "exact", "sampled"):
        raise ValueError(f"eval.evaluator must be 'exact' or 'sampled'; got {opts['evaluator']!r}.")
    return run, opts


def apply_overrides(cfg: DictConfig, overrides: list[str]) -> DictConfig:
    """Dot-path overrides, and ``group=name`` overrides that swap in ``conf/<group>/<name>.yaml``.

    A group option is composed by Hydra with its own defaults list (:func:`_compose_option`), so ``inner=tuned``
    (``defaults: [adam]``) comes with Adam's ``_target_`` and optimizer, as on ``train.py``'s command line.

    Values are parsed with Hydra's own override grammar, so ``algo.meta_optimizer={_target_:torch.optim.Adam}``
    and ``tasks.num_eval_tasks=null`` mean what they mean on ``train.py``'s command line. As there, a key that
    the run's config does not have is refused (a typo would otherwise change nothing) unless it is written
    ``+key=value``.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for item in overrides:
        override = parser.parse_override(item.lstrip("+"))
        key, value = override.key_or_group, override.value()
        if not item.startswith("+") and OmegaConf.select(cfg, key, default=_ABSENT) is _ABSENT \
                and not ("." not in key and (CONF_DIR / key).is_dir()):
            parent = key.rpartition(".")[0]
            node = OmegaConf.select(cfg, parent, default=None) if parent else cfg
            known = sorted(node.keys()) if isinstance(node, DictConfig) else []
            raise ValueError(f"{key}: the run's config has no such key (a typo?); "
                             f"{'keys under ' + parent if parent else 'top-level keys'}: {', '.join(map(str, known))}. "
                             f"Write +{key}={value} to add a new key.")
        if key == "experiment":
            raise ValueError("experiment presets set many keys at once and apply to training; evaluate the run "
                             "that was trained with the preset, or pass the keys you want as dot paths.")
        group_dir = CONF_DIR / key
        if "." not in key and group_dir.is_dir():
            group_file = group_dir / f"{value}.yaml"
            if not group_file.exists():
                options = sorted(p.stem for p in group_dir.glob("*.yaml"))
                raise ValueError(f"{key}={value}: no conf/{key}/{value}.yaml; options: {', '.join(options)}.")
            cfg[key] = _compose_option(key, str(value))
        else:
            OmegaConf.update(cfg, key, value, force_add=True, merge=False)
    return cfg


def _compose_option(group: str, name: str) -> DictConfig:
    """The node ``conf/<group>/<name>.yaml`` gives the run config, composed by Hydra with that option's own
    ``defaults:`` (``inner/tuned`` on ``inner/adam``, ``algo/memrl_plain_step`` on ``algo/memrl_tuned`` on
    ``algo/memrl``); interpolations (``${env.size}``) stay for the run config to resolve."""
    import warnings

    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    instance = GlobalHydra.instance()
    outer = instance.hydra if instance.is_initialized() else None      # e.g. called inside a Hydra app
    instance.clear()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"), warnings.catch_warnings():
            # an option's defaults list without _self_ means "its own values last", which is what is wanted here
            warnings.filterwarnings("ignore", message=".*Defaults list is missing `_self_`")
            composed = compose(config_name=f"{group}/{name}")
    finally:
        if outer is not None:
            instance.initialize(outer)
    node = composed.get(group)
    if not isinstance(node, DictConfig):
        raise ValueError(f"{group}={name}: conf/{group}/{name}.yaml sets keys across the whole config (a preset), "
                         "which applies to training; evaluate the run that was trained with it, or pass the keys "
                         "you want as dot paths.")
    return node
