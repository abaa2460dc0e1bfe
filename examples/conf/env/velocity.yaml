# The user's own env class (examples/velocity_env.py); num_tasks and seed are filled in by the trainer.
_target_: examples.velocity_env.VelocityEnv
_partial_: true
num_trajectories: 8
horizon: 40
