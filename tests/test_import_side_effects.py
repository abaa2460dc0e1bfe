"""Importing memrl_trl changes no global state of the process that imports it (a notebook, a user's script): not
matplotlib's backend, torch's threads or random stream, the logging configuration, the warnings filters, the
signal handlers or the environment. A run sets what it needs when it starts (``train()``: ``cfg.num_threads`` and
the seed). Registering the gymnasium ids is the one intended effect. The figures are still written as PNGs.

The check runs in a fresh interpreter, which first imports the dependencies themselves (torch, torchrl and
gymnasium add warnings filters of their own on import), then records the state, imports every module of
memrl_trl, draws the figures of :mod:`memrl_trl.plotting` on tiny data, and records the state again.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, logging, os, pkgutil, signal, sys, warnings
from pathlib import Path

import matplotlib
matplotlib.use("svg")            # a backend that is not the headless default, as a notebook's inline one would be
import gymnasium, hydra, numpy, omegaconf, tensordict, torch, torchrl, tqdm
torch.set_num_threads(3)         # neither the machine's default nor the configs' num_threads: 1


def state():
    loggers = logging.Logger.manager.loggerDict
    return {
        "backend": matplotlib.get_backend(),
        "pyplot imported": "matplotlib.pyplot" in sys.modules,
        "torch threads": torch.get_num_threads(),
        "torch interop threads": torch.get_num_interop_threads(),
        "torch rng": torch.random.get_rng_state().tolist()[:64] + [int(torch.random.get_rng_state().sum())],
        "torch default dtype": str(torch.get_default_dtype()),
        "torch grad enabled": torch.is_grad_enabled(),
        "root handlers": [repr(h) for h in logging.getLogger().handlers],
        "root level": logging.getLogger().level,
        "logging disabled": logging.root.manager.disable,
        "handlers of memrl_trl loggers": sorted(n for n, lg in loggers.items()
                                                if n.startswith("memrl_trl") and getattr(lg, "handlers", None)),
        "warnings filters": [repr(f) for f in warnings.filters],
        "signal handlers": [repr(signal.getsignal(s)) for s in (signal.SIGINT, signal.SIGTERM)],
        "environ": dict(os.environ),
    }


before = state()
import memrl_trl
names = sorted(m.name for m in pkgutil.walk_packages(memrl_trl.__path__, "memrl_trl.")
               if not m.name.endswith("__main__"))
for name in ["memrl_trl.trainer", "memrl_trl.evaluate", "memrl_trl.plotting", "memrl_trl.envs", *names]:
    __import__(name)
after_import = state()

from memrl_trl import plotting
out = Path(sys.argv[1])
history = [{"iteration": t, "mean": {"normalized_adapted_return": 0.2 + t / 10, "normalized_meta_return": 0.1}}
           for t in (0, 1, 2)]
plotting.plot_learning_curve(history, "normalized_adapted_return", out / "learning_curve.png")
curves = {"memrl": {"steps": [0, 1, 2], "normalized_return_mean": [0.1, 0.5, 0.7]}}
plotting.plot_adaptation_curves(curves, out / "adaptation_curves.png", K=1)
entry = {"iteration": 0, "goal": [[1, 1], [-1, 0]], "paths": [[(0, 0), (1, 0), (1, 1)], [(0, 0), (-1, 0)]]}
from memrl_trl.envs.plots import grid as grid_plots
grid_plots.plot_navigation(entry, dict(entry, iteration=2), 2, out / "navigation.png")
after_plots = state()
print("STATE " + json.dumps({"before": before, "after import": after_import, "after plots": after_plots,
                             "modules": names}))
'''


def _png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's signature and IHDR chunk (PNG spec, section 11.2.2)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.mark.slow          # a fresh interpreter importing torch, torchrl and every module: ~7 s
def test_importing_memrl_trl_changes_no_global_state_and_figures_are_pngs(tmp_path):
    proc = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("STATE ")]
    result = json.loads(line[len("STATE "):])
    before = result["before"]
    assert before["backend"] == "svg" and before["torch threads"] == 3 and not before["pyplot imported"]
    assert {"memrl_trl.cli", "memrl_trl.trainer", "memrl_trl.evaluators", "memrl_trl.envs.grid_navigation",
            "memrl_trl.meta.memrl"} <= set(result["modules"])
    for when in ("after import", "after plots"):
        changed = {k: (before[k], v) for k, v in result[when].items() if v != before[k]}
        assert not changed, f"{when}: {changed}"
    # figsize x dpi=120 of each figure function
    assert _png_size(tmp_path / "learning_curve.png") == (780, 504)
    assert _png_size(tmp_path / "adaptation_curves.png") == (780, 504)
    assert _png_size(tmp_path / "navigation.png") == (1200, 600)
