# The SLURM launcher's path run on this machine: Hydra's submitit launcher with submitit's local executor starts
# each sweep point as its own process (python -m submitit.core._submit), all at once, and waits for them. Use it to
# check a sweep meant for hydra/launcher=slurm (same plugin, same pickling, same run dirs) before queueing it.
# Needs: pip install "memrl-trl[launchers]" (in a checkout: pip install -e ".[launchers]", or `make install`)
# Use:   python train.py -m hydra/launcher=slurm_local algo.lam=0.5,1
# Submitit's logs of each job: ${hydra.sweep.dir}/.submitit/<job id>/<job id>_0_log.out and .err.
defaults:
  - submitit_local  # the plugin's own config (hydra-submitit-launcher)
  - _self_

timeout_min: 60     # each job is stopped after this many minutes (SIGINT, then SIGKILL a second later)
cpus_per_task: 1    # as in slurm.yaml; the local executor ignores it (it pins no cores)
tasks_per_node: 1   # processes per job: each one runs the whole training job
