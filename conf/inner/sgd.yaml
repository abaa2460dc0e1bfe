# The paper's inner solver: plain stochastic gradient ascent on F̃ (Algorithm 1, step 6).
_target_: memrl_trl.adaptation.ProximalAscent
steps: 8               # K, maximum inner steps (paper: 8)
beta: 0.02             # β, inner step size (paper: 0.02)
nu: 0.0                # ν: stop a task once ‖∇F̃_i‖ <= ν (0: always K steps)
optimizer: null        # null: θ ← θ + β∇F̃
