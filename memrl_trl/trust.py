"""Which code a config read from disk may name: the check every load path runs before it builds a saved run.

A checkpoint is plain data (:mod:`memrl_trl.checkpoint`), but its ``config`` is a recipe: rebuilding the run hands it
to Hydra's ``instantiate``, which imports and calls whatever each ``_target_`` names, with arguments that are
themselves nodes (``_args_``, ``_partial_``). So a shared run dir whose config says ``tasks: {_target_: torch.load,
f: ...}`` would run the file's code as surely as a pickle would. :func:`check_saved_config` walks a saved config
before anything is built and refuses every target that the user did not choose:

* a target is trusted when its dotted path starts with one of :data:`DEFAULT_TRUSTED` (the package and the
  libraries its configs name) or with a name the user trusts (``--trust-target NAME``, ``trust_targets=[NAME]``).
  The match is on whole components: ``torch.optim.`` admits ``torch.optim.Adam`` but not ``torch.load``, and the
  name ``mymodule`` admits ``mymodule.Env`` but not ``mymodule2.Env``;
* the path must also *resolve* to an object defined under a trusted name (its ``__module__``): a module re-exports
  what it imports, so ``memrl_trl.evaluate.torch.load`` is ``torch.load`` and is refused, as is
  ``memrl_trl.build.instantiate`` (Hydra's);
* under the default prefixes, paths with a private or dunder component (``_make_td``, ``__setstate__``) and names
  that read files or unpickle by design (``TensorDict.load_memmap``, ``from_h5``, ...: :data:`REFUSED_WORDS`) are
  refused too. That list cannot be complete for libraries as large as torchrl and tensordict; a user who needs one
  of those names trusts it explicitly;
* ``distribution`` keys holding a dotted path count as targets (``make_actor`` resolves them to a class), and so
  does the ``path`` of Hydra's lookups (:data:`LOOKUPS`: ``hydra.utils.get_class``, which a TorchRL actor's config
  uses for its ``distribution_class``);
* a saved config holds no interpolation at all: train.py saves it resolved (``to_container(resolve=True)``), so a
  ``${...}`` string in it was written by hand, and is refused wherever it sits. Resolving it instead would run
  resolvers (``oc.env`` reads the environment, ``oc.decode`` turns a string into a node with a target, and any
  plugin may register a resolver that runs code) before the result could be checked.

What the user's own command names is theirs: fresh training never goes through this check, and a resume accepts a
saved target that the current command's config names too (``chosen``). The saved config's own ``trust_targets`` are
never honoured: trust comes from the command line or the caller only.
"""

from __future__ import annotations

import re
import types
from collections.abc import Iterable, Mapping

__all__ = ["DEFAULT_TRUSTED", "LOOKUPS", "REFUSED_WORDS", "UntrustedTarget", "check_saved_config", "config_targets",
           "trust_names"]

#: the dotted-path prefixes whose targets a saved config may name without being trusted explicitly
DEFAULT_TRUSTED = ("memrl_trl.", "torch.optim.", "torch.nn.", "torch.distributions.", "torchrl.", "tensordict.")
#: words that, in a path under the default prefixes, name a file reader or an unpickler (tensordict's load_memmap
#: and from_h5 unpickle non-tensor fields; torchrl's replay-buffer loads unpickle) or a process runner
REFUSED_WORDS = ("load", "pickle", "h5", "memmap", "remote", "exec", "system", "popen", "spawn", "import")
_REFUSED = re.compile("|".join(REFUSED_WORDS), re.IGNORECASE)
_TARGET_KEYS = ("_target_", "distribution")
#: roots the refusal never suggests trusting: a saved config naming them is an attack, not a user's module
_NEVER_SUGGESTED = ("torch", "builtins", "os", "io", "subprocess", "sys", "pickle", "shutil", "importlib")
#: Hydra's lookups by name (``distribution_class: {_target_: hydra.utils.get_class, path: torchrl.modules.TanhNormal}``
#: in a TorchRL actor's config): trusted as the thing their ``path`` names, which is checked as a target would be
#: (``get_class(path=subprocess.Popen)`` hands the actor a class it will call)
LOOKUPS = ("hydra.utils.get_class", "hydra.utils.get_method", "hydra.utils.get_object")
_HOW = ("if {m} is a module of yours whose code you would run, trust it by name: python -m memrl_trl.evaluate RUN "
        "--trust-target {m} (also python -m memrl_trl.checkpoint convert), evaluate_run(..., "
        "trust_targets=[{m!r}]) in Python, or 'trust_targets=[{m}]' on train.py's command line when resuming")


class UntrustedTarget(ValueError):
    """A config read from disk names code that nobody trusted; nothing was built (a refused input: exit code 2)."""


def _matches(path: str, names: Iterable[str]) -> bool:
    """``path`` is one of ``names`` or lies under one (component-wise: ``a.b`` covers ``a.b.c``, not ``a.bc``)."""
    for name in names:
        stem = name.rstrip(".")
        if stem and (path == stem or path.startswith(stem + ".")):
            return True
    return False


def _defined_at(obj) -> str | None:
    """Where ``obj`` is defined, ``module.qualname`` (a module: its name), or None when it does not say."""
    if isinstance(obj, types.ModuleType):
        return obj.__name__
    module = getattr(obj, "__module__", None)
    qualname = getattr(obj, "__qualname__", None) or getattr(obj, "__name__", None)
    if not isinstance(module, str) or not isinstance(qualname, str):
        return None
    return f"{module}.{qualname}"


def _problem(target, trust: tuple[str, ...], chosen: frozenset[str]) -> str | None:
    """Why ``target`` (a ``_target_`` value) is not trusted, or None when it is."""
    if isinstance(target, str):
        if target in chosen:                    # the user's own command builds this very target
            return None
        path = target
        user = _matches(path, trust)
        if not user:
            if not _matches(path, DEFAULT_TRUSTED):
                return "outside the trusted modules"
            parts = path.split(".")
            if any(p.startswith("_") for p in parts):
                return "a private or dunder name"
            if any(_REFUSED.search(p) for p in parts[1:]):
                return "a name that reads files, unpickles or runs processes"
        try:
            # the very lookup instantiate does (its imports run only for paths that passed the prefix check above)
            from hydra._internal.utils import _locate

            obj = _locate(path)
        except Exception as err:                # fail closed: what cannot be resolved cannot be checked
            return f"cannot be resolved here ({type(err).__name__}: {str(err).splitlines()[0]})"
    elif callable(target):
        obj = target
    else:
        return f"not a dotted path but a {type(target).__name__}"
    at = _defined_at(obj)
    if at is None:
        return f"resolves to a {type(obj).__name__} that does not say where it is defined"
    if _matches(at, trust):
        return None
    if not _matches(at, DEFAULT_TRUSTED):
        return f"resolves to {at}, defined outside the trusted modules"
    qualname = at[len(getattr(obj, "__module__", "") or "") + 1:] if not isinstance(obj, types.ModuleType) else ""
    if any(_REFUSED.search(p) for p in qualname.split(".") if p):
        return f"resolves to {at}, a name that reads files, unpickles or runs processes"
    return None


def _walk(node, where: str):
    """``(key path, dict or leaf)`` for every dict and every leaf of a nested config, in order."""
    if isinstance(node, Mapping):
        yield where, node
        for key, value in node.items():
            yield from _walk(value, f"{where}.{key}" if where else str(key))
    elif isinstance(node, (list, tuple)):
        for i, value in enumerate(node):
            yield from _walk(value, f"{where}[{i}]")
    else:
        yield where, node


def _plain(config, resolve: bool = False):
    """A DictConfig/ListConfig as containers (by default with interpolations left as their strings)."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(config, (DictConfig, ListConfig)):
        return OmegaConf.to_container(config, resolve=resolve)
    return config


def config_targets(config) -> frozenset[str]:
    """Every ``_target_`` (and dotted ``distribution``) string of the user's own config (a DictConfig is resolved:
    it is what the user's command builds), for ``chosen``."""
    found = set()
    for _, node in _walk(_plain(config, resolve=True), ""):
        if isinstance(node, Mapping):
            found.update(node[k] for k in _TARGET_KEYS if isinstance(node.get(k), str) and "." in node[k])
    return frozenset(found)


def trust_names(value, key: str = "trust_targets") -> tuple[str, ...]:
    """The names of a ``trust_targets`` setting (None, one name, or a list of names) as a tuple.

    Raises:
        ValueError: an entry is not a non-empty dotted name (the message names ``key``).
    """
    if value is None:
        return ()
    names = [value] if isinstance(value, str) else list(_plain(value))
    for name in names:
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*\.?", name):
            raise ValueError(f"{key} must be a list of module or target names (e.g. {key}=[mymodule]); got "
                             f"{name!r} in {value!r}.")
    return tuple(names)


def check_saved_config(config, source: str, *, trust: Iterable[str] = (), chosen: Iterable[str] = ()) -> None:
    """Refuse a config read from disk (a checkpoint's, a saved run's) that names code nobody trusted.

    Args:
        config: the saved config (nested dicts and lists, or a DictConfig, unresolved).
        source: what it was read from, for the message (a checkpoint's path).
        trust: module or target names the user trusts (``--trust-target``, ``trust_targets=``): every path under
            them, and every object defined under them, is accepted.
        chosen: exact target strings that the user's own command builds (a resume's current config).

    Raises:
        UntrustedTarget: some target is not trusted, or the config holds an interpolation; the message names
            every such key path and its target, and how to trust a module.
    """
    trust = tuple(str(t) for t in trust)
    chosen = frozenset(str(c) for c in chosen)
    config = _plain(config)
    if not isinstance(config, Mapping):
        # OmegaConf.create would parse a string as YAML, with whatever targets it spells: only a mapping is data
        raise UntrustedTarget(f"refusing to build the run saved in {source}: its config is a "
                              f"{type(config).__name__}, not a mapping of keys (train.py saves a dict). Nothing was "
                              f"built.")
    refused, interpolated = [], []
    for where, node in _walk(config, ""):
        if isinstance(node, Mapping):
            for key in _TARGET_KEYS:
                if key not in node:
                    continue
                target = node[key]
                if key == "distribution" and not (isinstance(target, str) and "." in target):
                    continue            # one of make_actor's named distributions, not a path
                if isinstance(target, str) and "${" in target:
                    continue            # reported below as an interpolation
                if key == "_target_" and target in LOOKUPS:
                    key, target = "path", node.get("path")      # the lookup is what it looks up
                    if isinstance(target, str) and "${" in target:
                        continue
                    if not isinstance(target, str):
                        refused.append((f"{where}.path" if where else "path", target, "a lookup without a path"))
                        continue
                why = _problem(target, trust, chosen)
                if why is not None:
                    refused.append((f"{where}.{key}" if where else key, target, why))
        elif isinstance(node, str) and "${" in node:
            interpolated.append((where, node))
    if not refused and not interpolated:
        return
    lines = [f"{key}: {target!r} ({why})" for key, target, why in refused]
    lines += [f"{key}: an interpolation ({_short(value)}; train.py saves configs resolved, so this one was edited)"
              for key, value in interpolated]
    # the name to suggest: the module of a target outside the trusted ones (a refusal inside them is no module of
    # the user's to trust)
    module = next((t.rpartition(".")[0] or t for _, t, why in refused
                   if isinstance(t, str) and why == "outside the trusted modules"
                   and t.partition(".")[0] not in _NEVER_SUGGESTED), "mymodule")
    shown = "; ".join(lines[:6]) + (f"; and {len(lines) - 6} more" if len(lines) > 6 else "")
    raise UntrustedTarget(
        f"refusing to build the run saved in {source}: its config names code that is not trusted, which building "
        f"it would import and call: {shown}. Nothing was built. Trusted without asking: targets under "
        f"{', '.join(DEFAULT_TRUSTED)}; {_HOW.format(m=module)}. A run from someone else that names torch.load, "
        f"builtins, os, io or subprocess is an attack, not a module to trust.")


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
