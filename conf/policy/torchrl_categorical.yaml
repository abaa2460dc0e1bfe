# A TorchRL actor for discrete actions (env=grid_navigation): an MLP giving one logit per action in a
# TensorDictModule, under a ProbabilisticActor with torch's Categorical. Swap distribution_class for
# torchrl.modules.OneHotCategorical (sampled as the same distribution with index actions on the grid, which takes
# indices). The sizes come from the env through ${env_spec:...}; see conf/policy/torchrl_actor.yaml.
_target_: torchrl.modules.ProbabilisticActor
module:
  _target_: tensordict.nn.TensorDictModule
  module:
    _target_: torch.nn.Sequential
    _args_:
      - _target_: torch.nn.Linear
        in_features: ${env_spec:obs_dim}
        out_features: 64
      - _target_: torch.nn.Tanh
      - _target_: torch.nn.Linear
        in_features: 64
        out_features: ${env_spec:num_actions}
  in_keys: [observation]
  out_keys: [logits]
in_keys: [logits]
out_keys: [action]
distribution_class:
  _target_: hydra.utils.get_class
  path: torch.distributions.Categorical
