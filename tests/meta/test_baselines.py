"""FO-MAML, Reptile and multi-task PG: each update equals its formula, exact and sampled."""

import pytest
import torch
from hydra.utils import instantiate
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import ExactOracle, TabularGrid
from memrl_trl.meta import FOMAML, MultiTask, Reptile
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import Estimator, PolicyGradientLoss
from tests.helpers import RecordingSampler, compose_cfg

GOALS = torch.tensor([[3.0, 2.0], [-2.0, -3.0]])


def _oracle():
    actor = make_policy(hidden=8, seed=0)
    oracle = ExactOracle(TabularGrid(size=5, horizon=8, gamma=0.99), actor, num_tasks=2)
    oracle.set_tasks(GOALS)
    return actor, oracle





def _sampled():
    env = GridNavigationEnv(num_tasks=2, num_trajectories=4, horizon=6, seed=0)
    actor = make_policy(hidden=8, seed=0)
    sampler = RecordingSampler(TrajectorySampler(env, actor))
    sampler.set_tasks(GOALS)
    return actor, sampler


def _exact_grad(oracle, theta):
    t = theta.clone().requires_grad_(True)
    grads = torch.autograd.grad(oracle.expected_return(t).sum(), list(t.values(True, True)))
    return TensorDict(dict(zip(t.keys(True, True), grads)), batch_size=t.batch_size)


def _estimator_grad(actor, batch, theta, gamma=0.99):
    """Per-task ∇J̃_i(θ_i) of the paper's estimator (eq. 8-9) on a recorded batch, by a plain loop.

    For task i and each trajectory j: g_ij = ∇ Σ_h log π(a_h|s_h; θ_i) R^h with R^h = Σ_{l≥h} γ^l r_l (γ^l from the
    episode start) and log π the log-softmax of the network's logits under θ_i alone (unstacked); ∇J̃_i is the
    mean of g_ij over j. Written without the project's loss, so that a bug there shows.
    """
    B, D, H = batch.batch_size
    net = actor.module[0].module                                   # observation -> logits
    grads = []
    for i in range(B):
        t = theta[i].detach().clone().requires_grad_(True)
        total = 0.0
        for j in range(D):
            with t.to_module(actor, preserve_module_state=False):
                log_pi = torch.log_softmax(net(batch["observation"][i, j]), -1)          # [H, 5]
            r = batch["next", "reward"][i, j].reshape(H).tolist()
            for h in range(H):
                R_h = sum(gamma**l * r[l] for l in range(h, H))
                total = total + log_pi[h, batch["action"][i, j, h]] * R_h
        g = torch.autograd.grad(total / D, list(t.values(True, True)))
        grads.append(TensorDict(dict(zip(t.keys(True, True), g)), batch_size=[]))
    return TensorDict.stack(grads)


def test_reptile_update_is_w_plus_epsilon_times_mean_displacement():
    actor, oracle = _oracle()
    eps, beta, K = 0.3, 0.2, 3
    algo = Reptile(actor, ProximalAscent(steps=K, beta=beta), epsilon=eps)
    w0 = algo.w.data.clone()
    theta = stack_params(w0, 2)
    for _ in range(K):                       # plain inner PG on J_i, no proximal term
        theta = theta + beta * _exact_grad(oracle, theta)
    step = algo.step(oracle)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(p.data, w0[key] + eps * (theta[key].mean(0) - w0[key]), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(step.adaptation.theta[key], theta[key], rtol=1e-5, atol=1e-6)


def test_reptile_with_sgd_meta_optimizer_is_the_same_step():
    a_actor, a_oracle = _oracle()
    b_actor, b_oracle = _oracle()
    plain = Reptile(a_actor, ProximalAscent(steps=2, beta=0.2), epsilon=0.3)
    sgd = Reptile(b_actor, ProximalAscent(steps=2, beta=0.2), epsilon=0.3, meta_optimizer=torch.optim.SGD)
    plain.step(a_oracle)
    sgd.step(b_oracle)
    for p, q in zip(plain.w.values(True, True), sgd.w.values(True, True)):
        torch.testing.assert_close(p.data, q.data)


def test_reptile_rejects_an_overshooting_epsilon():
    with pytest.raises(ValueError, match=r"epsilon.*\(0, 1\]"):
        Reptile(make_policy(hidden=8), ProximalAscent(steps=1), epsilon=1.5)


def test_multitask_update_is_the_mean_exact_gradient():
    actor, oracle = _oracle()
    alpha = 0.4
    algo = MultiTask(actor, ProximalAscent(steps=3, beta=0.2), alpha=alpha)
    w0 = algo.w.data.clone()
    grad = _exact_grad(oracle, stack_params(w0, 2)).mean(0)      # ∇ (1/B) Σ_i J_i(w)
    step = algo.step(oracle)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(p.data, w0[key] + alpha * grad[key], rtol=1e-5, atol=1e-7)
    assert step.adaptation.steps.tolist() == [0, 0]              # no inner loop in training
    for key in w0.keys(True, True):
        torch.testing.assert_close(step.adaptation.theta[key], stack_params(w0, 2)[key])


def test_multitask_sampled_update_is_the_papers_estimator_on_its_batch():
    actor, sampler = _sampled()
    algo = MultiTask(actor, ProximalAscent(steps=2, beta=0.2), alpha=0.5)
    w0 = algo.w.data.clone()
    algo.step(sampler)
    assert len(sampler.batches) == 1
    grad = _estimator_grad(actor, sampler.batches[0], stack_params(w0, 2)).mean(0)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(p.data, w0[key] + 0.5 * grad[key], rtol=1e-5, atol=1e-7)


def test_fomaml_sampled_update_is_the_estimator_at_the_adapted_params_on_a_fresh_batch():
    actor, sampler = _sampled()
    K = 2
    algo = FOMAML(actor, ProximalAscent(steps=K, beta=0.2), alpha=0.5)
    w0 = algo.w.data.clone()
    step = algo.step(sampler)
    assert len(sampler.batches) == K + 1                           # K inner batches, then the outer one
    theta_tilde = step.adaptation.theta
    grad = _estimator_grad(actor, sampler.batches[-1], theta_tilde).mean(0)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(p.data, w0[key] + 0.5 * grad[key], rtol=1e-5, atol=1e-7)
    # the outer batch was drawn from π(·; θ̃), not from π(·; w): the adapted policies act differently
    assert not torch.equal(sampler.batches[-1]["action"], sampler.batches[0]["action"])


def test_fomaml_accepts_any_inner_optimizer():
    actor, oracle = _oracle()
    algo = FOMAML(actor, ProximalAscent(steps=2, beta=0.05, optimizer=torch.optim.Adam), alpha=0.1)
    w0 = algo.w.data.clone()
    algo.step(oracle)
    assert any(not torch.equal(p.data, w0[k]) for k, p in algo.w.items(True, True))


@pytest.mark.parametrize("cls", [FOMAML, MultiTask, Reptile])
def test_state_dict_round_trip(cls):
    actor, oracle = _oracle()
    algo = cls(actor, ProximalAscent(steps=1, beta=0.2), meta_optimizer=torch.optim.Adam)
    algo.step(oracle)
    state = algo.state_dict()
    algo.step(oracle)
    after_two = algo.w.data.clone()
    algo.load_state_dict(state)
    algo.step(oracle)
    for key, p in algo.w.items(True, True):
        torch.testing.assert_close(p.data, after_two[key])


@pytest.mark.parametrize("baseline,gae_lambda", [("leave_one_out", 1.0), ("linear", 1.0), ("linear", 0.8)])
def test_multitask_sampled_update_uses_the_configured_baseline_and_gae(baseline, gae_lambda):
    actor, sampler = _sampled()
    algo = MultiTask(actor, ProximalAscent(steps=2, beta=0.2), alpha=0.5,
                     estimator=Estimator(baseline=baseline, gae_lambda=gae_lambda))
    w0 = algo.w.data.clone()
    algo.step(sampler)
    loss = PolicyGradientLoss(actor, gamma=0.99, baseline=baseline, gae_lambda=gae_lambda)
    t = stack_params(w0, 2).requires_grad_(True)
    grads = torch.autograd.grad(-loss(sampler.batches[0], params=t)["loss_objective"], list(t.values(True, True)))
    for (key, p), g in zip(algo.w.items(True, True), grads):
        torch.testing.assert_close(p.data, w0[key] + 0.5 * g.mean(0), rtol=1e-5, atol=1e-7)
    # and it differs from the paper's plain estimator on the same batch
    plain = _estimator_grad(actor, sampler.batches[0], stack_params(w0, 2)).mean(0)
    assert any(not torch.allclose(p.data, w0[k] + 0.5 * plain[k]) for k, p in algo.w.items(True, True))


@pytest.mark.parametrize("name", ["memrl", "fomaml", "multitask", "reptile", "maml"])
def test_every_algorithm_takes_the_runs_estimator_and_hands_it_to_its_loss(name):
    cfg = compose_cfg([f"algo={name}", "estimator.baseline=linear", "estimator.gae_lambda=0.9"])
    assert "gae_lambda" not in cfg.algo and "baseline" not in cfg.algo        # one estimator, not one per algorithm
    policy, inner = make_policy(hidden=4), ProximalAscent(steps=1)
    if name == "maml":                                                        # DiCE takes a baseline, not GAE
        with pytest.raises(ValueError, match="gae_lambda=1"):
            instantiate(cfg.algo)(policy=policy, inner=inner, estimator=instantiate(cfg.estimator))
        return
    algo = instantiate(cfg.algo)(policy=policy, inner=inner, estimator=instantiate(cfg.estimator))
    assert algo.loss.gae_lambda == 0.9 and algo.loss.baseline == "linear" and algo.loss.weights == "discounted"
    with pytest.raises(ValueError, match=r"estimator\.gae_lambda.*estimator\.baseline"):
        instantiate(cfg.algo)(policy=policy, inner=inner, estimator=Estimator(gae_lambda=0.9))
