# MAML on the Adam-inner grid presets. Its DiCE surrogate has no entropy bonus (MAML refuses one), so the preset's
# bonus (estimator/tuned.yaml) is off for it; the leave-one-out baseline stays.
estimator:
  entropy_coeff: 0.0
