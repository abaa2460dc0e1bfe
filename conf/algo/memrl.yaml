# MEMRL, Algorithm 1: inner solve of J_i(θ) - λ/2‖θ - w‖², then w ← (1 - αλ)w + αλ·mean θ̃.
_target_: memrl_trl.meta.MEMRL
_partial_: true
lam: 2.0               # λ, the Moreau proximal weight (paper: 2)
alpha: 0.1             # α, the meta step size; α·λ must be <= 1 (paper: 0.1)
meta_batch_size: 2     # B, tasks per iteration (paper: 2)
gamma: ${gamma}
baseline: none         # "none" (paper), "leave_one_out" or "linear" (feature regression) variance reduction
gae_lambda: 1.0        # λ of GAE on the linear baseline (1: plain baseline; < 1 needs baseline: linear)
meta_optimizer: null   # null: step 8 as written; or e.g. {_target_: torch.optim.Adam, _partial_: true}
entropy_coeff: 0.0     # c: optional entropy bonus c·Ĥ in the inner objective (0: the paper's F̃ as written)
normalize_advantages: false   # true: pytorch-maml-rl's normalised estimator (step sizes free of reward units)
