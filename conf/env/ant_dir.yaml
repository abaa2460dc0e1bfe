# Ant-Dir (MAML, ProMP, pytorch-maml-rl) on gymnasium's Ant-v5: run forwards or backwards, r = d·v_x + healthy
# reward - control cost - contact cost (gymnasium's terms), and the episode ends when the torso's z leaves
# [0.2, 1] (the estimator masks the steps after it). All B·D sub-envs step in one process; num_tasks and seed are
# filled in by the trainer. Needs sampler_backend=collector.
_target_: memrl_trl.envs.AntDirEnv
_partial_: true
num_trajectories: 10   # D: trajectories per task and inner step (the peers: 20)
horizon: 100           # H (the peers: 100)
action_scale: 10.0     # the simulator receives clip(a / 10, -1, 1), as the peers
device: ${device}
