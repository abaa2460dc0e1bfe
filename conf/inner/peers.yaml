# The inner step of the peers' benchmarks (MAML, ProMP, pytorch-maml-rl: num-steps 1, fast-lr 0.1): K = 1 plain
# gradient step of β = 0.1 on the normalised estimator. The presets that use it (point_nav, cheetah_vel,
# cheetah_dir, ml1_reach) give MEMRL and Reptile more steps (regime/peers/peers_<algo>.yaml, per_algo/<preset>/):
# with K = 1 plain ascent their step 8 is the multitask gradient.
defaults:
  - sgd
steps: 1
beta: 0.1
