# TorchRL's TensorboardLogger (needs `pip install tensorboard`); events land in <run dir>/metrics/.
_target_: torchrl.record.loggers.TensorboardLogger
_partial_: true
exp_name: metrics
