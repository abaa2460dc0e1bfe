# MEMRL on 2-D navigation (experiment=point_nav): where it differs from the regime's (regime/peers/memrl.yaml), the
# sweep of experiments/point_nav_sweep.py, scored on validation goals only (docs/results/point_nav_sweep.md).
algo:
  lam: 2.0       # λ: the sweep's choice, the paper's λ
