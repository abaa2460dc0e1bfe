# @package _global_
# The grid presets with Adam inner steps (experiment=tuned and the presets built on it: plain_step, tuned_sweep).
# Only MAML needs values of its own there (regime/tuned/): it differentiates through plain inner steps.
