# MEMRL, Algorithm 1: inner solve of J_i(θ) - λ/2‖θ - w‖², then w ← (1 - αλ)w + αλ·mean θ̃.
_target_: memrl_trl.meta.MEMRL
_partial_: true
lam: 2.0               # λ, the Moreau proximal weight (paper: 2)
alpha: 0.1             # α, the meta step size; α·λ must be <= 1 (paper: 0.1)
meta_batch_size: 2     # B, tasks per iteration (paper: 2)
meta_optimizer: null   # null: step 8 as written; or e.g. {_target_: torch.optim.Adam, _partial_: true}
alpha_final: null      # null: a constant α (the paper's); or α at t = T, after a linear decay from α that starts
alpha_decay_start: 0.0 # at this fraction of the T iterations
