# Meta-World ML1 (Yu et al. 2019): one Sawyer-arm skill with 50 train and 50 test object/goal positions, the goal
# hidden from the 39-d observation; r is Meta-World's shaped reward in [0, 10] per step, and ("next", "success")
# its per-step success flag (the sampled evaluator reports the share of episodes that succeed). Tasks are
# task_id 0-49 (train) and 50-99 (test): use tasks=metaworld_ml1. All B·D sub-envs step in one process; num_tasks
# and seed are filled in by the trainer. Needs the optional Meta-World package (pip install "memrl-trl[metaworld]")
# and sampler_backend=collector. Each sub-env holds its own MuJoCo model, so memory and build time grow with B·D
# (docs/task_families.md).
_target_: memrl_trl.envs.metaworld.MetaWorldML1Env
_partial_: true
env_name: reach-v3     # the skill: reach-v3 (the easiest), push-v3, pick-place-v3, ... (any Meta-World v3 name)
num_trajectories: 10   # D: trajectories per task and inner step
horizon: 100           # H; Meta-World's own max_path_length is 500 (the most accepted). 100 steps move the hand
                       # up to 1 m, more than any ML1 reach needs
action_scale: 1.0      # no scaling: Meta-World's actions are already in [-1, 1]^4 (hand displacement ≤ 1 cm per
                       # step, gripper effort), so the Gaussian policy's initial std 1 spans the whole box
benchmark_seed: 0      # seed of metaworld.ML1, which fixes the 100 tasks (keep it to compare runs)
device: ${device}
