# A plain nn.Module Gaussian actor: ordinary nn.Linear and LayerNorm layers and tensordict's state-independent
# scale. make_actor adapts it with task-stacked parameters through torch.func.functional_call under vmap.
_target_: memrl_trl.modules.make_actor
distribution: normal
net:
  _target_: torch.nn.Sequential
  _args_:
    - {_target_: torch.nn.Linear, in_features: 2, out_features: 32}
    - {_target_: torch.nn.LayerNorm, normalized_shape: 32}
    - {_target_: torch.nn.Tanh}
    - {_target_: torch.nn.Linear, in_features: 32, out_features: 1}
    - {_target_: tensordict.nn.AddStateIndependentNormalScale, scale_shape: 1}
