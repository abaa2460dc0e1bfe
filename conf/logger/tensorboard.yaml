# TorchRL's TensorboardLogger. Needs the `tensorboard` package: pip install "memrl-trl[loggers]" (from a clone:
# pip install -e ".[loggers]"; `make install` does it). The trainer passes log_dir=<run dir>, so the event files
# land in <run dir>/metrics/ (the hyper-parameters in a timestamped folder beside them): tensorboard --logdir outputs
# A resume opens its writer with purge_step = checkpoint + 1, so the steps a killed run logged past its checkpoint
# are dropped by TensorBoard's readers and every step shows once (memrl_trl/loggers.py).
_target_: torchrl.record.loggers.TensorboardLogger
_partial_: true
exp_name: metrics
