# @package _global_
# HalfCheetah-Dir (MAML, ProMP, pytorch-maml-rl) on gymnasium's HalfCheetah-v5, reduced to a few runs on a 2-core
# CPU (wall times: docs/results/cheetah_dir.md): both directions d = ±1 x 50 trajectories x H = 100 per batch (the peers: 40 tasks
# drawn from the two directions x 20 x 100), a 64 x 64 tanh Gaussian MLP with a learned log-std (initial std 1,
# actions scaled by 10 as the peers), γ = 0.99, the linear feature baseline and normalised advantages, inner steps of size 0.1.
# The peers' sizes are one override away:
#   python train.py experiment=cheetah_dir env.num_trajectories=400 iterations=500
# (the same 80k transitions per batch, split over the two directions). Values that belong to one algorithm are the
# peers regime's (regime/peers/<algo>.yaml). Results: docs/results/cheetah_dir.md.
defaults:
  - override /env: half_cheetah_dir
  - override /tasks: direction
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: more, regime/peers/)
  - override /regime: peers    # the values its algorithms share with the other peers' benchmarks

gamma: 0.99
iterations: 300            # MEMRL's meta-iterations (K = 3 batches of 10k transitions each, plus one
                           # for the train metrics)
eval_interval: 50
checkpoint_interval: 10
sampler_backend: direct    # the Collector's batches (bit-identical, tested) without its per-step TensorDicts (simulator=rollout)
env:
  num_trajectories: 50     # D: 2 x 50 = 100 episodes per batch, as cheetah_vel's 10 x 10
evaluator:
  repeats: 2               # adaptation draws per direction (two directions leave nothing to hold out)
  episodes: 25             # fresh episodes per direction and inner step k
algo:
  meta_batch_size: 2       # both directions in every meta-batch (the peers: 40 draws from the two)
estimator:                 # eq. 8-9 with the peers' linear feature baseline (fitted leave-one-trajectory-out)
  baseline: linear         # and their normalised advantages
  normalize_advantages: true
