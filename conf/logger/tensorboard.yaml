# TorchRL's TensorboardLogger. Needs the `tensorboard` package: pip install "memrl-trl[loggers]" (from a clone:
# pip install -e ".[loggers]"; `make install` does it). The trainer passes log_dir=<run dir>, so the event files
# land in <run dir>/metrics/ (the hyper-parameters in a timestamped folder beside them): tensorboard --logdir outputs
_target_: torchrl.record.loggers.TensorboardLogger
_partial_: true
exp_name: metrics
