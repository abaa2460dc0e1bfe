"""Every family env works under TorchRL's standard transforms: ``StepCounter``, ``RewardSum`` and ``InitTracker``
add their keys beside the family's own (no key collides), leave the family's keys as the bare env gives them, and
their keys hold what they promise, checked against step indices and rewards summed by hand."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, TransformedEnv

from memrl_trl.envs import GridNavigationEnv, HalfCheetahVelEnv, PointNavigationEnv
from tests.helpers import replay_policy

H = 4              # the horizon: episodes end by truncation at step H, and the rollout runs on into a second one
T = H + 3
#: the keys StepCounter, RewardSum and InitTracker write
TRANSFORM_KEYS = {"step_count", "episode_reward", "is_init"}


def _grid():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=3, horizon=H, start="uniform", seed=0)
    env.set_task(TensorDict(goal=torch.tensor([[4, 4], [-4, 3]]), batch_size=[2]))
    return env


def _point():
    env = PointNavigationEnv(num_tasks=2, num_trajectories=3, horizon=H, seed=0)
    env.set_task(TensorDict(goal=torch.tensor([[0.3, -0.2], [-0.4, 0.1]]), batch_size=[2]))
    return env


def _cheetah():
    env = HalfCheetahVelEnv(num_tasks=2, num_trajectories=1, horizon=H, seed=0)
    env.set_task(TensorDict(velocity=torch.tensor([[0.5], [1.5]]), batch_size=[2]))
    return env


FAMILIES = {"grid": _grid, "point_navigation": _point, "half_cheetah_vel": _cheetah}
#: the families' own step counter (named so that StepCounter's "step_count" does not silently replace it)
OWN_COUNTER = "elapsed_steps"


def _keys(td):
    return {k for k in td.keys(True, True) if k != "next"}


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_the_standard_transforms_add_their_keys_beside_the_familys_own(family):
    make = FAMILIES[family]
    bare, wrapped = make(), TransformedEnv(make(), Compose(StepCounter(), RewardSum(), InitTracker()))
    own = set(bare.full_observation_spec.keys(True, True)) | set(bare.full_reward_spec.keys(True, True))
    assert not own & TRANSFORM_KEYS                                 # nothing for a transform to take over
    actions = [bare.action_spec.rand() for _ in range(T)]
    plain = bare.rollout(T, replay_policy(actions), break_when_any_done=False)
    rollout = wrapped.rollout(T, replay_policy(actions), break_when_any_done=False)

    # the family's keys are exactly the bare env's, and the transforms add exactly theirs
    assert _keys(rollout) == _keys(plain) | TRANSFORM_KEYS | {("next", k) for k in TRANSFORM_KEYS}
    for key in _keys(plain):
        torch.testing.assert_close(rollout[key], plain[key], rtol=0, atol=0, msg=f"{key} changed")

    # StepCounter: steps taken in the episode, 0 at each reset (t = 0 and t = H) and equal to the family's counter
    t = torch.arange(T)
    expected_count = (t % H).expand(*rollout.batch_size).unsqueeze(-1)
    assert torch.equal(rollout["step_count"], expected_count)
    assert torch.equal(rollout["next", "step_count"], expected_count + 1)
    assert torch.equal(rollout[OWN_COUNTER], rollout["step_count"])
    assert torch.equal(rollout["next", "truncated"].squeeze(-1), ((t + 1) % H == 0).expand(*rollout.batch_size))

    # InitTracker: True on the first step of each episode
    assert torch.equal(rollout["is_init"].squeeze(-1), (t % H == 0).expand(*rollout.batch_size))

    # RewardSum: the episode's rewards summed by hand, restarting after the truncation at step H
    reward = plain["next", "reward"]
    by_hand = torch.cat([reward[..., :H, :].cumsum(-2), reward[..., H:, :].cumsum(-2)], dim=-2)
    torch.testing.assert_close(rollout["next", "episode_reward"], by_hand)
    assert reward[..., H:, :].abs().sum() > 0                      # the second episode's rewards are not all 0
