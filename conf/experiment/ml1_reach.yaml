# @package _global_
# Meta-World ML1 reach-v3 (Yu et al. 2019), reduced to a run on a 2-core CPU (docs/results/README.md): 5 of the 50
# training tasks x 10 trajectories x H = 100 per batch, K = 2 inner steps, evaluated on 5 of the 50 held-out test
# tasks by return and success rate. Meta-World's episodes last up to 500 steps (max_path_length) and its
# published ML1 runs sample orders of magnitude more. The simulator dominates (Meta-World's Python step, one
# sub-env at a time; its throughput: docs/results/README.md), so sizes are small.
# Values that belong to one algorithm are the peers regime's (regime/peers/) but for K (per_algo/ml1_reach/).
defaults:
  - override /env: metaworld_ml1
  - override /tasks: metaworld_ml1
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: more, regime/peers/)
  - override /regime: peers    # the values its algorithms share with the other peers' benchmarks

gamma: 0.99
iterations: 60
eval_interval: 20
checkpoint_interval: 10
sampler_backend: collector # a simulator: the direct backend's transition() does not exist
env:
  env_name: reach-v3
tasks:
  num_eval_tasks: 5        # the first 5 of the 50 held-out test tasks
evaluator:
  repeats: 1               # one adaptation draw per test task (each costs K + 2 batches)
  episodes: 10
  curve: false             # score w and θ̃ only, not every inner iterate
algo:
  meta_batch_size: 5
estimator:                 # eq. 8-9 with the peers' linear feature baseline (fitted leave-one-trajectory-out)
  baseline: linear         # and their normalised advantages
  normalize_advantages: true
