"""Meta-train a policy from the command line: ``memrl-train [overrides]``, ``python -m memrl_trl [overrides]``, or
in a checkout of the repository ``python train.py [overrides]`` (all three run :func:`main`); a sweep with ``-m``,
e.g. ``memrl-train -m algo.lam=0.5,1,2``.

The configs are :data:`CONFIG_DIR`: the repository's top-level ``conf/`` in a checkout or an editable install, and
the copy of it that the wheel ships as the package ``memrl_trl.conf`` after ``pip install``. Groups and presets of
your own come in with ``--config-dir DIR``, a folder laid out like ``conf/`` (e.g. ``examples/conf``).

Several processes: ``torchrun --nproc_per_node=N train.py [overrides]`` splits every meta-batch's tasks across N
processes (:mod:`memrl_trl.distributed`). Rank 0 writes the run directory; the other ranks get no directory of
their own and log only warnings and errors, to stdout, prefixed with their rank.

Exit codes: 0 done; 2 refused input (a config value out of range, a logger whose package is not installed, a
checkpoint that is corrupt, foreign or does not fit the config, ``iterations`` below the checkpoint's iteration, a
run dir in use by another run, a file of the run dir that cannot be written, e.g. on a full disk); 3 the run diverged
(a NaN or Inf; the checkpoint keeps the last finite iteration); 130 / 143 interrupted by SIGINT / SIGTERM (the last
complete iteration is saved: run the same command again to resume); 4 another process of a torchrun job died (rank 0
saved the last complete iteration: run the same command again to resume). A refused command leaves an existing run
dir byte for byte as it was: Hydra writes nothing there (``hydra.output_subdir: null``, no log file), and the run
writes ``.hydra/`` and ``train.log`` itself once it holds the lock (:func:`record_command`). Hydra's own refusals
(an unknown key such as ``algo.lamda=1``, an unknown option such as ``algo=memrll`` or ``experiment=nope``, an
override it cannot parse) come before the run starts: Hydra prints its message and the command exits with 2 as well.
Set HYDRA_FULL_ERROR=1 for the traceback of a refusal. In a sweep (``-m``) a failed job raises instead, so that Hydra
runs the other jobs first and then reports it.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

__all__ = ["CONFIG_DIR", "EXIT_DIVERGED", "EXIT_REFUSED", "compose_config", "config_dir", "main", "record_command",
           "run"]

log = logging.getLogger(__name__)

#: the exit codes of a run that was refused before it started, of one that diverged, and of a process of a torchrun
#: job whose peers were lost
EXIT_REFUSED, EXIT_DIVERGED, EXIT_LOST = 2, 3, 4


def config_dir() -> Path:
    """The folder holding ``config.yaml`` and the config groups.

    ``memrl_trl/conf`` when it exists (a wheel install: pyproject.toml ships the repository's ``conf/`` there), else
    the ``conf/`` beside the package (a checkout or an editable install, where ``conf/`` stays at the repository's
    top level).
    """
    package = Path(__file__).resolve().parent
    packaged = package / "conf"
    return packaged if (packaged / "config.yaml").is_file() else package.parent / "conf"


#: the configs :func:`main` composes (see :func:`config_dir`)
CONFIG_DIR = config_dir()


def compose_config(*overrides: str, config_dir: str | os.PathLike | None = None) -> DictConfig:
    """The run config that ``memrl-train *overrides`` (or ``python train.py *overrides``) would run, for a notebook or
    a script: pass it to :func:`memrl_trl.trainer.train`.

    Args:
        overrides: Hydra overrides as on the command line, e.g. ``"experiment=paper"``, ``"inner=adam"``,
            ``"algo.lam=1"``.
        config_dir: a folder laid out like ``conf/`` with groups of your own, searched before the packaged configs
            (what ``--config-dir`` does on the command line).

    Example:
        >>> from memrl_trl.cli import compose_config
        >>> cfg = compose_config("experiment=paper", "inner=adam")
        >>> (cfg.inner.steps, cfg.inner.beta, cfg.algo.lam)
        (8, 0.05, 2.0)
    """
    from hydra import compose, initialize_config_dir

    extra = [] if config_dir is None else [f"hydra.searchpath=[file://{Path(config_dir).resolve()}]"]
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=[*extra, *overrides])


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.get().mode == RunMode.MULTIRUN


#: whether Hydra reached the task function in this process (:func:`main` tells Hydra's own refusals, which come
#: before it, from a run that failed)
_task_started = False


@hydra.main(config_path=str(CONFIG_DIR), config_name="config", version_base="1.3")
def run(cfg: DictConfig) -> float:
    """Hydra's task function: one run of :func:`memrl_trl.trainer.train` on the composed ``cfg``.

    Returns the evaluator's headline metric (mean over tasks) so that Hydra sweepers (e.g. Optuna) can optimise it.
    Called without arguments it parses ``sys.argv`` as Hydra does; :func:`main` is the entry point to call.
    """
    # imported here, not at the top, so that importing the CLI (e.g. to read CONFIG_DIR) stays light
    from memrl_trl.distributed import ProcessGroupLost
    from memrl_trl.rundir import RunDirBusy
    from memrl_trl.trainer import train
    from memrl_trl.validation import NonFiniteError

    global _task_started
    _task_started = True
    handlers: list[logging.Handler] = []
    try:
        try:
            summary = train(cfg, on_start=lambda out: handlers.extend(record_command(out, cfg)))
        except KeyboardInterrupt as err:          # RunInterrupted: SIGINT or SIGTERM, after saving
            raise SystemExit(getattr(err, "exit_code", 130)) from None
        except ProcessGroupLost as err:
            log.error("%s", err)
            raise SystemExit(EXIT_LOST) from None
        except (ValueError, ImportError, RunDirBusy, NonFiniteError, OSError) as err:
            # ImportError: a logger's package; OSError: a file of the run dir that cannot be read or written (a
            # full disk, a folder where a file should be). In a sweep, Hydra runs the other jobs first and then
            # reports this one; a single run says why and exits.
            if _multirun() or os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            log.error("%s", _describe_error(err))
            raise SystemExit(EXIT_DIVERGED if isinstance(err, NonFiniteError) else EXIT_REFUSED) from None
    finally:
        for handler in handlers:
            logging.getLogger().removeHandler(handler)
            handler.close()
    return summary[summary["headline_metric"]]


def _describe_error(err: BaseException) -> str:
    """The message of a refusal; an ``OSError`` also names the file and what to do (torch's own say neither)."""
    from memrl_trl.checkpoint import CheckpointWriteError

    if not isinstance(err, OSError) or isinstance(err, CheckpointWriteError):
        return str(err)
    where = f" ({err.filename})" if getattr(err, "filename", None) else ""
    return (f"the run could not read or write a file of its run dir{where}: {err}. Free disk space (or raise the "
            f"file size limit), make the run dir's paths ordinary files and folders, and run the same command "
            f"again: the checkpoint holds the last complete iteration.")


def record_command(out: Path, cfg: DictConfig) -> list[logging.Handler]:
    """What Hydra would write before the task function, written by the run once it holds ``out``'s lock, so that
    a refused or concurrent command leaves another run's files as they were: ``.hydra/config.yaml`` (the task
    config, unresolved), ``.hydra/hydra.yaml`` and ``.hydra/overrides.yaml`` (the command's overrides), each
    written atomically, and ``<job name>.log`` (``train.log``), opened for appending with Hydra's file format.

    Returns the log handler added to the root logger (none when Hydra's own file handler already writes there,
    e.g. with ``hydra/job_logging=default``), for the caller to remove at the end of the run.
    """
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from memrl_trl.rundir import write_text

    hydra_cfg = HydraConfig.instance().cfg              # {"hydra": ...}, as Hydra saves it
    folder = out / ".hydra"
    folder.mkdir(exist_ok=True)
    write_text(folder / "config.yaml", OmegaConf.to_yaml(cfg))
    write_text(folder / "hydra.yaml", OmegaConf.to_yaml(hydra_cfg))
    write_text(folder / "overrides.yaml", OmegaConf.to_yaml(hydra_cfg.hydra.overrides.task))
    path = (out / f"{hydra_cfg.hydra.job.name}.log").resolve()
    root = logging.getLogger()
    if any(isinstance(h, logging.FileHandler) and Path(h.baseFilename) == path for h in root.handlers):
        return []
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"))
    root.addHandler(handler)
    return [handler]


#: the Hydra launcher plugin behind each launcher option (conf/hydra/launcher/ and the plugins' own names)
LAUNCHER_PLUGINS = {
    **dict.fromkeys(("local_parallel", "joblib"), ("hydra_plugins.hydra_joblib_launcher", "hydra-joblib-launcher")),
    **dict.fromkeys(("slurm", "slurm_local", "submitit_slurm", "submitit_local"),
                    ("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher")),
}


def _check_launcher(args: list[str]) -> None:
    """Refuse ``hydra/launcher=X`` when X's plugin is missing, naming the extra (Hydra itself says only that it
    could not load the config)."""
    import importlib.util

    for arg in args:
        key, _, option = arg.lstrip("+").partition("=")
        if key == "hydra/launcher" and option in LAUNCHER_PLUGINS:
            module, package = LAUNCHER_PLUGINS[option]
            try:
                found = importlib.util.find_spec(module) is not None
            except ModuleNotFoundError:     # no hydra_plugins package at all (a wheel installed without extras)
                found = False
            if not found:
                raise SystemExit(f"hydra/launcher={option} needs the Hydra plugin {package}, which is not installed: "
                                 f'pip install "memrl-trl[launchers]" (or pip install {package}).')


def _check_sweep(args: list[str]) -> None:
    """Compose and check every job of a sweep (``-m``) before the first one runs: Hydra composes each job only when
    it launches it, so an unknown option or a value out of range in the fifth job would show only after four runs.
    Refused with exit code 2, naming the job's overrides. Other sweepers (``hydra/sweeper=...``), other flags
    (``--config-dir``) and overrides this cannot expand are left to Hydra."""
    if not any(a in ("-m", "--multirun") for a in args):
        return
    overrides = [a for a in args if not a.startswith("-")]
    # another sweeper, or a flag beside -m (--config-dir DIR, --cfg job, ...): not this check's business
    if any(a.startswith("-") and a not in ("-m", "--multirun") for a in args) or \
            any(o.lstrip("+~").startswith("hydra/sweeper") for o in overrides):
        return
    try:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.override_parser.overrides_parser import OverridesParser

        ours = [o for o in overrides if not o.lstrip("+~").startswith(("hydra.", "hydra/"))]
        parsed = OverridesParser.create().parse_overrides(ours)
        jobs = BasicSweeper.split_arguments(parsed, None)[0]
        swept = {o.get_key_element() for o in parsed if o.is_sweep_override()}
    except Exception:               # let Hydra say what it cannot parse, in its own words
        return
    from memrl_trl.validation import check_run_config

    for i, job in enumerate(jobs):
        try:
            check_run_config(compose_config(*job))
        except Exception as err:
            what = f"{type(err).__name__}: " if not isinstance(err, ValueError) else ""
            values = " ".join(o for o in job if o.partition("=")[0] in swept)
            # before Hydra configures logging: the command's own one line on stderr, as Hydra's refusals are
            sys.stderr.write(f"memrl-train: sweep job {i} of {len(jobs)} ({values}) cannot run: {what}"
                             f"{(str(err).splitlines() or [''])[0].rstrip('.')}. No job was started; fix it or drop "
                             f"it from the sweep.\n")
            raise SystemExit(EXIT_REFUSED) from None


def _put_cwd_on_path() -> None:
    """Put the current directory first on ``sys.path``, as ``python -m memrl_trl`` has it, so that a ``_target_``
    in the user's own module beside them (``env._target_=my_env.make``) imports under the ``memrl-train`` console
    script too (whose ``sys.path`` starts with the script's folder, ``.venv/bin``, instead)."""
    cwd = os.getcwd()
    if not any(os.path.abspath(p or os.curdir) == cwd for p in sys.path):
        sys.path.insert(0, cwd)


def _process_args(args: list[str]) -> list[str]:
    """The command line of this process of a torchrun job: rank 0's as given; the other ranks' with no run directory
    or log file of their own (``hydra.run.dir=.``, no ``.hydra/``), warnings and errors only, prefixed by the rank."""
    from memrl_trl.distributed import launched_world_size

    if launched_world_size() <= 1:
        return args
    if any(a in ("-m", "--multirun") or a.startswith("--multirun") for a in args):
        raise SystemExit("memrl-train: a sweep (-m) cannot run inside a torchrun job, whose processes would each run "
                         "the whole sweep; launch one torchrun job per run, or sweep distributed runs with "
                         "hydra/launcher=slurm and hydra.launcher.tasks_per_node=N (docs/scale_out.md).")
    rank = int(os.environ.get("RANK", "0"))
    if rank == 0:
        return args
    return [*args, "hydra.run.dir=.", "hydra.output_subdir=null", "hydra/job_logging=stdout",
            "hydra.job_logging.root.level=WARNING",
            f"hydra.job_logging.formatters.simple.format='[rank {rank}] %(levelname)s %(message)s'"]


def main(argv: list[str] | None = None) -> None:
    """Run the command line ``argv`` (default ``sys.argv[1:]``): Hydra overrides and flags, as for ``train.py``.

    Exits with the codes of the module docstring; returns None when the run (or sweep) is done, so that the
    ``memrl-train`` console script exits with 0.
    """
    if not (CONFIG_DIR / "config.yaml").is_file():
        raise SystemExit(f"memrl-train: no config.yaml in {CONFIG_DIR}; the package was installed without its "
                         "configs. Reinstall it (pip install memrl-trl, or pip install -e . in a checkout).")
    args = list(sys.argv[1:] if argv is None else argv)
    _check_launcher(args)
    _put_cwd_on_path()
    _check_sweep(args)
    args = _process_args(args)
    global _task_started
    saved = sys.argv
    sys.argv = [saved[0] if saved else "memrl-train", *args]      # Hydra reads its command line from sys.argv
    _task_started = False
    try:
        run()
    except SystemExit as err:
        # Hydra exits with 1 after printing why it could not compose the config (an unknown key, option or
        # preset, an override it cannot parse); that is refused input, exit code 2 as the docstring says
        if err.code == 1 and not _task_started:
            raise SystemExit(EXIT_REFUSED) from None
        raise
    finally:
        sys.argv = saved
