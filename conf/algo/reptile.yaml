# Reptile: θ̃ from K plain-PG inner steps (no proximal term), then w ← w + ε (mean θ̃ - w).
_target_: memrl_trl.meta.Reptile
_partial_: true
epsilon: 0.2           # ε; 0.2 = αλ of the paper's MEMRL, so the two differ only by MEMRL's proximal term
meta_batch_size: 2     # B, tasks per iteration
meta_optimizer: null   # null: plain interpolation step; or a torch.optim partial with lr ε on -(mean θ̃ - w)
