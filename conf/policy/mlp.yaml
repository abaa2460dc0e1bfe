# The paper's policy: 2-layer MLP, softmax over the 5 moves. num_actions and obs_scale come from the env.
_target_: memrl_trl.modules.make_policy
num_actions: ???
obs_scale: ???
hidden: 64             # open in the paper
depth: 2               # the paper's 2 hidden layers
activation: tanh
distribution: inverse_cdf   # the softmax π sampled by inverse CDF (fast); "torch": torch's Categorical, the same π
