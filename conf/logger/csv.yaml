# TorchRL's CSVLogger; the trainer passes log_dir=<run dir>, so scalars land in <run dir>/metrics/scalars/.
_target_: torchrl.record.loggers.CSVLogger
_partial_: true
exp_name: metrics
