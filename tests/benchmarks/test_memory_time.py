import json
import subprocess
import sys

from tests.helpers import ROOT

ALGOS = {"memrl", "maml", "fomaml", "reptile", "multitask"}


def test_quick_memory_time_benchmark_writes_json_and_png(tmp_path):
    proc = subprocess.run([sys.executable, "benchmarks/memory_time.py", "--quick", "--out", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| width | K |" in proc.stdout
    report = json.loads((tmp_path / "memory_time.json").read_text())
    assert {"machine", "setting", "command", "results", "targets"} <= set(report)
    results = report["results"]
    assert {(r["algo"], r["width"], r["K"]) for r in results} == {
        (a, w, k) for a in ALGOS for w in (16, 64) for k in (1, 4)}
    for r in results:
        assert "error" not in r, r
        assert r["peak_mb"] > 0 and r["median_s"] > 0 and r["peak_reset"]
    # MAML keeps every inner step's graph: its peak grows with K while MEMRL's does not grow as much.
    by = {(r["algo"], r["width"], r["K"]): r["peak_mb"] for r in results}
    assert by["maml", 64, 4] > by["maml", 64, 1]
    assert (tmp_path / "memory_time.png").read_bytes()[:4] == b"\x89PNG"
