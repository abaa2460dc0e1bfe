"""Where every published number comes from: each result file's commit, whether its tree was clean, and whether
it was measured with the per-task random streams.

    python experiments/provenance.py          # writes docs/results/provenance.{json,md}

A result file (``docs/results``, ``experiments/results``, ``benchmarks/results``) records the commit its script
ran at (``commit``, or ``machine.git`` for the older benchmark files), with " (+ uncommitted changes)" or
"-dirty" when the tree held changes. A commit before :data:`STREAMS` trained on torch's global generators:
a script run on today's code gives another draw of the same experiment, which
``experiments/compare_draws.py`` compares with the published one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, write_result  # noqa: E402

#: the commit that gave each task slot its own random stream (memrl_trl/streams.py): every training trajectory
#: changed there
STREAMS = "3c92982"
FOLDERS = ("docs/results", "experiments/results", "benchmarks/results")


def recorded_commit(data: dict) -> str | None:
    """``commit``; ``machine.git`` (the older benchmark files); ``commits.after`` (before_after.py's checkout)."""
    machine, commits = data.get("machine"), data.get("commits")
    return (data.get("commit") or (machine.get("git") if isinstance(machine, dict) else None)
            or (commits.get("after") if isinstance(commits, dict) else None))


def _git(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)


def describe(path: Path) -> dict:
    """One result file's provenance (``commit`` None where the file records none)."""
    data = json.loads(path.read_text())
    name = str(path.relative_to(ROOT)) if ROOT in path.parents else str(path)
    recorded = recorded_commit(data) if isinstance(data, dict) else None
    if not isinstance(recorded, str):
        return {"file": name, "commit": None, "date": "", "clean": False,
                "with_streams": False, "command": data.get("command", "") if isinstance(data, dict) else ""}
    sha = recorded.split()[0].removesuffix("-dirty")
    clean = "uncommitted" not in recorded and not recorded.split()[0].endswith("-dirty")
    known = _git("cat-file", "-e", f"{sha}^{{commit}}").returncode == 0
    date = _git("log", "-1", "--format=%cs", sha).stdout.strip() if known else ""
    streams = known and _git("merge-base", "--is-ancestor", STREAMS, sha).returncode == 0
    return {"file": name, "commit": sha, "date": date, "clean": clean,
            "with_streams": streams, "command": data.get("command", "")}


def markdown(rows: list[dict]) -> str:
    lines = ["### Where each result file comes from", "",
             "Commit each script ran at; *clean*: no uncommitted changes in the tree; "
             f"*streams*: at or after {STREAMS}, the per-task random streams (before it, a rerun today is another "
             "draw of the same experiment: "
             "`experiments/compare_draws.py` compares two draws).", "",
             "| file | commit | date | clean | streams | command |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| [{r['file']}](../../{r['file']}) | {r['commit'] or '**not recorded**'} | {r['date']} | "
                     f"{'yes' if r['clean'] else '**no**'} | {'yes' if r['with_streams'] else '**no**'} | "
                     f"`{r['command']}` |")
    n = len(rows)
    lines += ["", f"{sum(r['clean'] for r in rows)} of {n} files from a clean tree; "
              f"{sum(r['with_streams'] for r in rows)} of {n} with the per-task streams; "
              f"{sum(r['clean'] and r['with_streams'] for r in rows)} of {n} both."]
    return "\n".join(lines)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "results", help="where provenance.{json,md} go")
    args = p.parse_args(argv)
    rows = [describe(f) for folder in FOLDERS for f in sorted((ROOT / folder).glob("*.json"))
            if f.name != "provenance.json"]
    write_result("provenance", {"streams_commit": STREAMS, "files": rows}, markdown(rows), args.out)
    return rows


if __name__ == "__main__":
    main()
