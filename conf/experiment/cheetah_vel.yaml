# @package _global_
# HalfCheetah-Vel (MAML, ProMP, pytorch-maml-rl) on gymnasium's HalfCheetah-v5 under the peers' protocol
# (pytorch-maml-rl's configs/maml/halfcheetah-vel.yaml), reduced to fit a few runs on a 2-core CPU: 10 tasks x 10
# episodes x H = 100 per batch (the peers: 40 x 20 x 100), target velocities ~ U[0, 2], a 64 x 64 tanh Gaussian MLP
# with xavier weights, zero biases and initial std 1 (actions scaled by 10 as the peers), their estimator
# (estimator=peers), one inner step of 0.1 for the MAML-style methods, and 2M sampled training transitions for every
# method. The headline is the undiscounted return on 20 held-out velocities after ONE adaptation step
# (evaluator.adapted_step=1), whatever the method's own K.
#   python train.py experiment=cheetah_vel                   # MEMRL
#   python train.py experiment=cheetah_vel algo=maml_trpo    # the peers' MAML-TRPO
# The peers' sizes are one override away (500 meta-batches of 2 x 40 x 20 x 100 transitions):
#   python train.py experiment=cheetah_vel algo.meta_batch_size=40 env.num_trajectories=20 transitions=80000000
# Values that belong to one algorithm are the peers regime's (regime/peers/<algo>.yaml). Results: docs/results/cheetah_vel.md.
defaults:
  - override /env: half_cheetah_vel
  - override /tasks: half_cheetah_vel
  - override /policy: gaussian_mlp
  - override /evaluator: sampled
  - override /estimator: peers
  - override /inner: peers     # K = 1 plain step of 0.1 (MEMRL and Reptile: more, regime/peers/)
  - override /regime: peers    # the values its algorithms share with the other peers' benchmarks

gamma: 0.99
iterations: null           # set by the budget (a fixed count: iterations=N transitions=null)
transitions: 2000000       # every method's budget: iterations = 2M / (batches per iteration x 10 x 10 x 100)
eval_interval: 25
checkpoint_interval: 10
sampler_backend: direct    # the Collector's batches (bit-identical, tested) without its per-step TensorDicts (simulator=rollout)
policy:
  init: xavier             # pytorch-maml-rl's NormalMLPPolicy init
tasks:
  num_eval_tasks: 20       # held-out target velocities, drawn once from tasks.split_seed
evaluator:
  repeats: 1               # one adaptation draw per held-out velocity, as the peers' test.py
  episodes: 10             # fresh episodes per velocity and inner step k (the training batch's D)
  adapted_step: 1          # the headline: after one step
algo:
  meta_batch_size: 10      # 10 tasks per meta-batch (the peers: 40)
