"""Metric loggers: build the TorchRL logger that ``cfg.logger`` names, log the run's hyper-parameters, close it.

``conf/logger/`` offers TorchRL's :class:`~torchrl.record.loggers.CSVLogger` (the default, no extra package),
:class:`~torchrl.record.loggers.TensorboardLogger`, :class:`~torchrl.record.loggers.WandbLogger` and
:class:`~torchrl.record.loggers.MLFlowLogger`. Whatever the backend, the run's files go under
``<run dir>/metrics/``, so a fresh start in a used run dir moves them to ``previous/<time>/`` with the rest of
the earlier run:

* ``logger=csv`` (the default; no extra package): ``metrics/scalars/<tag>.csv``, ``step,value`` rows.
* ``logger=tensorboard`` (``tensorboard``): ``metrics/events.out.tfevents.*``.
* ``logger=wandb`` (``wandb``): ``metrics/wandb/<run>/``; ``logger.mode=offline`` (or ``WANDB_MODE=offline``)
  writes only these local files, for a later ``wandb sync``.
* ``logger=mlflow`` (``mlflow-skinny``, ``sqlalchemy``, ``alembic``): a SQLite tracking store
  ``metrics/mlflow.db`` and artifacts in ``metrics/mlartifacts/``; ``mlflow ui --backend-store-uri
  sqlite:///<run dir>/metrics/mlflow.db`` browses it.

``pip install "memrl-trl[loggers]"`` installs them all; a missing one raises an :class:`ImportError` that says so
before the logger is built.

The loggers disagree on what a hyper-parameter may be (TensorBoard refuses nested dicts and lists, MLflow wants
flat string keys), so :func:`log_hparams` hands each of them the config flattened to dotted keys with scalar or
string values (:func:`flat_hparams`).
"""

from __future__ import annotations

import importlib
import inspect
import json
import logging
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

__all__ = ["INSTALL_HINT", "build_logger", "check_logger", "close_logger", "flat_hparams", "log_hparams"]

log = logging.getLogger(__name__)

#: the command that installs every optional logger backend
INSTALL_HINT = 'pip install "memrl-trl[loggers]"'

#: per TorchRL logger class: its ``logger=`` option and the modules it imports
_BACKENDS = {
    "TensorboardLogger": ("tensorboard", ("tensorboard",)),
    "WandbLogger": ("wandb", ("wandb",)),
    "MLFlowLogger": ("mlflow", ("mlflow",)),
}
#: what MLflow's database stores import besides mlflow itself (mlflow-skinny does not bring them)
_MLFLOW_DB_MODULES = ("sqlalchemy", "alembic")
_DB_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql")
#: MLflow refuses longer parameter values; the full config is in the run dir's ``config_history.json``
MAX_VALUE_CHARS = 6000


def _node(cfg: DictConfig | Mapping | None):
    """The logger node from a run config (``cfg.logger``) or the node itself; None for ``logger=none``."""
    if cfg is None:
        return None
    if "_target_" in cfg:
        return cfg
    return cfg.get("logger")


def _tracking_uri(node, out: Path) -> str:
    # sqlite:/// + an absolute path (four slashes in all): a relative one would be read from the working directory
    return node.get("tracking_uri") or f"sqlite:///{out.resolve() / 'metrics' / 'mlflow.db'}"


def check_logger(cfg: DictConfig | Mapping | None, out_dir: str | os.PathLike = ".") -> None:
    """Raise :class:`ImportError` naming the extra to install when the configured logger's package is missing.

    Args:
        cfg: the run config (its ``logger`` node is checked) or the logger node itself; None passes.
        out_dir: the run directory (only MLflow's default tracking store depends on it).

    Raises:
        ImportError: the backend's package (e.g. ``tensorboard``) cannot be imported; the message names the
            ``logger=`` option, the package and :data:`INSTALL_HINT`.
    """
    node = _node(cfg)
    if not node:
        return
    cls_name = str(node["_target_"]).rsplit(".", 1)[-1]
    if cls_name not in _BACKENDS:
        return
    option, modules = _BACKENDS[cls_name]
    if cls_name == "MLFlowLogger" and _tracking_uri(node, Path(out_dir)).split(":", 1)[0].split("+")[0] in _DB_SCHEMES:
        modules = (*modules, *_MLFLOW_DB_MODULES)
    for module in modules:
        try:
            importlib.import_module(module)
        except ImportError as err:
            raise ImportError(
                f"logger={option} ({node['_target_']}) needs the Python package '{module}', which cannot be "
                f"imported ({err}). Install the optional logger backends with {INSTALL_HINT} (from a clone: "
                f"pip install -e \".[loggers]\"), or pick another logger, e.g. logger=csv or logger=none."
            ) from err


def build_logger(cfg: DictConfig | Mapping, out_dir: str | os.PathLike):
    """Instantiate the TorchRL logger of ``cfg.logger`` so that it writes under ``<out_dir>/metrics/``.

    CSV and TensorBoard get ``log_dir=out_dir`` (their ``exp_name: metrics`` names the folder), W&B gets
    ``log_dir=<out_dir>/metrics`` (``wandb.init(dir=...)``), and MLflow, when its ``tracking_uri`` is null,
    a SQLite store ``sqlite:///<out_dir>/metrics/mlflow.db`` with artifacts in ``<out_dir>/metrics/mlartifacts``
    (MLflow 3.10+ no longer accepts a plain-folder store). Any other ``_target_`` whose constructor takes
    ``log_dir`` gets ``log_dir=out_dir``. A ``log_dir``, ``save_dir`` or ``tracking_uri`` set in the config wins.

    Args:
        cfg: the run config (``logger: null`` gives None) or its ``logger`` node.
        out_dir: the run directory.

    Returns:
        the logger (a :class:`torchrl.record.loggers.Logger`), or None when no logger is configured.

    Raises:
        ImportError: the backend's package is missing (see :func:`check_logger`).
    """
    node = _node(cfg)
    if not node:
        return None
    out = Path(out_dir)
    check_logger(node, out)
    cls = get_class(node["_target_"])
    kwargs: dict[str, Any] = {}
    if cls.__name__ == "WandbLogger":
        if not (node.get("log_dir") or node.get("save_dir")):
            kwargs["log_dir"] = str(out / "metrics")
    elif cls.__name__ == "MLFlowLogger":
        if not node.get("tracking_uri"):
            (out / "metrics").mkdir(parents=True, exist_ok=True)
            kwargs["tracking_uri"] = _tracking_uri(node, out)
            if not node.get("artifact_location"):
                kwargs["artifact_location"] = (out / "metrics" / "mlartifacts").resolve().as_uri()
    elif "log_dir" not in node and "log_dir" in inspect.signature(cls.__init__).parameters:
        # __init__, not the class: TorchRL's Logger metaclass gives the class a bare (*args, **kwargs) signature
        kwargs["log_dir"] = str(out)
    logger = instantiate(node, _partial_=True)(**kwargs)
    log.info("logging metrics with %s under %s", cls.__name__, out / "metrics")
    return logger


def flat_hparams(cfg: DictConfig | Mapping, max_chars: int = MAX_VALUE_CHARS) -> dict[str, bool | int | float | str]:
    """The config as one flat dict every logger accepts: dotted keys, scalar or string values.

    Nested mappings become dotted keys (``{"algo": {"lam": 2.0}}`` → ``{"algo.lam": 2.0}``); lists become their
    JSON text (``"[[3, 3]]"``), None becomes ``"null"``, an empty mapping ``"{}"``; strings longer than
    ``max_chars`` are cut there, ending in ``"..."``.

    Args:
        cfg: a DictConfig (interpolations are resolved) or a mapping.
        max_chars: the longest value kept whole.

    Returns:
        the flat dict, keys in the config's order.
    """
    tree = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    flat: dict[str, bool | int | float | str] = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, Mapping) and node:
            for key, value in node.items():
                walk(f"{prefix}.{key}" if prefix else str(key), value)
            return
        if isinstance(node, Mapping):
            value = "{}"
        elif node is None:
            value = "null"
        elif isinstance(node, (bool, int, float, str)):
            value = node
        elif isinstance(node, (list, tuple)):
            value = json.dumps(node, default=str)
        else:
            value = str(node)
        if isinstance(value, str) and len(value) > max_chars:
            value = value[: max_chars - 3] + "..."
        flat[prefix] = value

    walk("", tree)
    return flat


def log_hparams(logger, cfg: DictConfig | Mapping) -> None:
    """Log ``cfg`` flattened (:func:`flat_hparams`) as the run's hyper-parameters; a None logger does nothing.

    TensorBoard's ``add_hparams`` refuses nested dicts and lists, and MLflow wants flat string keys, so handing
    TorchRL's ``log_hparams`` the DictConfig itself fails for them; the flat dict suits all four backends
    (CSV writes it as ``key: value`` lines to ``metrics/texts/hparams0.txt``).
    """
    if logger is not None:
        logger.log_hparams(flat_hparams(cfg))


def close_logger(logger) -> None:
    """Flush and close the logger's files, ending its W&B or MLflow run; a None logger does nothing.

    Called from a ``finally`` block while an exception propagates, it marks a W&B run as exited with code 1 and
    an MLflow run as ``FAILED``. Closing twice is harmless; a failure to close is logged, never raised, so that it
    cannot hide the run's own error.
    """
    if logger is None:
        return
    failed = sys.exc_info()[1] is not None
    name = type(logger).__name__
    try:
        if name == "CSVLogger":
            for handle in logger.experiment.files.values():
                handle.close()
            logger.experiment.files.clear()
        elif name == "TensorboardLogger":
            logger.experiment.close()
        elif name == "WandbLogger":
            logger.experiment.finish(exit_code=1 if failed else 0)
        elif name == "MLFlowLogger":
            import mlflow

            run = mlflow.active_run()
            if run is not None and run.info.run_id == logger.experiment.info.run_id:
                mlflow.end_run(status="FAILED" if failed else "FINISHED")
        else:
            close = getattr(logger, "close", None)
            if callable(close):
                close()
    except Exception as err:         # closing must not mask the run's own outcome
        log.warning("could not close the %s cleanly: %s", name, err)
