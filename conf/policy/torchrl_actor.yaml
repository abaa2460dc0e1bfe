# A TorchRL actor written as TorchRL's own docs write it (torchrl.modules.ProbabilisticActor's example): an MLP whose
# 2 x action_dim outputs NormalParamExtractor splits into loc and scale, in a TensorDictModule, under a
# ProbabilisticActor with a TanhNormal squashed into the env's action box. Continuous actions (env=point_navigation,
# experiment=point_nav); the sizes come from the env through ${env_spec:...} at any depth, and the library adapts the
# actor to task-stacked parameters (docs/usage.md, "Swapping TorchRL components"). Swap distribution_class for
# torchrl.modules.IndependentNormal or torch.distributions.Normal (then drop distribution_kwargs), or the whole node.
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
        out_features: ${env_spec:action_dim,2}   # loc and scale
      - _target_: tensordict.nn.NormalParamExtractor
  in_keys: [observation]
  out_keys: [loc, scale]
in_keys: [loc, scale]
out_keys: [action]
distribution_class:
  _target_: hydra.utils.get_class
  path: torchrl.modules.TanhNormal
distribution_kwargs:
  low: ${env_spec:action_low}
  high: ${env_spec:action_high}
