# SLURM sweep: Hydra's submitit launcher submits the sweep as one SLURM job array (one array task per sweep point)
# and waits for it; each job's output lands in its run dir (hydra.sweep.dir/<job num>), submitit's own logs and
# pickles in ${hydra.sweep.dir}/.submitit/<array job id>_<array index>/.
# Needs: pip install "memrl-trl[launchers]" (in a checkout: pip install -e ".[launchers]", or `make install`)
# Use:   python train.py -m hydra/launcher=slurm hydra.launcher.partition=cpu algo.lam=0.5,1,2
# The launching process blocks until every job has finished (run it under tmux/screen or nohup on a login node).
# Fields below are the plugin's (hydra-submitit-launcher, config submitit_slurm); any of them can be overridden as
# hydra.launcher.<field>=..., and sbatch options it does not name added as
# '+hydra.launcher.additional_parameters={mail-type:END}'. The batch script runs the launching Python by its full
# path: the environment must be on a filesystem the compute nodes share.
defaults:
  - submitit_slurm  # the plugin's own config; this file sets the fields a meta-training run needs
  - _self_

partition: null         # SLURM partition (sbatch --partition); null: the cluster's default
timeout_min: 60         # wall-clock limit of each job in minutes (sbatch --time)
cpus_per_task: 1        # cores per task (sbatch --cpus-per-task); a run uses num_threads torch threads (1 default)
mem_gb: 4               # memory per node in GB (sbatch --mem)
gpus_per_node: null     # GPUs per node (sbatch --gpus-per-node; null asks for none); with device=cuda: 1
nodes: 1                # nodes per job (sbatch --nodes)
tasks_per_node: 1       # processes per node (sbatch --ntasks-per-node): each one runs the whole training job
array_parallelism: 16   # sweep points running at once (sbatch --array=...%N)
setup: []               # shell lines run in the sbatch script before srun, e.g.
                        # ["module load python/3.11", "source /path/to/.venv/bin/activate"]
