"""Variable-length episodes: only the steps up to and including each trajectory's first done count.

Collectors reset a sub-env after a done and keep stepping a new episode inside the same H window; those steps
carry large rewards here, so any leak shows.
"""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.meta.maml import dice_surrogate
from memrl_trl.modules import make_policy
from memrl_trl.objectives import PolicyGradientLoss, discounted_reward_to_go, sampled_return, valid_mask

GAMMA = 0.9
H = 6
LENGTHS = [2, 4, 6]          # trajectory j's first done is at step LENGTHS[j] - 1 (the last one by truncation at H)
FAKE = 100.0                 # rewards of the auto-reset episode after a done: must be ignored


def _batch(seed=0):
    """One task, D=3 trajectories of the grid's layout, ending at steps 2, 4 and H, then a fake new episode."""
    g = torch.Generator().manual_seed(seed)
    D = len(LENGTHS)
    reward = torch.rand(D, H, generator=g)
    done = torch.zeros(D, H, dtype=torch.bool)
    for j, L in enumerate(LENGTHS):
        done[j, L - 1] = True
        reward[j, L:] = FAKE
    done[0, 4] = True                           # the auto-reset episode of trajectory 0 ends too: not a new start
    obs = torch.randint(-5, 6, (D, H, 2), generator=g).float()
    action = torch.randint(0, 5, (D, H), generator=g)
    td = TensorDict({"observation": obs, "action": action,
                     "next": {"reward": reward.unsqueeze(-1), "done": done.unsqueeze(-1)}}, batch_size=[D, H])
    return td.unsqueeze(0)                      # [T=1, D, H]


def _hand_returns():
    """R^h_j = Σ_{h≤l<L_j} γ^l r_jl, the returns Σ_{l<L_j} γ^l r_jl and Σ_{l<L_j} r_jl, by explicit loops."""
    r = _batch()["next", "reward"][0, ..., 0]
    R = torch.zeros(len(LENGTHS), H)
    for j, L in enumerate(LENGTHS):
        for h in range(L):
            R[j, h] = sum(GAMMA**l * r[j, l] for l in range(h, L))
    undiscounted = torch.stack([r[j, :L].sum() for j, L in enumerate(LENGTHS)])
    return R, R[:, 0].mean(), undiscounted.mean()


def test_valid_mask_is_true_up_to_and_including_the_first_done():
    done = torch.tensor([[False, True, False, True], [False, False, False, False], [True, False, False, False]])
    assert valid_mask(done).tolist() == [[True, True, False, False], [True] * 4, [True, False, False, False]]
    mask = valid_mask(_batch()["next", "done"][0, ..., 0])
    assert mask.sum(-1).tolist() == LENGTHS


def test_loss_return_and_sampled_return_count_only_the_first_episode():
    _, ret, undiscounted = _hand_returns()
    batch = _batch()
    out = PolicyGradientLoss(make_policy(hidden=4, seed=0), gamma=GAMMA)(batch)
    torch.testing.assert_close(out["return"], ret.reshape(1))
    torch.testing.assert_close(sampled_return(batch, GAMMA), ret.reshape(1))
    torch.testing.assert_close(sampled_return(batch, GAMMA, discounted=False), undiscounted.reshape(1))
    assert out["return"].item() < FAKE * 0.1                  # no fake reward leaked
    # without a done key every step counts (the fake rewards are then real ones)
    no_done = batch.exclude(("next", "done"))
    r = batch["next", "reward"][..., 0]
    torch.testing.assert_close(sampled_return(no_done, GAMMA), discounted_reward_to_go(r, GAMMA)[..., 0].mean(-1))
    torch.testing.assert_close(sampled_return(no_done, GAMMA, discounted=False), r.sum(-1).mean(-1))


def _hand_gradient(actor, batch, weights):
    """mean_j Σ_{h<L_j} ∇log π(a_jh|s_jh) ψ_jh, one log-prob at a time."""
    net = actor.module[0].module
    params = list(actor.parameters())
    total = 0.0
    for j, L in enumerate(LENGTHS):
        for h in range(L):
            logits = net(batch["observation"][0, j, h])
            lp = torch.log_softmax(logits, -1)[batch["action"][0, j, h]]
            total = total + lp * weights[j, h]
    return torch.autograd.grad(total / len(LENGTHS), params)


def test_surrogate_gradient_is_the_sum_over_valid_steps():
    R, _, _ = _hand_returns()
    actor = make_policy(hidden=4, seed=1)
    batch = _batch()
    loss = PolicyGradientLoss(actor, gamma=GAMMA)
    got = torch.autograd.grad(-loss(batch)["loss_objective"], list(actor.parameters()))
    for a, b in zip(got, _hand_gradient(actor, batch, R)):
        torch.testing.assert_close(a, b)


def test_leave_one_out_baseline_with_masking_by_hand():
    R, _, _ = _hand_returns()
    actor = make_policy(hidden=4, seed=2)
    batch = _batch()
    b = torch.stack([(R.sum(0) - R[j]) / 2 for j in range(3)])      # other trajectories' R^h (0 after their end)
    got = torch.autograd.grad(-PolicyGradientLoss(actor, gamma=GAMMA, baseline="leave_one_out")(batch)
                              ["loss_objective"], list(actor.parameters()))
    for a, c in zip(got, _hand_gradient(actor, batch, R - b)):
        torch.testing.assert_close(a, c)


@pytest.mark.parametrize("baseline", ["none", "leave_one_out", "linear"])
def test_dice_surrogate_with_done_masking(baseline):
    """DiCE's value is the masked sampled return and its gradient the masked estimator (with its baseline)."""
    actor = make_policy(hidden=4, seed=3)
    batch = _batch().expand(2, 3, H).clone()                  # two tasks (the same data) so D >= 2 per task
    batch["next", "reward"][1] *= 0.5
    loss = PolicyGradientLoss(actor, gamma=GAMMA, baseline=baseline)
    reward_raw = batch["next", "reward"][..., 0]
    valid = valid_mask(batch["next", "done"][..., 0])
    value = dice_surrogate(loss.log_prob(batch), reward_raw, GAMMA, baseline, valid=valid,
                           observation=batch["observation"])
    torch.testing.assert_close(value.detach(), sampled_return(batch, GAMMA))
    g_dice = torch.autograd.grad(value.sum(), list(actor.parameters()))
    g_loss = torch.autograd.grad(-loss(batch)["loss_objective"], list(actor.parameters()))
    for a, b in zip(g_dice, g_loss):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_entropy_bonus_counts_only_valid_steps():
    actor = make_policy(hidden=4, seed=4)
    batch = _batch()
    out = PolicyGradientLoss(actor, gamma=GAMMA, entropy_coeff=0.5)(batch)
    with torch.no_grad():
        p = torch.softmax(actor.module[0].module(batch["observation"][0]), -1)
        ent = -(p * p.log()).sum(-1)                           # [D, H]
    per_traj = torch.stack([ent[j, :L].sum() for j, L in enumerate(LENGTHS)])
    torch.testing.assert_close(out["loss_entropy"], -0.5 * per_traj.mean())
    torch.testing.assert_close(out["entropy"], (per_traj.sum() / sum(LENGTHS)).reshape(1))


def test_junk_after_a_done_does_not_reach_the_loss():
    """Non-finite rewards in the auto-reset steps (an env that signals an invalid state) are dropped too."""
    actor = make_policy(hidden=4, seed=5)
    batch = _batch()
    ref = PolicyGradientLoss(actor, gamma=GAMMA, baseline="linear")(batch)
    batch["next", "reward"][0, 0, 3] = float("inf")
    batch["observation"][0, 1, 5] = float("nan")
    out = PolicyGradientLoss(actor, gamma=GAMMA, baseline="linear")(batch)
    torch.testing.assert_close(out["loss_objective"], ref["loss_objective"])
    torch.testing.assert_close(out["return"], ref["return"])
