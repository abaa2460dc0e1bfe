"""On the grid (fixed horizon, the only done at the last step, categorical policy, baselines "none" and
"leave_one_out") the done-masked estimator gives exactly the numbers of the unmasked formulas, bit for bit.

The reference below is the estimator as it was written before done masking (kept here verbatim in its
arithmetic), so any reordering of a sum or an extra rounding in the masked path shows as a mismatch.
"""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.meta.maml import dice_surrogate
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import MoreauProximalLoss, sampled_return, squared_distance


def _reference_reward_to_go(reward, gamma):
    H = reward.shape[-1]
    disc = gamma ** torch.arange(H, dtype=reward.dtype, device=reward.device)
    return (disc * reward).flip(-1).cumsum(-1).flip(-1)


def _reference_loss(actor, batch, theta, w, gamma, baseline, c, lam):
    reward = batch.get(("next", "reward")).reshape(batch.batch_size)
    R = _reference_reward_to_go(reward, gamma)
    with theta.to_module(actor, preserve_module_state=False):
        dist = actor.get_dist(batch)
    log_prob = dist.log_prob(batch.get("action"))
    Rd = R.detach()
    if baseline == "leave_one_out":
        D = Rd.shape[-2]
        Rd = Rd - (Rd.sum(-2, keepdim=True) - Rd) / (D - 1)
    surrogate = (log_prob * Rd).sum(-1).mean(-1)
    ret = R[..., 0].mean(-1).detach()
    out = {"loss_objective": -surrogate.sum(), "objective": surrogate.detach(), "return": ret,
           "return_mean": ret.mean()}
    if c:
        ent = dist.entropy()
        out["loss_entropy"] = -c * ent.sum(-1).mean(-1).sum()
        out["entropy"] = ent.mean((-2, -1)).detach()
    prox = 0.5 * lam * squared_distance(theta, w)
    out["loss_proximal"], out["proximal"] = prox.sum(), prox.detach()
    return out


def _reference_dice(log_prob, reward, gamma, baseline):
    H = reward.shape[-1]
    disc = gamma ** torch.arange(H, dtype=reward.dtype, device=reward.device)
    value = (torch.exp(log_prob.cumsum(-1) - log_prob.cumsum(-1).detach()) * (disc * reward).detach()).sum(-1)
    if baseline == "leave_one_out":
        D = reward.shape[-2]
        R = _reference_reward_to_go(reward, gamma).detach()
        b = (R.sum(-2, keepdim=True) - R) / (D - 1)
        value = value + ((1.0 - torch.exp(log_prob - log_prob.detach())) * b).sum(-1)
    return value.mean(-1)


def _grid(backend):
    actor = make_policy(hidden=16, seed=0)
    env = GridNavigationEnv(num_tasks=3, num_trajectories=5, horizon=7, seed=0)
    sampler = TrajectorySampler(env, actor, backend=backend)
    sampler.set_tasks(torch.tensor([[4.0, 4.0], [-4.0, 3.0], [2.0, -4.0]]))
    w = TensorDict.from_module(actor).data
    theta = stack_params(w, 3)
    theta = (theta + 0.3 * theta.apply(torch.randn_like)).requires_grad_(True)
    batch = sampler.sample(theta)
    done = batch["next", "done"][..., 0]
    assert done[..., -1].all() and not done[..., :-1].any()      # the masked path runs, with nothing to mask
    return actor, w, theta, batch


@pytest.mark.parametrize("backend", ["collector", "direct"])
@pytest.mark.parametrize("baseline", ["none", "leave_one_out"])
@pytest.mark.parametrize("c", [0.0, 0.2])
def test_loss_values_and_gradients_are_bit_identical(backend, baseline, c):
    actor, w, theta, batch = _grid(backend)
    gamma, lam = 0.9, 2.0
    out = MoreauProximalLoss(actor, lam=lam, gamma=gamma, baseline=baseline, entropy_coeff=c)(
        batch, params=theta, anchor=w)
    ref = _reference_loss(actor, batch, theta, w, gamma, baseline, c, lam)
    for key, value in ref.items():
        assert torch.equal(out[key], value), key
    leaves = list(theta.values(True, True))

    def total(o):
        return o["loss_objective"] + o["loss_proximal"] + (o["loss_entropy"] if c else 0)

    for a, b in zip(torch.autograd.grad(total(out), leaves), torch.autograd.grad(total(ref), leaves)):
        assert torch.equal(a, b)
    assert torch.equal(sampled_return(batch, gamma), ref["return"])


@pytest.mark.parametrize("baseline", ["none", "leave_one_out"])
def test_dice_value_gradient_and_hessian_are_bit_identical(baseline):
    actor, w, theta, batch = _grid("direct")
    loss = MoreauProximalLoss(actor, gamma=0.9, baseline=baseline)
    reward, valid = loss.rewards(batch)
    log_prob = loss.log_prob(batch, theta)
    leaves = list(theta.values(True, True))
    results = []
    for value in (dice_surrogate(log_prob, reward, 0.9, baseline, valid=valid),
                  _reference_dice(log_prob, batch["next", "reward"].reshape(batch.batch_size), 0.9, baseline)):
        g = torch.autograd.grad(value.sum(), leaves, create_graph=True)
        hv = torch.autograd.grad(sum(x.sum() for x in g), leaves, retain_graph=True)
        results.append([value.detach(), *[x.detach() for x in g], *hv])
    for a, b in zip(*results):
        assert torch.equal(a, b)
