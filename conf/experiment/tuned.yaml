# @package _global_
# The recommended grid preset and the default run (`python train.py`, `make train`): MEMRL's Moreau-envelope inner
# problem max_θ J̃_i(θ) - λ/2‖θ - w‖² with the paper's λ = 2 on its 11×11 grid and 3 goals, B = 2 tasks per
# iteration, with the choices the paper leaves free set so that adaptation works. Where it differs from the paper
# (experiment=paper): Adam inner steps, K = 24, β = 0.005 (inner/tuned.yaml); width 256 (policy/mlp_wide.yaml);
# Adam on step 8's direction (algo/memrl_tuned.yaml); a leave-one-out baseline and an entropy bonus
# (estimator/tuned.yaml); D = 40 and T = 200, which keep every task >= 0.95 from the paper's uniform random start.
# Found by the sweep in experiment/tuned_sweep.yaml; results: docs/results/grid.md.
# It picks an option per group and names only its own values, so an explicit group choice on the command line
# (`inner=sgd`, `policy=mlp`, `algo=reptile`) takes that option's values unchanged.
defaults:
  - override /tasks: paper
  - override /inner: tuned
  - override /policy: mlp_wide
  - override /algo: memrl_tuned
  - override /estimator: tuned
  - override /regime: tuned    # MAML's plain inner steps (regime/tuned/)

iterations: 200             # T: long enough for every goal to reach 0.95 from the uniform start (docs/results/grid.md)
eval_interval: 20
sampler_backend: direct     # the same batches as TorchRL's Collector from the same seeds, without its per-step cost
env:
  num_trajectories: 40      # D: 40 trajectories per task and inner step (paper: 10), for a less noisy ∇J̃ over the
                            # random starts
