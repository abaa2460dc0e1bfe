# Target velocities uniform in [-1, 1]; 6 held-out targets for evaluation.
_target_: memrl_trl.envs.BoxTaskSampler
target_velocity: {low: [-1.0], high: [1.0]}
num_eval_tasks: 6
