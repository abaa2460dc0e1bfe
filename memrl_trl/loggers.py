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

**Resume.** A resumed run computes again the iterations after its checkpoint, which the stopped process may have
logged already (up to its last step before a ``kill -9``, or the steps since the last checkpoint). Each backend
ends with every step once, as the CSV files do (:func:`~memrl_trl.rundir.truncate_csv_logs`):

* TensorBoard: the resumed writer is opened with ``purge_step`` = the checkpoint's iteration + 1, whose
  ``SessionLog.START`` event tells TensorBoard's readers to drop the earlier events from that step on.
* MLflow keeps every value logged for a step and cannot delete single points, so a resume starts a new MLflow run
  that first replays the previous run's params, tags and metric points up to the checkpoint's iteration (the last
  value per step) and then logs the rest: the run ends ``FINISHED`` with every step once. The previous run (its id
  is in ``metrics/mlflow_run.json``) is then tagged ``memrl.continued_in=<new id>``, marked ``KILLED`` if it was
  still ``RUNNING`` (a ``kill -9``), and soft-deleted, so that the experiment lists one run per run directory;
  ``mlflow.search_runs(..., run_view_type=ViewType.ALL)`` or the UI's "Deleted" filter still shows it, until
  ``mlflow gc`` purges it. The new run keeps the old run's name and is tagged ``memrl.resumed_from=<old id>``.
  A continuation that was itself cut short before it recorded its id is found by that tag and retired the same way.
* W&B: not handled (a resumed run is a new W&B run holding the steps after the checkpoint).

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
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from memrl_trl.rundir import write_json

__all__ = ["INSTALL_HINT", "MLFLOW_RUN", "build_logger", "check_logger", "close_logger", "flat_hparams",
           "log_hparams"]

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
#: where a run dir records its MLflow run (``{"run_id": ..., "experiment_id": ...}``), for a resume to continue it
MLFLOW_RUN = Path("metrics") / "mlflow_run.json"
#: MLflow's limits on one ``log_batch`` call (mlflow.utils.validation)
_BATCH_METRICS, _BATCH_PARAMS = 1000, 100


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


def build_logger(cfg: DictConfig | Mapping, out_dir: str | os.PathLike, resume_step: int | None = None):
    """Instantiate the TorchRL logger of ``cfg.logger`` so that it writes under ``<out_dir>/metrics/``.

    CSV and TensorBoard get ``log_dir=out_dir`` (their ``exp_name: metrics`` names the folder), W&B gets
    ``log_dir=<out_dir>/metrics`` (``wandb.init(dir=...)``), and MLflow, when its ``tracking_uri`` is null,
    a SQLite store ``sqlite:///<out_dir>/metrics/mlflow.db`` with artifacts in ``<out_dir>/metrics/mlartifacts``
    (MLflow 3.10+ no longer accepts a plain-folder store). Any other ``_target_`` whose constructor takes
    ``log_dir`` gets ``log_dir=out_dir``. A ``log_dir``, ``save_dir`` or ``tracking_uri`` set in the config wins.

    With ``resume_step``, the logger continues a run whose checkpoint holds that iteration, so that every step ends
    up logged once (the module docstring: TensorBoard's ``purge_step``, a new MLflow run replaying the old one).

    Args:
        cfg: the run config (``logger: null`` gives None) or its ``logger`` node.
        out_dir: the run directory.
        resume_step: the checkpoint's iteration when the run resumes; None for a fresh start.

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
    before = set(_event_files(out, node)) if cls.__name__ == "TensorboardLogger" else set()
    logger = instantiate(node, _partial_=True)(**kwargs)
    if cls.__name__ == "TensorboardLogger" and resume_step is not None:
        _purge_tensorboard(logger, resume_step, before)
    elif cls.__name__ == "MLFlowLogger":
        _continue_mlflow(logger, out, resume_step)
    log.info("logging metrics with %s under %s", cls.__name__, out / "metrics")
    return logger


def _event_files(out: Path, node) -> list[Path]:
    folder = Path(node.get("log_dir") or out) / str(node.get("exp_name") or "")
    return list(folder.glob("events.out.tfevents.*"))


def _purge_tensorboard(logger, resume_step: int, before: set[Path]) -> None:
    """Reopen TorchRL's SummaryWriter with ``purge_step`` (its constructor has no way to pass it): the new event
    file starts with a ``SessionLog.START`` at ``resume_step + 1``, and TensorBoard's readers drop the events that
    the earlier files hold from that step on."""
    from torch.utils.tensorboard import SummaryWriter

    first = logger.experiment
    first.close()
    for f in set(Path(first.log_dir).glob("events.out.tfevents.*")) - before:
        f.unlink()              # the file the first writer opened: only its header, no event
    # Readers take the files in name order, events.out.tfevents.<whole seconds>.<host>.<pid>...: the purging file
    # must sort after the files it purges, which a start within the same second as the stopped run's does not
    # promise (a forked worker's higher pid sorts after). Wait for the next second then (at most 1 s, rarely).
    newest = max((_seconds(f) for f in before), default=0)
    if time.time() < newest + 1:
        time.sleep(newest + 1 - time.time())
    logger.experiment = SummaryWriter(log_dir=first.log_dir, purge_step=resume_step + 1)


def _seconds(event_file: Path) -> int:
    """The whole seconds in an event file's name (``events.out.tfevents.<seconds>.<host>...``); 0 if none."""
    part = event_file.name.split(".")[3:4]
    return int(part[0]) if part and part[0].isdigit() else 0


def _continue_mlflow(logger, out: Path, resume_step: int | None) -> None:
    """Record the new MLflow run in ``metrics/mlflow_run.json``; on a resume, first replay the previous run into it
    up to ``resume_step`` and afterwards retire the previous run (the module docstring)."""
    import mlflow

    client = mlflow.MlflowClient(tracking_uri=mlflow.get_tracking_uri())
    info = logger.experiment.info
    record = out / MLFLOW_RUN
    previous = None
    if resume_step is not None:
        try:
            previous = json.loads(record.read_text())["run_id"]
        except (OSError, ValueError, KeyError, TypeError):
            log.warning("no MLflow run recorded in %s: the new MLflow run %s holds the steps after iteration %d "
                        "only", record, info.run_id, resume_step)
    if previous is not None:
        previous = _replay_mlflow(client, previous, info, resume_step)
    record.parent.mkdir(parents=True, exist_ok=True)
    write_json(record, {"run_id": info.run_id, "experiment_id": info.experiment_id})
    if previous is not None:
        _retire_mlflow(client, previous, info.run_id)


def _replay_mlflow(client, previous: str, info, resume_step: int) -> str | None:
    """Copy run ``previous``'s params, tags and metric points of steps <= ``resume_step`` (the last value per step)
    into the new run; returns ``previous``, or None when the tracking store does not hold it."""
    from mlflow.entities import Metric, Param, RunTag, ViewType
    from mlflow.exceptions import MlflowException

    new = info.run_id
    client.set_tag(new, "memrl.resumed_from", previous)      # first: a cut-short replay is found by this tag
    try:
        old = client.get_run(previous)
    except MlflowException as err:
        log.warning("the MLflow run %s recorded in the run dir is not in the tracking store %s (%s): the new MLflow "
                    "run %s holds the steps after iteration %d only", previous, client.tracking_uri, err, new,
                    resume_step)
        return None
    # earlier continuations of the same run that were cut short before recording their id
    for orphan in client.search_runs([info.experiment_id], f"tags.`memrl.resumed_from` = '{previous}'",
                                     run_view_type=ViewType.ACTIVE_ONLY):
        if orphan.info.run_id != new:
            _retire_mlflow(client, orphan.info.run_id, new)
    params = [Param(k, v) for k, v in old.data.params.items()]
    tags = [RunTag(k, v) for k, v in old.data.tags.items()
            if not k.startswith(("mlflow.", "memrl.resumed_from", "memrl.continued_in"))]
    tags.append(RunTag("mlflow.runName", old.info.run_name))
    metrics = []
    for key in old.data.metrics:
        last: dict[int, Metric] = {}
        for m in sorted(client.get_metric_history(previous, key), key=lambda m: m.timestamp):
            if m.step <= resume_step:
                last[m.step] = m
        metrics += [Metric(key, last[s].value, last[s].timestamp, s) for s in sorted(last)]
    for i in range(0, len(params), _BATCH_PARAMS):
        client.log_batch(new, params=params[i:i + _BATCH_PARAMS])
    for i in range(0, len(tags), _BATCH_PARAMS):
        client.log_batch(new, tags=tags[i:i + _BATCH_PARAMS])
    for i in range(0, len(metrics), _BATCH_METRICS):
        client.log_batch(new, metrics=metrics[i:i + _BATCH_METRICS])
    log.info("MLflow: run %s continues run %s, whose %d metric points up to iteration %d it holds", new, previous,
             len(metrics), resume_step)
    return previous


def _retire_mlflow(client, run_id: str, successor: str) -> None:
    """Tag ``run_id`` as continued in ``successor``, mark it KILLED if it still reads RUNNING (its process is gone:
    the run dir's lock is ours) and soft-delete it."""
    client.set_tag(run_id, "memrl.continued_in", successor)
    if client.get_run(run_id).info.status == "RUNNING":
        client.set_terminated(run_id, status="KILLED")
    client.delete_run(run_id)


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
