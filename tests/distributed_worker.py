"""Run several trainings in one torchrun job (the tests' way to check every algorithm with one launch).

``torchrun --nproc_per_node=2 tests/distributed_worker.py OUT CASES_JSON``: the process group is set up here, once,
and :func:`memrl_trl.trainer.train` joins it (a group that already exists is its owner's, as in a user's own
distributed script); ``CASES_JSON`` maps a run name to its overrides, and each run's directory is ``OUT/<name>``.
"""

import json
import sys
from pathlib import Path

import torch.distributed as dist

from memrl_trl.cli import compose_config
from memrl_trl.trainer import train

if __name__ == "__main__":
    out, cases = Path(sys.argv[1]), json.loads(sys.argv[2])
    dist.init_process_group("gloo")
    try:
        for name, overrides in cases.items():
            train(compose_config(*overrides), out / name)
    finally:
        dist.destroy_process_group()
