"""The package runs without the repository: the wheel carries conf/ as ``memrl_trl.conf`` and the ``memrl-train``
command, a fresh venv runs an experiment from a folder with no conf/, and an editable install reads the checkout's
conf/ live. Everything is built offline from a copy of the sources (nothing is written into the checkout); the
fresh venvs see this interpreter's site-packages through a .pth file, added after the install so that pip never
sees (or touches) the project's own environment."""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
import yaml
from hydra.core.global_hydra import GlobalHydra

from memrl_trl import cli

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
#: what a build of the package reads: copied, so that the build's build/ and *.egg-info stay out of the checkout
SOURCES = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "memrl_trl", "conf")
#: a run of a few seconds whatever the default preset is
SMALL = ["experiment=paper", "iterations=1", "eval_interval=1", "env.num_trajectories=2", "env.horizon=6",
         "policy.hidden=8", "inner.steps=1", "evaluator.repeats=1", "progress=false"]


def _copy_sources(dst: Path) -> Path:
    dst.mkdir(parents=True)
    for name in SOURCES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dst / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, dst / name)
    return dst


def _env() -> dict:
    """A child's environment that cannot reach the checkout through PYTHONPATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "HYDRA_FULL_ERROR", "PYTHONHOME")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def _check(cmd: list, cwd: Path, timeout: float = 300, stderr: bool = False) -> str:
    """Run ``cmd``; its stdout (what the tests parse), plus its stderr (warnings, logs) with ``stderr=True``."""
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{cmd} exited with {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout + proc.stderr if stderr else proc.stdout


def _venv(path: Path, wheel: Path) -> Path:
    """A fresh venv with ``wheel`` installed (no dependencies), then the project's dependencies made visible."""
    _check([sys.executable, "-m", "venv", "--without-pip", path], cwd=path.parent)
    py = path / "bin" / "python"
    _check([sys.executable, "-m", "pip", "--python", py, "install", "--quiet", "--no-index", "--no-deps", wheel],
           cwd=path.parent)
    site = Path(_check([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], cwd=path.parent).strip())
    (site / "_memrl_trl_test_deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return path


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("wheel")
    src = _copy_sources(base / "src")
    _check([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-index", "--no-deps", "--no-build-isolation",
            "--wheel-dir", base / "dist", src], cwd=base)
    (found,) = (base / "dist").glob("memrl_trl-*.whl")
    return found


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    return _venv(tmp_path_factory.mktemp("venv") / "venv", wheel)


@pytest.mark.slow
def test_wheel_holds_every_config_and_subpackage_and_nothing_else(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "memrl_trl/conf/config.yaml" in names
    missing = [p for p in CONF.rglob("*.yaml") if f"memrl_trl/conf/{p.relative_to(CONF).as_posix()}" not in names]
    assert not missing, f"conf files left out of the wheel: {missing}"
    groups = {p.parent.relative_to(CONF).as_posix() for p in CONF.rglob("*.yaml")} - {"."}
    assert {"algo", "env", "inner", "evaluator", "experiment", "logger", "policy", "tasks"} <= groups
    for init in (ROOT / "memrl_trl").rglob("__init__.py"):
        assert init.relative_to(ROOT).as_posix() in names, f"subpackage {init.parent.name} left out of the wheel"
    assert {"memrl_trl/cli.py", "memrl_trl/__main__.py"} <= names
    tops = {n.split("/")[0] for n in names}
    assert all(t == "memrl_trl" or t.endswith(".dist-info") for t in tops), f"top-level entries {sorted(tops)}"
    assert not any(n.startswith(("tests/", "conf/")) for n in names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)         # pyproject.toml's MIT text
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert re.search(r"^\[console_scripts\]\s*\nmemrl-train = memrl_trl\.cli:main$", text, re.M), text


@pytest.mark.slow
@pytest.mark.parametrize("how", ["memrl-train", "python -m memrl_trl"])
def test_fresh_venv_runs_an_experiment_with_the_packaged_configs(venv, tmp_path, how):
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    py = venv / "bin" / "python"
    where = json.loads(_check([py, "-c", "import json, memrl_trl, memrl_trl.cli as c; "
                                         "print(json.dumps([memrl_trl.__file__, str(c.CONFIG_DIR)]))"], cwd=cwd))
    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert Path(where[0]) == site / "memrl_trl" / "__init__.py"      # not the checkout's memrl_trl
    assert Path(where[1]) == site / "memrl_trl" / "conf"

    run = tmp_path / "run"
    cmd = [venv / "bin" / "memrl-train"] if how == "memrl-train" else [py, "-m", "memrl_trl"]
    out = _check([*cmd, *SMALL, f"hydra.run.dir={run}"], cwd=cwd, stderr=True)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["iterations"] == 1 and 0.0 <= summary[summary["headline_metric"]] <= 1.0
    assert (run / "figures" / "learning_curve.png").stat().st_size > 0
    assert (run / "train.log").exists()                     # Hydra's job name is "train" whichever way it starts
    sources = yaml.safe_load((run / ".hydra" / "hydra.yaml").read_text())["hydra"]["runtime"]["config_sources"]
    assert {"path": str(site / "memrl_trl" / "conf"), "schema": "file", "provider": "main"} in sources
    assert f"summary in {run / 'summary.json'}" in out and f"figures in {run / 'figures'}" in out
    assert not (cwd / "outputs").exists() and list(cwd.iterdir()) == []


@pytest.mark.slow
def test_editable_install_reads_the_checkouts_conf(tmp_path):
    src = _copy_sources(tmp_path / "checkout")
    dist = tmp_path / "dist"
    _check([sys.executable, "-c", f"import setuptools.build_meta as b; b.build_editable({str(dist)!r})"], cwd=src)
    (editable,) = dist.glob("memrl_trl-*.whl")
    venv = _venv(tmp_path / "venv", editable)
    where = json.loads(_check([venv / "bin" / "python", "-c", "import json, memrl_trl, memrl_trl.cli as c; "
                               "print(json.dumps([memrl_trl.__file__, str(c.CONFIG_DIR)]))"], cwd=tmp_path))
    assert where == [str(src / "memrl_trl" / "__init__.py"), str(src / "conf")]
    # an edit of the checkout's conf/ after the install is what the command composes
    with open(src / "conf" / "config.yaml", "a") as f:
        f.write("\npackaging_probe: 4242\n")
    job = _check([venv / "bin" / "memrl-train", "--cfg", "job", "experiment=paper"], cwd=tmp_path)
    assert yaml.safe_load(job)["packaging_probe"] == 4242


# ---------------------------------------------------------------------------------------------------------------
# the command line in this checkout (the repository's editable install), in-process and fast


@pytest.fixture
def hydra_clear():
    """A clean Hydra, and the root logger as it was afterwards (Hydra's --info and --cfg configure logging)."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    GlobalHydra.instance().clear()
    yield
    GlobalHydra.instance().clear()
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
    root.setLevel(level)


def test_cli_composes_the_repository_conf_and_a_config_dir_on_top(hydra_clear, capsys):
    assert cli.CONFIG_DIR == CONF
    argv = list(sys.argv)
    assert cli.main(["--info", "searchpath", "--config-dir", str(ROOT / "examples" / "conf")]) is None
    assert sys.argv == argv
    rows = dict(re.findall(r"^\|\s*(\S+)\s*\|\s*(\S+)\s*\|$", capsys.readouterr().out, re.M))
    assert rows["main"] == f"file://{CONF}"
    assert rows["command-line"] == f"file://{ROOT / 'examples' / 'conf'}"


@pytest.mark.parametrize(("extra", "name"), [([], "train"), (["hydra.job.name=mine"], "mine")])
def test_cli_job_name_is_train_unless_given(hydra_clear, capsys, extra, name):
    # a flag after an override must still parse (an appended override once broke `algo.lam=1 --cfg job`)
    cli.main(["algo.lam=1", *extra, "--cfg", "hydra"])
    assert yaml.safe_load(capsys.readouterr().out)["hydra"]["job"]["name"] == name


def test_config_dir_prefers_the_packaged_copy(tmp_path, monkeypatch):
    package = tmp_path / "site-packages" / "memrl_trl"
    package.mkdir(parents=True)
    monkeypatch.setattr(cli, "__file__", str(package / "cli.py"))
    assert cli.config_dir() == tmp_path / "site-packages" / "conf"       # a checkout: conf/ beside the package
    (package / "conf").mkdir()
    (package / "conf" / "config.yaml").write_text("seed: 0\n")
    assert cli.config_dir() == package / "conf"                          # a wheel: the packaged copy


def test_main_refuses_a_package_without_configs(tmp_path, monkeypatch):
    monkeypatch.setattr(cli, "CONFIG_DIR", tmp_path)
    with pytest.raises(SystemExit, match=f"no config.yaml in {re.escape(str(tmp_path))}.*Reinstall"):
        cli.main(["iterations=1"])


def test_the_dev_extra_holds_the_notebook_tools_and_nbconvert_exports_a_notebook():
    """``pip install -e ".[dev]"`` brings what runs and converts the notebooks (nbconvert turns one into a script)."""
    import importlib

    import tomllib

    dev = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["dev"]
    names = {re.split(r"[<>=!~\[ ]", req, maxsplit=1)[0].lower() for req in dev}
    assert {"nbclient", "nbformat", "nbconvert", "ipykernel"} <= names, sorted(names)
    nbconvert = importlib.import_module("nbconvert")
    notebook = sorted((ROOT / "notebooks").glob("*.ipynb"))[0]
    script, _ = nbconvert.PythonExporter().from_filename(str(notebook))
    compile(script, notebook.name, "exec")          # the exported cells are Python
    assert "import" in script
