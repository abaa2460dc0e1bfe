# MAML-TRPO's inner solver under inner=tuned: as MAML's (regime/tuned/tuned_maml.yaml), the inner step it
# differentiates through is a plain gradient-ascent step.
defaults:
  - /regime/tuned/tuned_maml@_here_
