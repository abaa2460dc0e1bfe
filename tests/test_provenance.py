"""experiments/provenance.py: each result file's commit, clean tree and per-task streams, read from git."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import provenance  # noqa: E402

pytestmark = pytest.mark.skipif(not (ROOT / ".git").exists(), reason="not a git checkout")


def _rev(spec: str) -> str:
    return subprocess.run(["git", "rev-parse", "--short", spec], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout.strip()


def test_clean_dirty_before_and_after_the_streams(tmp_path):
    head, before = _rev("HEAD"), _rev(f"{provenance.STREAMS}^")
    cases = {"now.json": {"commit": head},
             "dirty.json": {"commit": f"{head} (+ uncommitted changes)"},
             "old.json": {"machine": {"git": f"{before}-dirty"}},
             "ba.json": {"commits": {"before": before, "after": head}},
             "none.json": {"command": "python x.py"}}
    got = {}
    for name, data in cases.items():
        (tmp_path / name).write_text(json.dumps(data))
        got[name] = provenance.describe(tmp_path / name)
    assert (got["now.json"]["clean"], got["now.json"]["with_streams"]) == (True, True)
    assert (got["dirty.json"]["clean"], got["dirty.json"]["with_streams"]) == (False, True)
    assert got["old.json"]["commit"] == before
    assert (got["old.json"]["clean"], got["old.json"]["with_streams"]) == (False, False)
    assert got["ba.json"]["commit"] == head and got["ba.json"]["clean"]
    assert got["none.json"]["commit"] is None and got["none.json"]["command"] == "python x.py"


def test_the_table_lists_every_result_file(tmp_path):
    rows = provenance.main(["--out", str(tmp_path)])
    files = {str(f.relative_to(ROOT)) for folder in provenance.FOLDERS for f in (ROOT / folder).glob("*.json")
             if f.name != "provenance.json"}
    assert {r["file"] for r in rows} == files
    assert (tmp_path / "provenance.md").read_text().count("\n| [") == len(files)
