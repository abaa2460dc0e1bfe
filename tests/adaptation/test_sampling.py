import torch
from tensordict import TensorDict

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.modules import make_policy, stack_params

BIAS = ("module", "0", "module", "net", "4", "bias")


def _sampler(goals, D=5, H=6, hidden=8):
    actor = make_policy(hidden=hidden, seed=0)
    env = GridNavigationEnv(num_tasks=len(goals), num_trajectories=D, horizon=H, goals=goals)
    return TrajectorySampler(env, actor), actor


def test_each_batch_is_one_fresh_episode_per_sub_env(paper_goals):
    sampler, _ = _sampler(paper_goals)
    for _ in range(2):
        batch = sampler.sample()
        assert batch.batch_size == torch.Size([3, 5, 6])
        assert batch["elapsed_steps"][..., 0, 0].eq(0).all()
        assert batch["observation"][..., 0, :].eq(0).all()
        assert batch["next", "done"][..., -1, 0].all()
    sampler.close()


def test_new_goals_apply_to_the_next_batch(paper_goals):
    sampler, _ = _sampler(paper_goals)
    sampler.sample()
    new = torch.tensor([[1.0, 1.0], [-2.0, 0.0], [0.0, 5.0]])
    sampler.set_tasks(new)
    assert torch.equal(sampler.sample()["task", "goal"], new[:, None, None].expand(3, 5, 6, 2))


def test_task_stacked_parameters_drive_their_own_task(paper_goals):
    sampler, actor = _sampler(paper_goals)
    w = TensorDict.from_module(actor)
    before = w.data.clone()
    theta = stack_params(w, 3)
    for i, action in enumerate([3, 1, 4]):              # right, up, left
        theta[BIAS][i] = torch.nn.functional.one_hot(torch.tensor(action), 5) * 60.0
    batch = sampler.sample(theta)
    assert batch["action"][0].eq(3).all() and batch["action"][1].eq(1).all() and batch["action"][2].eq(4).all()
    # the actor's own parameters are back in place afterwards
    assert (TensorDict.from_module(actor).data == before).all()
    assert len(sampler.sample()["action"].unique()) > 1
