# TorchRL's CSVLogger (no extra package): the trainer passes log_dir=<run dir>, so each scalar is a
# step,value file in <run dir>/metrics/scalars/<tag>.csv and the hyper-parameters are in metrics/texts/hparams0.txt.
_target_: torchrl.record.loggers.CSVLogger
_partial_: true
exp_name: metrics
