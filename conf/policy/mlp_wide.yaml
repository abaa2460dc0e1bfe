# The paper's categorical MLP at width 256 (open in the paper; experiment=tuned): a wider MLP changes the policy
# as much for a smaller ‖θ - w‖², so the proximal term lets adaptation go further (at 64 adaptation stalls near 0.7).
defaults:
  - mlp
hidden: 256
