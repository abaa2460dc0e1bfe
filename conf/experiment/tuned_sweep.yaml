# @package _global_
# The sweep behind experiment=tuned: `python train.py -m experiment=tuned_sweep` (24 runs of ~2 min each on one
# core; shard it with e.g. `seed=0` and `seed=1` in two processes). It starts from the tuned preset and varies
# the three choices that decided the result in the exploration before it (experiments/results/tuned_sweep.md):
# the entropy bonus, the width of the MLP and the number of inner steps K; two seeds per point.
# `python experiments/sweep_report.py multirun/tuned_sweep` tabulates the runs.
defaults:
  - tuned

progress: false
hydra:
  sweep:
    dir: multirun/tuned_sweep
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [experiment, progress]
  sweeper:
    params:
      estimator.entropy_coeff: 0.0,0.03,0.1
      policy.hidden: 64,256
      inner.steps: 16,24
      seed: 0,1
