# @package _global_
# MAML's 2-D navigation benchmark (Finn et al. 2017, Section 5.3) at the peers' configuration (pytorch-maml-rl's
# configs/maml/2d-navigation.yaml): 20 tasks x 20 trajectories x H = 100 per batch, goals ~ U[-0.5, 0.5]², a
# 64 x 64 tanh Gaussian MLP with a learned log-std (initial std 1), γ = 0.99, the linear feature baseline and
# normalised advantages, one inner step of size 0.1 for the MAML-style methods. Values that belong to one
# algorithm (MEMRL's λ, K, β; each method's meta step) are in per_algo/point_nav/<algo>.yaml, so that
# `python train.py experiment=point_nav algo=maml` runs MAML with its own values. Results and how the setting
# differs from pytorch-maml-rl's: docs/results/point_nav.md (python experiments/point_nav.py).
defaults:
  - override /env: point_navigation
  - override /tasks: point_navigation
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: per_algo_inner/)

gamma: 0.99
iterations: 500            # MEMRL's meta-iterations (3 batches each: 60M sampled transitions, about 3 minutes
                           # here); experiments/point_nav.py gives every method the same number of transitions
eval_interval: 100
sampler_backend: direct    # the Collector's batches (bit-identical, tested), without its per-step cost
tasks:
  num_eval_tasks: 40       # held-out goals, drawn once from tasks.split_seed
evaluator:
  repeats: 3               # adaptation draws per held-out goal
  episodes: 20             # fresh episodes per goal and inner step k
algo:
  meta_batch_size: 20      # 20 tasks per meta-batch (pytorch-maml-rl: 20)
  baseline: linear         # pytorch-maml-rl's LinearFeatureBaseline (fitted leave-one-trajectory-out here)
  normalize_advantages: true   # pytorch-maml-rl's normalised loss: the inner step 0.1 means what it means there
  meta_optimizer:          # Adam on each method's meta-direction (pytorch-maml-rl: TRPO with max KL 0.01)
    _target_: torch.optim.Adam
    _partial_: true
