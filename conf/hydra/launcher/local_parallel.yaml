# Parallel local sweep: Hydra's joblib launcher runs the sweep's jobs in a pool of n_jobs worker processes (joblib's
# loky backend), n_jobs at a time, each job in a worker and in its own run dir (hydra.sweep.dir/<job num>).
# Needs: pip install "memrl-trl[launchers]"   (in a checkout: pip install -e ".[launchers]", or `make install`)
# Use:   python train.py -m hydra/launcher=local_parallel algo.lam=0.5,1,2
#        python train.py -m hydra/launcher=local_parallel hydra.launcher.n_jobs=4 seed=0,1,2,3
# Each job meta-trains with the top-level num_threads torch threads (1 by default), so n_jobs jobs keep about
# n_jobs cores busy: set n_jobs to the number of cores the sweep may use (-1: all of them).
defaults:
  - joblib          # the plugin's own config (hydra-joblib-launcher); this file sets a few of its fields
  - _self_

n_jobs: 2           # jobs running at once (joblib's n_jobs; 1 runs them one by one in the launching process)
