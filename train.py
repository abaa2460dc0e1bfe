"""Meta-train a policy: `python train.py [overrides]`, or a sweep with `python train.py -m algo.lam=0.5,1,2`.

Exit codes: 0 done; 2 refused input (a config value out of range, a checkpoint that is corrupt, foreign or does not
fit the config, a run dir in use by another run); 3 the run diverged (a NaN or Inf; the checkpoint keeps the last
finite iteration); 130 / 143 interrupted by SIGINT / SIGTERM (the last complete iteration is saved: run the same
command again to resume). Set HYDRA_FULL_ERROR=1 for the traceback of a refusal.
"""

import logging
import os

import hydra
from omegaconf import DictConfig

from memrl_trl.rundir import RunDirBusy
from memrl_trl.trainer import train
from memrl_trl.validation import NonFiniteError

log = logging.getLogger("train")

#: the exit code of a run that was refused before it started, and of one that diverged
EXIT_REFUSED, EXIT_DIVERGED = 2, 3


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.get().mode == RunMode.MULTIRUN


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    try:
        summary = train(cfg)
    except KeyboardInterrupt as err:          # RunInterrupted: SIGINT or SIGTERM, after saving
        raise SystemExit(getattr(err, "exit_code", 130)) from None
    except (ValueError, RunDirBusy, NonFiniteError) as err:
        # In a sweep, Hydra runs the other jobs first and then reports this one; a single run says why and exits.
        if _multirun() or os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        log.error("%s", err)
        raise SystemExit(EXIT_DIVERGED if isinstance(err, NonFiniteError) else EXIT_REFUSED) from None
    # returned so that Hydra sweepers (e.g. Optuna) can optimise it: the evaluator's headline mean over tasks
    return summary[summary["headline_metric"]]


if __name__ == "__main__":
    main()
