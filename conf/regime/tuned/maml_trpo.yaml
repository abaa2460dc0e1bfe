# MAML-TRPO on the Adam-inner grid presets: as MAML (regime/tuned/maml.yaml), no entropy bonus.
defaults:
  - /regime/tuned/maml@_here_
