"""The Hydra launcher configs of ``conf/hydra/launcher/`` (the ``launchers`` extra) run real sweeps.

``local_parallel`` (joblib) and ``slurm_local`` (submitit's local executor, the path ``slurm`` takes on a cluster)
each run a two-point sweep of ``train.py -m``: both jobs must write their summary, record the swept value in their
``.hydra/config.yaml``, name the plugin's launcher in ``.hydra/hydra.yaml``, and run outside the launching process
(the pid each job's trainer records in ``config_history.json``). ``slurm`` itself needs a cluster: its sbatch script
is rendered by submitit with stand-in ``srun``/``sbatch`` commands that only record what they were given, and its
flags are checked against the config's fields. Without a plugin installed, choosing its config must fail (not fall
back to Hydra's one-at-a-time launcher) and name the plugin and the extra to install.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests.helpers import CONF, ROOT

#: the brief's tiny run: each job of a sweep takes a few seconds
TINY_SWEEP = ["experiment=paper", "iterations=2", "eval_interval=2", "checkpoint_interval=1", "progress=false",
              "env.num_trajectories=3", "env.horizon=6", "policy.hidden=8", "inner.steps=2", "logger=none"]
INSTALL = 'pip install -e ".[launchers]"'


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:          # no hydra_plugins package at all: no Hydra plugin is installed
        return False


needs_joblib = pytest.mark.skipif(not _installed("hydra_plugins.hydra_joblib_launcher"),
                                  reason=f"hydra-joblib-launcher is not installed ({INSTALL})")
needs_submitit = pytest.mark.skipif(not _installed("hydra_plugins.hydra_submitit_launcher"),
                                    reason=f"hydra-submitit-launcher is not installed ({INSTALL})")


def _sweep(launcher: str, sweep_dir: Path) -> int:
    """Run a two-point sweep (algo.lam=0.5,1) through ``hydra/launcher=<launcher>``; return the launcher's pid."""
    proc = subprocess.Popen([sys.executable, "train.py", "-m", f"hydra/launcher={launcher}", *TINY_SWEEP,
                             "algo.lam=0.5,1", f"hydra.sweep.dir={sweep_dir}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-3000:]
    return proc.pid


def _check_jobs(sweep_dir: Path, target: str, launcher_pid: int) -> list[int]:
    """Both jobs' run dirs hold a summary and their swept value; return the pids the jobs' trainers recorded."""
    runs = sorted(p.parent for p in sweep_dir.glob("*/summary.json"))
    assert [r.name for r in runs] == ["0", "1"]
    lams = sorted(OmegaConf.load(r / ".hydra" / "config.yaml").algo.lam for r in runs)
    assert lams == [0.5, 1.0]
    for run in runs:
        assert OmegaConf.load(run / ".hydra" / "hydra.yaml").hydra.launcher._target_ == target
        assert "headline_metric" in json.loads((run / "summary.json").read_text())
    pids = [json.loads((r / "config_history.json").read_text())[0]["pid"] for r in runs]
    assert launcher_pid not in pids, f"jobs ran inside the launching process ({launcher_pid}): {pids}"
    return pids


@pytest.mark.slow
@pytest.mark.parametrize(("launcher", "target"), [
    pytest.param("local_parallel", "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
                 marks=needs_joblib, id="local_parallel"),
    pytest.param("slurm_local", "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher",
                 marks=needs_submitit, id="slurm_local"),
])
def test_a_sweep_runs_each_job_in_its_own_process(tmp_path, launcher, target):
    pid = _sweep(launcher, tmp_path)
    pids = _check_jobs(tmp_path, target, pid)
    # two jobs of seconds each: joblib's n_jobs=2 gives each worker one job (one worker would run them one after
    # another), submitit starts one process per job
    assert len(set(pids)) == 2, pids
    if launcher == "slurm_local":
        # submitit's own record of each job: its log folder under the sweep dir, named by the job id
        assert len([d for d in (tmp_path / ".submitit").iterdir() if list(d.glob("*_result.pkl"))]) == 2


def _launcher_cfg(name: str, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"hydra/launcher={name}", *overrides], return_hydra_config=True)
    return cfg.hydra


@needs_joblib
def test_local_parallel_composes_onto_the_projects_sweep_dirs(tmp_path):
    hydra = _launcher_cfg("local_parallel", f"hydra.sweep.dir={tmp_path}")
    assert hydra.launcher._target_ == "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
    assert hydra.launcher.n_jobs == 2
    # conf/config.yaml's sweep layout, untouched by the launcher: <sweep dir>/<job num>
    assert OmegaConf.to_container(hydra.sweep) == {"dir": str(tmp_path), "subdir": "${hydra.job.num}"}


@needs_submitit
def test_slurm_configs_compose_with_their_submitit_folder_under_the_sweep_dir(tmp_path):
    for name, target in (("slurm", "SlurmLauncher"), ("slurm_local", "LocalLauncher")):
        hydra = _launcher_cfg(name, f"hydra.sweep.dir={tmp_path}")
        assert hydra.launcher._target_ == f"hydra_plugins.hydra_submitit_launcher.submitit_launcher.{target}"
        assert hydra.launcher.submitit_folder == f"{tmp_path}/.submitit/%j"
        assert (hydra.launcher.cpus_per_task, hydra.launcher.tasks_per_node) == (1, 1)


_RECORD = "#!/bin/sh\n" 'cp "$1" "$SBATCH_RECORD"\n' "echo 'Submitted batch job 4242'\n"


@needs_submitit
def test_slurm_config_becomes_the_sbatch_flags_it_documents(tmp_path, monkeypatch):
    """conf/hydra/launcher/slurm.yaml's fields, passed to submitit as the plugin passes them, become these flags."""
    import submitit
    from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for cmd, text in (("srun", "#!/bin/sh\nexit 0\n"), ("sbatch", _RECORD)):
        (bin_dir / cmd).write_text(text)
        (bin_dir / cmd).chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("SBATCH_RECORD", str(tmp_path / "job.sh"))

    hydra = _launcher_cfg("slurm", f"hydra.sweep.dir={tmp_path / 'sweep'}", "hydra.launcher.partition=cpu",
                          'hydra.launcher.setup=["source .venv/bin/activate"]')
    params = OmegaConf.to_container(hydra.launcher, resolve=True)
    params.pop("_target_")
    # what the plugin's SlurmLauncher.launch does with them (hydra-submitit-launcher 1.2)
    executor = submitit.AutoExecutor(cluster="slurm", folder=params.pop("submitit_folder"),
                                     slurm_max_num_timeout=params.pop("max_num_timeout"))
    base = set(OmegaConf.structured(BaseQueueConf).keys())
    executor.update_parameters(**{k if k in base else f"slurm_{k}": v for k, v in params.items()})
    jobs = executor.map_array(abs, [-1, -2, -3])
    assert [j.job_id for j in jobs] == ["4242_0", "4242_1", "4242_2"]

    script = (tmp_path / "job.sh").read_text().splitlines()
    flags = {line.removeprefix("#SBATCH ") for line in script if line.startswith("#SBATCH ")}
    assert {"--partition=cpu", "--time=60", "--cpus-per-task=1", "--mem=4GB", "--nodes=1", "--ntasks-per-node=1",
            "--job-name=train", "--array=0-2%3"} <= flags
    assert not any(f.startswith("--gpus-per-node") for f in flags)     # null: no GPU asked for
    srun = next(i for i, line in enumerate(script) if line.startswith("srun "))
    assert script.index("source .venv/bin/activate") < srun


@pytest.mark.parametrize(("launcher", "plugin"), [("local_parallel", "hydra-joblib-launcher"),
                                                  ("slurm_local", "hydra-submitit-launcher")])
def test_a_launcher_without_its_plugin_fails_and_names_what_to_install(tmp_path, launcher, plugin):
    """No silent fallback to Hydra's basic launcher: the sweep stops before any job, naming the plugin and extra."""
    hide = ("import sys\ntry:\n    import hydra_plugins\n    hydra_plugins.__path__ = []   # as if no plugin were "
            "installed\nexcept ImportError:\n    pass\nfrom memrl_trl.cli import main\nmain(sys.argv[1:])\n")
    proc = subprocess.run([sys.executable, "-c", hide, "-m", f"hydra/launcher={launcher}", *TINY_SWEEP,
                           "algo.lam=0.5,1", f"hydra.sweep.dir={tmp_path}"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0
    assert f"hydra/launcher={launcher} needs the Hydra plugin {plugin}" in proc.stderr
    assert 'pip install "memrl-trl[launchers]"' in proc.stderr
    assert not list(tmp_path.glob("*/summary.json"))


@needs_submitit
@pytest.mark.slow
def test_a_job_of_two_submitit_tasks_trains_as_two_processes_and_ends_with_one_process_w(tmp_path):
    """``hydra.launcher.tasks_per_node=2``: submitit starts the job twice; the trainer turns the tasks into ranks 0
    and 1 of one process group (submitit's TorchDistributedEnvironment), so the job is one run split in two, and
    it ends with the w, the evaluations and the metrics of the same run in one process."""
    from memrl_trl.trainer import train
    from tests.helpers import assert_same_run, compose_cfg

    args = [*TINY_SWEEP, "iterations=3", "eval_interval=3"]
    proc = subprocess.run([sys.executable, "train.py", "-m", "hydra/launcher=slurm_local",
                           "hydra.launcher.tasks_per_node=2", *args, f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    run = tmp_path / "sweep" / "0"
    assert json.loads((run / "config_history.json").read_text())[-1]["processes"] == 2
    train(compose_cfg(args), tmp_path / "one")
    assert_same_run(tmp_path / "one", run)


def test_no_hydra_plugins_package_at_all_still_names_the_extra(monkeypatch):
    """A wheel installed without extras has no ``hydra_plugins`` package: ``find_spec`` of a submodule then raises
    ModuleNotFoundError for the parent, which must become the message naming the extra, not a traceback."""
    from memrl_trl import cli

    def find_spec(name, *args, **kwargs):
        raise ModuleNotFoundError(f"No module named {name.partition('.')[0]!r}", name=name.partition(".")[0])

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)
    for launcher, plugin in (("local_parallel", "hydra-joblib-launcher"), ("slurm", "hydra-submitit-launcher")):
        with pytest.raises(SystemExit) as err:
            cli._check_launcher(["-m", f"hydra/launcher={launcher}", "algo.lam=0.5,1"])
        assert f"hydra/launcher={launcher} needs the Hydra plugin {plugin}" in str(err.value.code)
        assert 'pip install "memrl-trl[launchers]"' in str(err.value.code)
    cli._check_launcher(["algo.lam=1"])          # no launcher chosen: nothing is looked up, nothing refused
