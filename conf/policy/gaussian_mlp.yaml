# Gaussian MLP for continuous actions (MAML, ProMP, pytorch-maml-rl): a tanh MLP gives the mean, a learned
# state-independent log-std the scale. The ??? sizes are filled from the env's specs.
_target_: memrl_trl.modules.make_gaussian_policy
obs_dim: ???           # the observation size
action_dim: ???        # the continuous action spec's size
action_low: ???        # the action spec's bounds (used by distribution=tanh_normal)
action_high: ???
obs_scale: ???         # the observation spec's largest |bound| (1 for an unbounded observation)
hidden: 64             # 64 x 64 as in pytorch-maml-rl's 2-D navigation
depth: 2
activation: tanh       # or fast_tanh (2σ(2x) - 1: faster on some CPUs, other floats), relu, elu, silu
init: default          # default: torch's nn.Linear init; xavier: xavier-uniform weights, zero biases (pytorch-maml-rl)
init_std: 1.0          # initial standard deviation (pytorch-maml-rl: 1.0)
distribution: normal   # normal: a ~ N(μ, σ²), clipped by the env (log-probs of the unclipped sample);
                       # tanh_normal: squashed into [action_low, action_high] (sampled entropy estimate)
