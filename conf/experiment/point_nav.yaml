# @package _global_
# MAML's 2-D navigation benchmark (Finn et al. 2017, Section 5.3) under the peers' protocol (pytorch-maml-rl's
# configs/maml/2d-navigation.yaml and test.py): 20 tasks x 20 episodes x H = 100 per batch, goals ~ U[-0.5, 0.5]²,
# episodes that end at the goal (|dx|, |dy| < 0.01), a 64 x 64 tanh Gaussian MLP with xavier weights, zero biases and
# initial std 1, their estimator (estimator=peers), one inner step of 0.1 for the MAML-style methods, and 6.8M sampled
# training transitions for every method (pytorch-maml-rl's MAML-TRPO reaches its -15.8 after 85 meta-batches of
# 2 x 40k transitions). The headline is the undiscounted return on 100 held-out goals after ONE adaptation step on
# 20 episodes (evaluator.adapted_step=1), whatever the method's own K (the curve has every k).
#   python train.py experiment=point_nav                   # MEMRL (K = 2, β = 0.25, λ = 2, Adam 0.003)
#   python train.py experiment=point_nav algo=maml_trpo    # the peers' MAML-TRPO
# Values that belong to one algorithm are the peers regime's (regime/peers/), but for MEMRL's λ, K and β
# (per_algo/point_nav/, from the sweep of experiments/point_nav_sweep.py, scored on training goals only).
# Results: docs/results/point_nav.md.
defaults:
  - override /env: point_navigation
  - override /tasks: point_navigation
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /estimator: peers
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: more, regime/peers/)
  - override /regime: peers    # the values its algorithms share with the other peers' benchmarks

gamma: 0.99
iterations: null           # set by the budget (a fixed count: iterations=N transitions=null)
transitions: 6800000       # the peers' budget: iterations = 6.8M / (batches per iteration x 20 x 20 x 100)
eval_interval: 20
adapted_return_interval: 10  # the batch at θ̃ behind train/adapted_return every 10th iteration: every iteration it
                             # would be a third of MEMRL's sampling (K = 2 training batches); w is the same either way
sampler_backend: direct    # the Collector's batches (bit-identical, tested), without its per-step cost
env:
  goal_tolerance: 0.01     # pytorch-maml-rl's end of an episode at the goal
policy:
  init: xavier             # pytorch-maml-rl's NormalMLPPolicy init
tasks:
  num_eval_tasks: 100      # held-out goals, drawn once from tasks.split_seed
evaluator:
  repeats: 1               # one adaptation draw per held-out goal, as the peers' test.py
  episodes: 20             # 20 fresh episodes per goal and inner step k
  adapted_step: 1          # the headline: after one step on 20 episodes
algo:
  meta_batch_size: 20      # 20 tasks per meta-batch (pytorch-maml-rl: 20)
