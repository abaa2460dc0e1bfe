# The paper's policy: 2-layer MLP, softmax over the 5 moves. The ??? sizes are filled from the env's specs.
_target_: memrl_trl.modules.make_policy
num_actions: ???       # the discrete action spec's n (5 on the grid)
obs_dim: ???           # the observation size (2 on the grid)
obs_scale: ???         # the observation spec's largest |bound| (the grid's half-width): inputs scaled to [-1, 1]
hidden: 64             # open in the paper
depth: 2               # the paper's 2 hidden layers
activation: tanh       # or fast_tanh (2σ(2x) - 1: faster on some CPUs, other floats), relu, elu, silu
distribution: inverse_cdf   # the softmax π sampled by inverse CDF (fast); "torch": torch's Categorical, the same π
