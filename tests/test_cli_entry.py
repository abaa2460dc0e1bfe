"""The ``memrl-train`` console script finds a user's own module in the current directory, as ``python -m`` does.

A console script's ``sys.path`` starts with its own folder (``.venv/bin``), not the current directory, so without
:func:`memrl_trl.cli._put_cwd_on_path` an ``env._target_=my_env.make`` beside the user fails to import there and
works under ``python -m memrl_trl``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tests.helpers import ROOT, TINY

#: what pip writes as the ``memrl-train`` script (its folder, not the cwd, is sys.path[0] when it runs)
CONSOLE_SCRIPT = "import sys\nfrom memrl_trl.cli import main\nsys.exit(main())\n"
USER_ENV = ("from memrl_trl.envs import GridNavigationEnv\n\n\n"
            "def make(**kwargs):\n    return GridNavigationEnv(**kwargs)\n")


def test_console_script_imports_a_users_env_module_from_the_current_directory(tmp_path):
    (tmp_path / "bin").mkdir()
    script = tmp_path / "bin" / "memrl-train"
    script.write_text(CONSOLE_SCRIPT)
    (tmp_path / "my_user_env.py").write_text(USER_ENV)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(script), *TINY, "iterations=1", "logger=none",
                           "env._target_=my_user_env.make", f"hydra.run.dir={run_dir}"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "headline_metric" in json.loads((run_dir / "summary.json").read_text())


def test_the_current_directory_goes_on_sys_path_once(tmp_path, monkeypatch):
    from memrl_trl import cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    cli._put_cwd_on_path()
    cli._put_cwd_on_path()
    assert sys.path.count(str(tmp_path)) == 1 and sys.path[0] == str(tmp_path)
