# TorchRL's WandbLogger (Weights & Biases). Needs the `wandb` package: pip install "memrl-trl[loggers]" (from a
# clone: pip install -e ".[loggers]"; `make install` does it). The run's files go to <run dir>/metrics/wandb/.
# Online (the default) needs `wandb login` or WANDB_API_KEY. Without an account, or without network, log offline
# with `logger.mode=offline` (or the environment variable WANDB_MODE=offline): everything stays in those local
# files, and `wandb sync <run dir>/metrics/wandb/offline-run-*` uploads them later.
_target_: torchrl.record.loggers.WandbLogger
_partial_: true
exp_name: null            # the W&B run name; null lets W&B pick one
project: memrl-trl
mode: null                # online | offline | disabled; null: WANDB_MODE, else online
log_env_packages: true    # record the Python version and the installed packages' versions in the run's config
