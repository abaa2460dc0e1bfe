# HalfCheetah-Dir (MAML, ProMP, pytorch-maml-rl) on gymnasium's HalfCheetah-v5: run forwards or backwards,
# r = d·v_x - 0.05‖a‖² (d = ±1). All B·D sub-envs step in one process (one gymnasium SyncVectorEnv, built once);
# num_tasks and seed are filled in by the trainer. Needs sampler_backend=collector (the simulator's state is not
# the observation, so the direct backend's transition() does not exist).
_target_: memrl_trl.envs.HalfCheetahDirEnv
_partial_: true
num_trajectories: 10   # D: trajectories per task and inner step (the peers: 20)
horizon: 100           # H (the peers: 100)
action_scale: 10.0     # the simulator receives clip(a / 10, -1, 1), as the peers
ctrl_cost_weight: 0.05 # weight of ‖a‖² (the peers: 0.05; gymnasium's HalfCheetah-v5 default: 0.1)
simulator: auto        # auto = rollout: all sub-envs step in one mujoco.rollout call (the sampler makes 2.3-2.6x
                       # the transitions/s of gymnasium's Python step; the same physics); gymnasium: each sub-env's
                       # own step
device: ${device}
