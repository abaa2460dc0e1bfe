"""memrl-trl: first-order meta-reinforcement learning with Moreau envelopes (MEMRL) on TorchRL.

Toghani, Perez-Salazar, Uribe, "On First-Order Meta-Reinforcement Learning with Moreau Envelopes",
arXiv 2305.12216. Folders by role: ``envs`` (tasks), ``exact`` (tabular DP), ``modules`` (policies),
``objectives`` (estimators and the Moreau loss), ``adaptation`` (inner solvers), ``meta`` (meta-algorithms).

:func:`compose_config` gives the config that ``memrl-train [overrides]`` would run, to pass to
:func:`memrl_trl.trainer.train`.

``import memrl_trl`` registers the gymnasium ids of :data:`GYM_IDS` (``gymnasium.make("memrl_trl/GridNavigation-v0",
goal=(4, 4))``). It imports only gymnasium for that: the env classes load when an env is made. Without the import,
gymnasium's ``module:id`` form imports the package first: ``gymnasium.make("memrl_trl:memrl_trl/GridNavigation-v0")``.
"""

__version__ = "0.1.0"

#: every gymnasium id the package registers: entry point (``module:class``) and ``max_episode_steps``
#: (None: the env truncates at its own ``horizon`` argument)
GYM_IDS = {
    "memrl_trl/GridNavigation-v0": ("memrl_trl.envs.gym_grid:GridNavigationGymEnv", None),
    "memrl_trl/PointNavigation-v0": ("memrl_trl.envs.gym_point:PointNavigationGymEnv", None),
    "memrl_trl/HalfCheetahVel-v0": ("memrl_trl.envs.gym_locomotion:HalfCheetahVelGymEnv", 1000),
    "memrl_trl/HalfCheetahDir-v0": ("memrl_trl.envs.gym_locomotion:HalfCheetahDirGymEnv", 1000),
    "memrl_trl/AntDir-v0": ("memrl_trl.envs.gym_locomotion:AntDirGymEnv", 1000),
}


def register_gym_envs() -> None:
    """Register :data:`GYM_IDS` with gymnasium; ids already registered are left as they are (idempotent)."""
    import gymnasium

    for env_id, (entry_point, max_episode_steps) in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=max_episode_steps)


register_gym_envs()


def __getattr__(name: str):
    # compose_config lives in the CLI module, which imports Hydra: loaded on first use, so the import stays light
    if name == "compose_config":
        from memrl_trl.cli import compose_config

        return compose_config
    raise AttributeError(f"module 'memrl_trl' has no attribute {name!r}")
