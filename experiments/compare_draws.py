"""Does a new draw of a results page agree with the published one? (issue 25, item 2)

    python experiments/compare_draws.py 9d96413:docs/results/cheetah_vel.json docs/results/cheetah_vel.json

Each argument is a result file of ``presets.py``, ``point_nav.py``, ``seeds.py``, ``baselines.py``,
``sweep_report.py``, ``generalisation.py`` or ``theorem1.py``; ``REV:PATH`` reads it as committed at ``REV``
(``git show``), so the published draw needs no copy. For every row present in both (a method, a table row such as
``adapted t=300``, a sweep's configuration, a theorem1 series' horizon T) and every column of its per-seed values
(the inner step k, the task, or one quantity), the two draws' seeds are compared by a 95% interval of the
difference of means (``--columns`` keeps some columns only, e.g. ``k=0 k=24``): Welch's standard error
with the conservative min(n₁, n₂) − 1 degrees of freedom (Welch's own lie above it). A comparison *disagrees* when
that interval excludes 0. At 95% about one comparison in twenty disagrees by chance alone, so a page reads a lone
disagreement among many as noise and a run of them in one method as a real change. Where the two files scored
different goal sets (a preset's held-out goals grew), both are compared on the goals they share, from their
per-goal values. A comparison whose per-seed values are equal in both files is marked *identical*: the
same draw (a rerun of a deterministic script, or of the same seeds on code that keeps every stream).

Writes ``<out>/<name>.{json,md}`` (``--name``, by default ``<new file's stem>_draws``; ``--out``, by default the
new file's folder).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import ROOT, t95, write_result  # noqa: E402


def load(spec: str) -> tuple[dict, str]:
    """A result file and where it came from: ``REV:PATH`` from git, else a path."""
    rev, sep, path = spec.partition(":")
    if sep and not Path(spec).exists():
        text = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True)
        if text.returncode != 0:
            raise SystemExit(f"cannot read {path!r} at {rev!r}: {text.stderr.strip()}")
        return json.loads(text.stdout), spec
    if not Path(spec).exists():
        raise SystemExit(f"no result file {spec!r}: give a path, or REV:PATH such as "
                         "9d96413:docs/results/cheetah_vel.json")
    return json.loads(Path(spec).read_text()), spec


def per_seed_tables(data: dict, goals: list[int] | None = None) -> dict[tuple[str, str], tuple[list[str], list]]:
    """{(row, quantity): (column labels, values[seed][column])} of a result file.

    ``goals``: indices of the evaluation goals to keep. Where a row has per-goal values (``*_per_seed_per_goal``,
    ``[seed][goal][k]``), its per-seed values are then recomputed as their mean over those goals alone."""
    if isinstance(data.get("runs"), list):
        return _runs_tables(data["runs"])
    if isinstance(data.get("rows"), list):      # sweep_report.py: one row per configuration
        rows = {" ".join(r["config"]): {"per_seed_per_task": r["per_seed_per_task"]} for r in data["rows"]}
    else:
        rows = next((data[k] for k in ("rows", "table", "curves") if isinstance(data.get(k), dict)), None)
    if not isinstance(rows, dict):
        raise SystemExit("the file has none of 'rows' (presets.py, point_nav.py, sweep_report.py), 'table' "
                         "(seeds.py, baselines.py), 'curves' (generalisation.py) or 'runs' (theorem1.py)")
    out = {}
    for row, entry in rows.items():
        if not isinstance(entry, dict):
            continue
        for key, values in entry.items():
            if goals is not None and key.endswith("_per_seed_per_goal") and values:
                key = key.removesuffix("_per_goal")
                values = [[statistics.fmean(seed[g][j] for g in goals) for j in range(len(seed[0]))]
                          for seed in values]
            elif not (key.endswith("per_seed") or key == "per_seed_per_task") or not values:
                continue
            elif goals is not None and f"{key}_per_goal" in entry:
                continue                                   # recomputed on the kept goals above
            width = len(values[0])
            if "steps" in entry and len(entry["steps"]) == width:
                labels = [f"k={k}" for k in entry["steps"]]
            else:       # per task, and the grid pages' headline: the mean over the tasks
                labels = [*(f"task {j}" for j in range(width)), "mean over tasks"]
                values = [[*seed, statistics.fmean(seed)] for seed in values]
            out[(row, key)] = (labels, values)
    return out


#: the per-run quantities of theorem1.py that compare_draws reads
RUN_QUANTITIES = ("mean_grad_sq", "V_final", "grad_sq_final")


def _runs_tables(runs: list[dict]) -> dict[tuple[str, str], tuple[list[str], list]]:
    """theorem1.py's runs as per-seed tables: a row per (η, ν, T), one column per quantity, seeds in order."""
    rows: dict[str, list[dict]] = {}
    for r in sorted(runs, key=lambda r: (r["eta"], r["nu"], r["T"], r["seed"])):
        rows.setdefault(f"η={r['eta']:g} ν={r['nu']:g} T={r['T']}", []).append(r)
    return {(row, "per_seed"): (list(RUN_QUANTITIES), [[r[q] for q in RUN_QUANTITIES] for r in seeds])
            for row, seeds in rows.items()}


def shared_goals(old: dict, new: dict) -> tuple[list[int], list[int]] | None:
    """Indices (in old, in new) of the evaluation goals both files scored, where their goal lists differ."""
    a, b = old.get("goals"), new.get("goals")
    if not isinstance(a, list) or not isinstance(b, list) or a == b:
        return None
    both = [g for g in b if g in a]
    if not both:
        raise SystemExit("the two files scored disjoint goal sets: their returns are not comparable")
    return [a.index(g) for g in both], [b.index(g) for g in both]


def difference_ci(old: list[float], new: list[float]) -> tuple[float, float, float]:
    """new − old and its 95% interval (Welch's standard error, min(n₁, n₂) − 1 degrees of freedom)."""
    diff = statistics.fmean(new) - statistics.fmean(old)
    if len(old) < 2 or len(new) < 2:
        return diff, -math.inf, math.inf
    se = math.sqrt(statistics.variance(old) / len(old) + statistics.variance(new) / len(new))
    half = t95(min(len(old), len(new)) - 1) * se
    return diff, diff - half, diff + half


def _relative(old: list[float], new: list[float]) -> float | None:
    """max over seeds of |new − old| / |old|, seed for seed (None unless both have the same seeds, all old ≠ 0)."""
    if len(old) != len(new) or any(x == 0 for x in old):
        return None
    return max(abs(y - x) / abs(x) for x, y in zip(old, new))


def compare(old: dict, new: dict, columns: list[str] | None = None) -> list[dict]:
    """Every shared (row, quantity, column), on the goals both files scored (:func:`shared_goals`); ``columns``:
    these column labels only."""
    old_goals, new_goals = shared_goals(old, new) or (None, None)
    old_t, new_t = per_seed_tables(old, old_goals), per_seed_tables(new, new_goals)
    shared = [key for key in new_t if key in old_t]
    if not shared:
        raise SystemExit("the two files share no (row, per-seed quantity): are they pages of the same script?")
    out = []
    for row, quantity in shared:
        (labels, new_v), (old_labels, old_v) = new_t[(row, quantity)], old_t[(row, quantity)]
        for j, label in enumerate(labels):
            if j >= len(old_labels) or old_labels[j] != label or (columns and label not in columns):
                continue
            a, b = [s[j] for s in old_v], [s[j] for s in new_v]
            diff, low, high = difference_ci(a, b)
            out.append({"row": row, "quantity": quantity, "column": label, "old_mean": statistics.fmean(a),
                        "old_n": len(a), "new_mean": statistics.fmean(b), "new_n": len(b), "difference": diff,
                        "difference_ci95": [low, high], "disagrees": not (low <= 0.0 <= high),
                        "identical": a == b, "relative_difference": _relative(a, b)})
    if not out:
        raise SystemExit(f"no shared column is among --columns {columns}: the columns are labelled like "
                         f"{', '.join(new_t[shared[0]][0][:3])}")
    return out


def _ranges(ix: list[int]) -> str:
    return f"{ix[0]}-{ix[-1]}" if ix == list(range(ix[0], ix[-1] + 1)) else ", ".join(map(str, ix))


def markdown(old_spec: str, new_spec: str, old: dict, new: dict, rows: list[dict],
             goals: tuple[list[int], list[int]] | None) -> str:
    lines = [f"### Two draws of one page: `{new_spec}` against `{old_spec}`", "",
             f"Published draw: commit {old.get('commit', '?')}, {old.get('machine', '?')}.  ",
             f"New draw: commit {new.get('commit', '?')}, {new.get('machine', '?')}.", "",
             *([f"The two scored different goal sets; both are compared on the {len(goals[1])} goals they share "
                f"(the new file's goals {_ranges(goals[1])}), from the per-goal values.", ""] if goals else []),
             "Difference of means new − old with its 95% interval (Welch, min(n₁, n₂) − 1 degrees of freedom); "
             "**disagrees** when the interval excludes 0.", "",
             "| row | quantity | column | published (n) | new (n) | new − published [95%] | |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        low, high = r["difference_ci95"]
        lines.append(f"| {r['row']} | {r['quantity']} | {r['column']} | {r['old_mean']:.3f} ({r['old_n']}) | "
                     f"{r['new_mean']:.3f} ({r['new_n']}) | {r['difference']:+.3f} [{low:+.3f}, {high:+.3f}] | "
                     f"{'**disagrees**' if r['disagrees'] else 'identical' if r['identical'] else 'agrees'} |")
    n_bad, n_same = sum(r["disagrees"] for r in rows), sum(r["identical"] for r in rows)
    lines += ["", f"{n_bad} of {len(rows)} comparisons disagree (about {len(rows) / 20:.1f} would by chance alone); "
              f"{n_same} are identical, seed for seed."]
    rel = [r for r in rows if r["relative_difference"] is not None]
    if rel:
        top = max(rel, key=lambda r: r["relative_difference"])
        lines.append(f"Largest relative difference seed for seed: {top['relative_difference']:.2e} ({top['row']}, "
                     f"{top['column']}), over the {len(rel)} comparisons with the same seeds and no zero.")
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old", help="the published draw: a result file, or REV:PATH")
    p.add_argument("new", help="the new draw: a result file, or REV:PATH")
    p.add_argument("--name", default=None, help="output stem (default <new stem>_draws)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the new file's)")
    p.add_argument("--columns", nargs="+", default=None, help="these columns only (e.g. k=0 k=24, or task 0)")
    args = p.parse_args(argv)
    (old, old_spec), (new, new_spec) = load(args.old), load(args.new)
    rows = compare(old, new, args.columns)
    new_path = Path(new_spec.partition(":")[2] if not Path(new_spec).exists() else new_spec)
    goals = shared_goals(old, new)
    data = {"old": old_spec, "new": new_spec, "old_commit": old.get("commit"), "new_commit": new.get("commit"),
            "shared_goals_new_index": goals[1] if goals else None, "rows": rows,
            "columns": args.columns, "disagreeing": sum(r["disagrees"] for r in rows),
            "identical": sum(r["identical"] for r in rows)}
    write_result(args.name or f"{new_path.stem}_draws", data, markdown(old_spec, new_spec, old, new, rows, goals),
                 args.out or new_path.parent)
    return data


if __name__ == "__main__":
    main()
