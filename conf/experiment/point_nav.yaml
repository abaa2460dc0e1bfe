# @package _global_
defaults:
  - override /env: point_navigation
  - override /tasks: point_navigation
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
sampler_backend: direct
iterations: 100
eval_interval: 25
algo:
  meta_batch_size: 20
  baseline: linear
  normalize_advantages: true
  meta_optimizer: {_target_: torch.optim.Adam, _partial_: true}
inner:
  steps: 1
  beta: 0.1
