# Adam on -F̃ instead of plain ascent (any first-order method may solve the inner problem, Section II-B).
_target_: memrl_trl.adaptation.ProximalAscent
steps: 8
beta: 0.05
nu: 0.0
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
