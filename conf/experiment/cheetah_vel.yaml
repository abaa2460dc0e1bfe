# @package _global_
# HalfCheetah-Vel (MAML, ProMP, pytorch-maml-rl) on gymnasium's HalfCheetah-v5, reduced to train in about 15
# minutes on a 2-core CPU: 10 tasks x 10 trajectories x H = 100 per batch (the peers: 40 x 20 x 100), target
# velocities ~ U[0, 2], a 64 x 64 tanh Gaussian MLP with a learned log-std (initial std 1, actions scaled by 10
# as the peers), γ = 0.99, the linear feature baseline and normalised advantages, inner steps of size 0.1.
# The peers' sizes are one override away:
#   python train.py experiment=cheetah_vel algo.meta_batch_size=40 env.num_trajectories=20 iterations=500
# Values that belong to one algorithm are in per_algo/cheetah_vel/<algo>.yaml. Results: docs/results/cheetah_vel.md.
defaults:
  - override /env: half_cheetah_vel
  - override /tasks: half_cheetah_vel
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: per_algo_inner/)

gamma: 0.99
iterations: 300            # MEMRL's meta-iterations (K = 3 batches of 10k transitions each, plus one
                           # for the train metrics): see benchmarks/results/scaling.md for the time of one
eval_interval: 50
checkpoint_interval: 10
sampler_backend: direct    # the Collector's batches (bit-identical, tested) without its per-step TensorDicts (simulator=rollout)
tasks:
  num_eval_tasks: 10       # held-out target velocities, drawn once from tasks.split_seed
evaluator:
  repeats: 2               # adaptation draws per held-out velocity
  episodes: 10             # fresh episodes per velocity and inner step k
algo:
  meta_batch_size: 10      # 10 tasks per meta-batch (the peers: 40)
  baseline: linear         # the peers' LinearFeatureBaseline (fitted leave-one-trajectory-out here)
  normalize_advantages: true
  meta_optimizer:          # Adam on each method's meta-direction (pytorch-maml-rl: TRPO with max KL 0.01)
    _target_: torch.optim.Adam
    _partial_: true
