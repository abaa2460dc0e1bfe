"""Meta-train a policy: `python train.py [overrides]`, or a sweep with `python train.py -m algo.lam=0.5,1,2`."""

import hydra
from omegaconf import DictConfig

from memrl_trl.trainer import train


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    summary = train(cfg)
    # returned so that Hydra sweepers (e.g. Optuna) can optimise it: the evaluator's headline mean over tasks
    return summary[summary["headline_metric"]]


if __name__ == "__main__":
    main()
