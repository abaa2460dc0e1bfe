"""The MuJoCo locomotion families: rewards recomputed from the simulator's state, tasks per sub-env, action
scaling, early termination and its partial resets, seeding, and gymnasium registration."""

import gymnasium
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.envs import AntDirEnv, HalfCheetahDirEnv, HalfCheetahVelEnv
from memrl_trl.envs.family import validate_tasks
from memrl_trl.modules import make_gaussian_policy
from memrl_trl.objectives import valid_mask


def _step_recording_state(env, td):
    """One env step, with every sub-env's simulator state read before and after it."""
    sims = env._sims
    x_before = np.array([s.data.qpos[0] for s in sims])
    torso_before = np.array([s.data.xpos[1, 0] for s in sims])      # body 1: the Ant's torso
    out = env.step(td)
    after = {
        "x": np.array([s.data.qpos[0] for s in sims]),
        "torso": np.array([s.data.xpos[1, 0] for s in sims]),
        "z": np.array([s.data.qpos[2] for s in sims]),
        "ctrl": np.stack([s.data.ctrl.copy() for s in sims]),
        "cfrc": np.stack([s.data.cfrc_ext[1:].copy() for s in sims]),
        "dt": sims[0].dt,
    }
    return out, x_before, torso_before, after


def _actions(env, generator):
    """Actions of the policy's scale (the env divides by action_scale = 10), many outside the box."""
    return 15 * torch.randn(*env.batch_size, env.action_spec.shape[-1], generator=generator)


@pytest.mark.parametrize("cls, field, values, forward", [
    (HalfCheetahVelEnv, "velocity", [0.0, 1.7], lambda v, task: -np.abs(v - task)),
    (HalfCheetahDirEnv, "direction", [-1.0, 1.0], lambda v, task: task * v),
], ids=["vel", "dir"])
def test_cheetah_reward_and_observation_from_the_simulator_state(cls, field, values, forward):
    env = cls(num_tasks=2, num_trajectories=3, horizon=20, seed=0, simulator="gymnasium")
    env.set_task(TensorDict({field: torch.tensor(values).unsqueeze(-1)}, batch_size=[2]))
    td = env.reset()
    gen = torch.Generator().manual_seed(1)
    task = np.repeat(values, 3)                                                  # row b: task b, 3 trajectories
    for _ in range(4):
        td["action"] = _actions(env, gen)
        out, x0, _, after = _step_recording_state(env, td)
        a = np.clip(td["action"].reshape(6, -1).double().numpy() / 10.0, -1, 1)
        np.testing.assert_allclose(after["ctrl"], a, rtol=0, atol=1e-12)        # the simulator got clip(a / 10)
        v = (after["x"] - x0) / after["dt"]
        expected = forward(v, task) - 0.05 * (a ** 2).sum(-1)
        np.testing.assert_allclose(out["next", "reward"].reshape(6).numpy(), expected, rtol=1e-5, atol=1e-5)
        # the observation is HalfCheetah-v5's: qpos without the x coordinate, then qvel
        sim = env._sims[5]
        obs = np.concatenate([sim.data.qpos[1:], sim.data.qvel])
        np.testing.assert_allclose(out["next", "observation"][1, 2].numpy(), obs, rtol=1e-6, atol=1e-6)
        td = out["next"]


@pytest.mark.parametrize("cls, field, values", [(HalfCheetahVelEnv, "velocity", [0.4, 1.9]),
                                                 (HalfCheetahDirEnv, "direction", [-1.0, 1.0])])
def test_rollout_simulator_matches_gymnasium_and_its_rewards_follow_from_its_physics_states(cls, field, values):
    """simulator=rollout (one mujoco.rollout call per step for all sub-envs) against gymnasium's own step: the same
    observations and rewards bit for bit until the constraint solver's warm start (which rollout does not carry
    between calls) first matters, then equally valid physics that drift apart chaotically."""
    rolls = []
    for sim in ("gymnasium", "rollout"):
        env = cls(num_tasks=2, num_trajectories=2, horizon=40, seed=4, simulator=sim)
        env.set_task({field: values})
        torch.manual_seed(0)
        rolls.append(env.rollout(40, break_when_any_done=False))
    gym_roll, fast = rolls
    assert env.simulator == "rollout"
    for key in (("next", "observation"), ("next", "reward")):
        assert torch.equal(gym_roll[key][:, :, :20], fast[key][:, :, :20])
        assert (gym_roll[key] - fast[key]).abs().max() < 1e-3
    # the reward recomputed from the physics states the env keeps (time, qpos, qvel): x_velocity = Δqpos[0] / dt
    td = env.reset()
    before = env._physics.copy()
    td["action"] = _actions(env, torch.Generator().manual_seed(3))
    out = env.step(td)
    a = np.clip(td["action"].reshape(4, -1).double().numpy() / 10.0, -1, 1)
    v = (env._physics[:, 1] - before[:, 1]) / env._sims[0].dt
    task = np.repeat(values, 2)
    forward = -np.abs(v - task) if field == "velocity" else task * v
    np.testing.assert_allclose(out["next", "reward"].reshape(4).numpy(), forward - 0.05 * (a ** 2).sum(-1),
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out["next", "observation"].reshape(4, -1).numpy(),
                               np.concatenate([env._physics[:, 2:10], env._physics[:, 10:19]], axis=1), rtol=1e-6)


def test_a_task_set_mid_episode_takes_effect_at_the_next_reset_in_both_simulators():
    rolls = []
    for sim in ("gymnasium", "rollout"):
        env = HalfCheetahVelEnv(num_tasks=2, num_trajectories=1, horizon=10, seed=1, simulator=sim)
        env.set_task({"velocity": [0.5, 1.5]})
        td = env.reset()
        gen = torch.Generator().manual_seed(0)
        rewards = []
        for t in range(6):
            if t == 3:
                env.set_task({"velocity": [2.5, -2.5]})
            td["action"] = _actions(env, gen)
            out = env.step(td)
            rewards.append(out["next", "reward"].clone())
            td = out["next"]
        rolls.append(torch.stack(rewards))
        assert (td["task", "velocity"].squeeze(-1) == torch.tensor([[0.5], [1.5]])).all()   # still the old tasks
        assert env.reset()["task", "velocity"].squeeze(-1).tolist() == [[2.5], [-2.5]]       # the new ones now
    assert torch.equal(rolls[0], rolls[1])


def test_rollout_simulator_is_refused_where_the_state_does_not_give_the_reward():
    with pytest.raises(ValueError, match=r"env\.simulator=rollout is not available for AntDirEnv"):
        AntDirEnv(num_tasks=1, num_trajectories=1, simulator="rollout")
    with pytest.raises(ValueError, match=r"env\.simulator must be auto, gymnasium or rollout; got 'mjx'"):
        HalfCheetahVelEnv(num_tasks=1, num_trajectories=1, simulator="mjx")


def test_ant_dir_reward_from_the_simulator_state():
    env = AntDirEnv(num_tasks=2, num_trajectories=2, horizon=20, seed=0)
    env.set_task({"direction": [1.0, -1.0]})
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    contacts = []
    for _ in range(10):                            # the Ant starts above the floor: touches it within a few steps
        td["action"] = 0.3 * _actions(env, gen)
        out, _, torso0, after = _step_recording_state(env, td)
        a = np.clip(td["action"].reshape(4, -1).double().numpy() / 10.0, -1, 1)
        v = (after["torso"] - torso0) / after["dt"]
        healthy = (after["z"] >= 0.2) & (after["z"] <= 1.0)
        contact = 5e-4 * (np.clip(after["cfrc"], -1, 1) ** 2).reshape(4, -1).sum(-1)
        expected = np.array([1, 1, -1, -1]) * v + 1.0 * healthy - 0.5 * (a ** 2).sum(-1) - contact
        np.testing.assert_allclose(out["next", "reward"].reshape(4).numpy(), expected, rtol=1e-5, atol=1e-5)
        contacts.append(contact.max())
        td = out["next"]
    assert max(contacts) > 0                       # contact forces are computed (gymnasium v4's were zeros)


def test_each_sub_env_gets_its_tasks_at_reset_and_keeps_them_in_the_tensordict():
    env = HalfCheetahVelEnv(num_tasks=3, num_trajectories=2, horizon=5, seed=0)
    env.set_task({"velocity": [0.25, 1.0, 2.0]})
    assert [s.velocity for s in env._sims] == [1.0] * 6           # takes effect at the next reset, not before
    td = env.reset()
    assert [s.velocity for s in env._sims] == [0.25, 0.25, 1.0, 1.0, 2.0, 2.0]
    assert td["task", "velocity"].squeeze(-1).tolist() == [[0.25, 0.25], [1.0, 1.0], [2.0, 2.0]]
    roll = env.rollout(5, break_when_any_done=False)
    assert (roll["next", "task", "velocity"] == td["task", "velocity"].unsqueeze(2)).all()
    assert env.get_task()["velocity"].squeeze(-1).tolist() == [0.25, 1.0, 2.0]


def test_tasks_outside_the_spec_and_bad_sizes_are_refused():
    env = HalfCheetahVelEnv(num_tasks=2, num_trajectories=1, horizon=5)
    with pytest.raises(ValueError, match=r"velocity \[\[4\.0\]\] lie outside the allowed range \[-3, 3\]"):
        env.set_task({"velocity": [1.0, 4.0]})
    with pytest.raises(ValueError, match=r"batch size \[3\] for an env of 2 tasks"):
        env.set_task({"velocity": [1.0, 1.0, 1.0]})
    with pytest.raises(ValueError, match=r"fields \['goal'\] but HalfCheetahVelEnv takes \['velocity'\]"):
        validate_tasks(TensorDict(goal=torch.zeros(2, 1), batch_size=[2]), env)
    with pytest.raises(ValueError, match=r"env\.num_trajectories must be an integer >= 1"):
        HalfCheetahVelEnv(num_tasks=1, num_trajectories=0)
    with pytest.raises(ValueError, match=r"env\.action_scale must be a finite number > 0"):
        HalfCheetahVelEnv(num_tasks=1, action_scale=0)


def test_same_seed_same_rollout_other_seed_other_rollout():
    def roll(seed):
        env = HalfCheetahVelEnv(num_tasks=2, num_trajectories=2, horizon=10, seed=seed)
        torch.manual_seed(0)
        return env.rollout(10, break_when_any_done=False)

    a, b, c = roll(5), roll(5), roll(6)
    assert (a["next", "observation"] == b["next", "observation"]).all()
    assert (a["next", "reward"] == b["next", "reward"]).all()
    assert not torch.equal(a["observation"][..., 0, :], c["observation"][..., 0, :])   # another reset noise
    # each sub-env starts from its own noise: gymnasium's init_qpos + U(-0.1, 0.1), init_qvel + 0.1·N(0, 1)
    first = a["observation"][..., 0, :].reshape(4, -1)
    assert len(torch.unique(first, dim=0)) == 4 and first[:, :8].abs().max() <= 0.1


def test_ant_termination_resets_only_the_ended_sub_envs_and_the_estimator_masks_after_it():
    """Ant's healthy termination, through the trainer's sampler (a TorchRL Collector): an ended episode restarts
    from a fresh reset in the same batch, and valid_mask drops every step after the first done."""
    env = AntDirEnv(num_tasks=2, num_trajectories=3, horizon=30, seed=0, healthy_z_range=(0.2, 0.75))
    env.set_task({"direction": [1.0, -1.0]})
    torch.manual_seed(0)
    policy = make_gaussian_policy(obs_dim=105, action_dim=8, hidden=8, init_std=3.0)
    batch = TrajectorySampler(env, policy).sample()
    terminated = batch["next", "terminated"].squeeze(-1)
    assert batch.batch_size == torch.Size([2, 3, 30])
    assert 0 < int(terminated.any(-1).sum()) < 6                      # some episodes end early, not all
    b, d, h = (int(i) for i in terminated.nonzero()[0])
    assert batch["next", "observation"][b, d, h, 0] > 0.75 or batch["next", "observation"][b, d, h, 0] < 0.2
    if h + 1 < 30:                                                     # the next step starts a fresh episode
        assert int(batch["elapsed_steps"][b, d, h + 1]) == 0
        assert 0.65 <= float(batch["observation"][b, d, h + 1, 0]) <= 0.85      # the torso's z at reset
    mask = valid_mask(batch["next", "done"].squeeze(-1))
    assert mask[b, d, : h + 1].all() and not mask[b, d, h + 1:].any()
    assert (batch["task", "direction"][0] == 1).all() and (batch["task", "direction"][1] == -1).all()


def test_gymnasium_ids_are_registered_and_take_tasks():
    env = gymnasium.make("memrl_trl/HalfCheetahVel-v0", velocity=1.5)
    env.reset(seed=0)
    _, r, *_ , info = env.step(np.zeros(6, dtype=np.float32))
    assert r == pytest.approx(-abs(info["x_velocity"] - 1.5))
    env.unwrapped.set_task(velocity=0.5)
    assert env.unwrapped.get_task() == {"velocity": 0.5}
    with pytest.raises(ValueError, match="velocity must be a finite number"):
        env.unwrapped.set_task(velocity=float("nan"))
    assert "memrl_trl/AntDir-v0" in gymnasium.registry and "memrl_trl/HalfCheetahDir-v0" in gymnasium.registry


def test_mujoco_warnings_go_to_the_logger_and_no_log_file_is_written(tmp_path, monkeypatch, caplog):
    """MuJoCo writes MUJOCO_LOG.TXT only when no user warning handler is installed: the envs install one that
    logs (MuJoCo 3.3.0 emits no warning for these models, so the handler is called directly)."""
    import logging

    import mujoco

    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(None)                  # as in a fresh process
    try:
        monkeypatch.chdir(tmp_path)
        HalfCheetahDirEnv(num_tasks=1, num_trajectories=1, horizon=2).rollout(2)
        handler = mujoco.get_mju_user_warning()
    finally:
        mujoco.set_mju_user_warning(previous)
    assert handler is not None
    with caplog.at_level(logging.DEBUG, logger="memrl_trl.envs.locomotion"):
        handler("compiler attribute 'settotalmass' is deprecated")
    assert "MuJoCo: compiler attribute 'settotalmass' is deprecated" in caplog.text
    assert list(tmp_path.iterdir()) == []
