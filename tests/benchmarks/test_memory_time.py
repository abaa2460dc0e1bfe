import pytest

from tests.helpers import run_quick_benchmark

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow

ALGOS = {"memrl", "maml", "fomaml", "reptile", "multitask"}


def test_quick_memory_time_benchmark_writes_json_and_png(tmp_path):
    stdout, report = run_quick_benchmark("memory_time", tmp_path)
    assert "| width | K |" in stdout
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
