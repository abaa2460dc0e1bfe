"""Each family's answers to the optional-capability protocols of :mod:`memrl_trl.envs.family`.

A runtime-checkable protocol only checks that the members are there, so these tests pin what every family
offers: an env must answer ``isinstance`` truthfully (the MuJoCo families offer ``transition`` only with
``simulator="rollout"`` and no termination).
"""

from __future__ import annotations

import importlib.util

import pytest
import torch

from memrl_trl.envs import GridNavigationEnv, PointNavigationEnv
from memrl_trl.envs.family import (
    KeepsFigureTrajectories,
    SupportsDirectStepping,
    SupportsExactModel,
    SupportsFigures,
    SupportsRandomGenerator,
    SupportsTaskValidation,
    TabularModel,
    random_generators,
)

PROTOCOLS = (KeepsFigureTrajectories, SupportsDirectStepping, SupportsExactModel, SupportsFigures,
             SupportsTaskValidation, SupportsRandomGenerator)


def _answers(env) -> set[str]:
    return {p.__name__ for p in PROTOCOLS if isinstance(env, p)}


def test_grid_offers_every_capability_and_an_exact_model_that_is_a_tabular_model():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4, seed=0)
    assert _answers(env) == {p.__name__ for p in PROTOCOLS}
    assert isinstance(env.exact_model(0.9), TabularModel)
    assert random_generators(env) == [env.rng]


def test_point_navigation_steps_directly_and_draws_figures_but_has_no_exact_model():
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=4, seed=0)
    assert _answers(env) == {"KeepsFigureTrajectories", "SupportsDirectStepping", "SupportsFigures",
                            "SupportsRandomGenerator"}
    assert env.figure_trajectories > 0


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs mujoco")
def test_locomotion_offers_transition_only_where_it_can_step_directly():
    from memrl_trl.envs import AntDirEnv, HalfCheetahVelEnv

    fast = HalfCheetahVelEnv(num_tasks=1, num_trajectories=1, horizon=3)            # simulator=auto -> rollout
    slow = HalfCheetahVelEnv(num_tasks=1, num_trajectories=1, horizon=3, simulator="gymnasium")
    ant = AntDirEnv(num_tasks=1, num_trajectories=1, horizon=3)                     # terminates early
    try:
        assert fast.simulator == "rollout" and _answers(fast) == {"SupportsDirectStepping", "SupportsRandomGenerator"}
        assert _answers(slow) == {"SupportsRandomGenerator"}
        assert _answers(ant) == {"SupportsRandomGenerator"}
        # the presence is honest whichever way Python looks it up (3.12's protocols use getattr_static)
        import inspect

        for env, offers in ((fast, True), (slow, False), (ant, False)):
            try:
                inspect.getattr_static(env, "transition")
                found = True
            except AttributeError:
                found = False
            assert found is offers
        obs, reward, terminated = fast.transition(None, torch.zeros(1, 1, 6))
        assert obs.shape == (1, 1, 17) and reward.shape == (1, 1, 1) and terminated is None
    finally:
        for env in (fast, slow, ant):
            env.close()


@pytest.mark.skipif(importlib.util.find_spec("metaworld") is None, reason="needs metaworld")
def test_metaworld_validates_its_task_ids_and_steps_through_gymnasium():
    from memrl_trl.envs.metaworld import MetaWorldML1Env

    env = MetaWorldML1Env(num_tasks=1, num_trajectories=1, horizon=3)
    try:
        assert _answers(env) == {"SupportsTaskValidation", "SupportsRandomGenerator"}
    finally:
        env.close()


def test_a_plain_object_offers_nothing():
    assert _answers(object()) == set()
    assert random_generators(object()) == []


def test_importing_the_envs_imports_no_matplotlib():
    import subprocess
    import sys

    code = ("import sys; import memrl_trl.envs, memrl_trl.envs.grid_navigation, memrl_trl.envs.point_navigation; "
            "import memrl_trl.envs.plots; print('matplotlib' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "False"


def test_the_families_plot_run_hooks_write_their_figures(tmp_path):
    grid = GridNavigationEnv(num_tasks=2, num_trajectories=1, size=2, horizon=2)
    entry = {"iteration": 0, "goal": [[1, 1], [-1, 0]], "paths": [[(0, 0), (1, 0), (1, 1)], [(0, 0), (-1, 0)]],
             "sampled_adapted_return": [0.5, 0.4], "optimal_return": [1.0, 1.0],
             "normalized_adapted_return": [0.5, 0.4], "normalized_meta_return": [0.2, 0.1]}
    grid.plot_run([entry, dict(entry, iteration=3)], tmp_path)
    assert (tmp_path / "navigation.png").exists() and (tmp_path / "reward_curves.png").exists()
    grid.plot_run([{"iteration": 0, "goal": [[1, 1]]}], tmp_path / "none")      # no paths (sampled): no figure
    point = PointNavigationEnv(num_tasks=2, num_trajectories=1, horizon=2)
    paths = [[[[0.0, 0.0], [0.1, 0.0], [0.2, 0.1]]], [[[0.0, 0.0], [-0.1, 0.0], [-0.1, -0.1]]]]
    point.plot_run([{"iteration": 0, "goal": [[0.2, 0.1], [-0.1, -0.1]], "trajectories": paths}], tmp_path)
    assert (tmp_path / "trajectories.png").exists()
