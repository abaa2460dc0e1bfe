"""The optional entropy bonus of the inner loss (issue 5): value and gradient against the formula by hand."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from memrl_trl.envs import GridNavigationEnv
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import Estimator, MoreauProximalLoss, PolicyGradientLoss


def _batch(actor, goals, D=4, H=6):
    env = GridNavigationEnv(num_tasks=len(goals), num_trajectories=D, horizon=H, goals=goals)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        return env.rollout(H, actor, break_when_any_done=False)


def _entropy_by_hand(actor, theta, batch):
    """Σ_i mean_j Σ_h H(π(·|s_ijh; θ_i)), with π from a plain softmax of the network's logits."""
    total, per_step = 0.0, []
    net = actor.module[0].module
    for i in range(batch.batch_size[0]):
        with theta[i].to_module(actor, preserve_module_state=False):
            logits = net(batch["observation"][i])                     # [D, H, A]
        p = torch.softmax(logits, -1)
        ent = -(p * torch.log(p)).sum(-1)                              # [D, H]
        total = total + ent.sum(-1).mean()
        per_step.append(ent.mean())
    return total, torch.stack(per_step)


def test_entropy_bonus_value_and_gradient_match_the_formula(paper_goals):
    c, lam = 0.3, 2.0
    actor = make_policy(hidden=8, seed=1)
    w = TensorDict.from_module(actor).data
    batch = _batch(actor, paper_goals)
    theta = stack_params(w, 3)
    theta = (theta + 0.1 * theta.apply(torch.randn_like)).requires_grad_(True)   # three different θ_i

    out = MoreauProximalLoss(actor, lam=lam, entropy_coeff=c)(batch, params=theta, anchor=w)
    ref = MoreauProximalLoss(actor, lam=lam)(batch, params=theta, anchor=w)
    assert "loss_entropy" not in ref.keys()                            # c = 0: the paper's F̃ as written
    total, per_step = _entropy_by_hand(actor, theta, batch)
    torch.testing.assert_close(out["loss_entropy"], -c * total)
    torch.testing.assert_close(out["entropy"], per_step.detach())
    # the other terms are unchanged by the bonus
    for key in ("loss_objective", "loss_proximal", "return"):
        torch.testing.assert_close(out[key], ref[key])

    leaves = list(theta.values(True, True))
    got = torch.autograd.grad(out["loss_entropy"], leaves)
    want = torch.autograd.grad(-c * total, leaves)
    for g, h in zip(got, want):
        torch.testing.assert_close(g, h)
    # per-task gradients: task i's bonus reaches only θ_i's slice
    g0 = torch.autograd.grad(_entropy_by_hand(actor, theta, batch[:1])[0], leaves, allow_unused=True)
    assert all(g is None or g[1:].abs().max() == 0 for g in g0)


def test_entropy_bonus_raises_entropy_under_ascent(paper_goals):
    """A few steps on -loss_entropy alone make the policy more uniform on the sampled states."""
    actor = make_policy(hidden=8, seed=2)
    batch = _batch(actor, paper_goals)
    theta = stack_params(TensorDict.from_module(actor).data, 3).requires_grad_(True)
    loss = PolicyGradientLoss(actor, entropy_coeff=1.0)
    before = loss(batch, params=theta)["entropy"]
    for _ in range(20):
        grads = torch.autograd.grad(loss(batch, params=theta)["loss_entropy"], list(theta.values(True, True)))
        with torch.no_grad():
            for p, g in zip(theta.values(True, True), grads):
                p.sub_(0.5 * g)
    assert (loss(batch, params=theta)["entropy"] > before).all()


def test_entropy_coeff_must_be_non_negative():
    with pytest.raises(ValueError, match="entropy_coeff .* must be >= 0"):
        PolicyGradientLoss(make_policy(hidden=4), entropy_coeff=-0.1)


def test_memrl_passes_the_coefficient_to_its_inner_loss_and_refuses_it_with_exact_gradients(paper_goals):
    from memrl_trl.adaptation import ProximalAscent
    from memrl_trl.exact import ExactOracle, TabularGrid
    from memrl_trl.meta import MEMRL

    actor = make_policy(hidden=4, seed=0)
    algo = MEMRL(actor, ProximalAscent(steps=1), estimator=Estimator(entropy_coeff=0.2))
    assert algo.loss.entropy_coeff == 0.2
    assert MEMRL(make_policy(hidden=4), ProximalAscent(steps=1)).loss.entropy_coeff == 0.0
    oracle = ExactOracle(TabularGrid(horizon=6, start=(0, 0)), actor, num_tasks=3)
    oracle.set_tasks(paper_goals)
    with pytest.raises(ValueError, match="entropy_coeff=0 with exact=true"):
        algo.adapt(oracle)
