from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from tests.helpers import ROOT

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path: Path, monkeypatch):
    monkeypatch.setenv("MEMRL_NB_ITERATIONS", "2")
    monkeypatch.setenv("MEMRL_NB_OVERRIDES", "env.horizon=6 env.num_trajectories=3 policy.hidden=8 inner.steps=2")
    nb = nbformat.read(path, as_version=4)
    # the kernel inherits this process's environment, monkeypatched variables included
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    assert any("image/png" in o.get("data", {}) for o in outputs), "the notebook shows no figure"
