"""Rewrite ``tests/data/grid_golden.json``: run its tiny grid cases again and record what they give today.

Run it only when a change is meant to change the grid's numbers (say which and why in the commit), e.g. the
per-task random streams::

    python tests/data/regenerate_grid_golden.py

Every case keeps its name, its overrides and the fields recorded for it; the values are replaced.
"""

import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from memrl_trl import trainer  # noqa: E402
from memrl_trl.checkpoint import load_checkpoint  # noqa: E402
from tests.helpers import compose_cfg  # noqa: E402

PATH = Path(__file__).parent / "grid_golden.json"


def flat_w(run_dir: Path) -> list[float]:
    import torch

    w = load_checkpoint(run_dir / "checkpoints" / "last.pt")["algo"]["w"]
    return torch.cat([v.reshape(-1) for _, v in sorted(w.items(True, True), key=lambda kv: str(kv[0]))]).tolist()


def main() -> None:
    golden = json.loads(PATH.read_text())
    for name, case in golden.items():
        with tempfile.TemporaryDirectory() as tmp:
            summary = trainer.train(compose_cfg([*case["overrides"], "evaluator.repeats=1"]), tmp)
            history = json.loads((Path(tmp) / "eval_history.json").read_text())
            task_keys, history_keys = list(case["summary_tasks"][0]), list(case["history"][0])
            case["summary_tasks"] = [{k: task[k] for k in task_keys} for task in summary["tasks"]]
            case["history"] = [{k: entry[k] for k in history_keys} for entry in history]
            case["w"] = flat_w(Path(tmp))
        print(f"{name}: {summary[summary['headline_metric']]:.6f}", flush=True)  # noqa: T201 (a script)
    PATH.write_text(json.dumps(golden))


if __name__ == "__main__":
    main()
