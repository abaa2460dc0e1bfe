# @package _global_
# The recommended preset: the same algorithm as experiment=paper (the Moreau-envelope inner problem
# max_θ J̃_i(θ) - λ/2‖θ - w‖² with the paper's λ = 2, and step 8's aggregation of λ(θ̃_i - w) over B = 2
# tasks), with the choices the paper leaves free set so that adaptation works. Found by the sweep in
# experiment/tuned_sweep.yaml; results and the exploration behind it: experiments/results/tuned_*.md.
defaults:
  - override /tasks: paper
  - override /inner: adam
  - override /algo: memrl

gamma: 0.99
iterations: 120
sampler_backend: direct     # the same batches as TorchRL's Collector from the same seeds, without its per-step cost
env:
  num_trajectories: 20      # D: 20 trajectories per task and inner step (paper: 10), for a less noisy ∇J̃
  size: 5
policy:
  hidden: 256               # open in the paper; a wider MLP changes the policy as much for a smaller ‖θ - w‖²,
                            # so the proximal term lets adaptation go further (64: adaptation stalls near 0.7)
algo:
  lam: 2.0                  # λ as in the paper
  alpha: 0.003              # the meta-optimizer's learning rate on -λ(θ̃ - w)
  meta_batch_size: 2        # B as in the paper
  baseline: leave_one_out   # unbiased variance reduction of eq. 8-9 (the mean R^h of the other D-1 trajectories)
  entropy_coeff: 0.1        # entropy bonus in F̃: without it the pause action dies out before the estimator
                            # sees its value on the goal, and adapted policies bounce around the goal (≈0.7)
  meta_optimizer:           # Adam on the meta-gradient λ(θ̃ - w) of step 8: per-parameter step sizes, so tasks
    _target_: torch.optim.Adam   # whose J̃ is still flat are not drowned out by the others
    _partial_: true
inner:                      # Adam on -F̃ (any first-order method may solve the inner problem, Section II-B)
  steps: 24                 # K: 24 small steps (paper: 8); k = 1 already switches to the task's side of the grid,
  beta: 0.005               # β: the remaining steps sharpen the path and the pause on the goal
  nu: 0.0
