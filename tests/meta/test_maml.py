import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import GridNavigationEnv
from memrl_trl.exact import ExactOracle, TabularGrid
from memrl_trl.meta import FOMAML, MAML
from memrl_trl.meta.maml import dice_surrogate
from memrl_trl.modules import make_policy, stack_params
from memrl_trl.objectives import (
    Estimator,
    PolicyGradientLoss,
    discounted_reward_to_go,
    policy_gradient_surrogate,
    policy_gradient_weights,
)
from tests.helpers import RecordingSampler

GOALS = torch.tensor([[3.0, 2.0], [-2.0, -3.0]])
# A large inner step makes the second-order term big enough that FO-MAML visibly misses the true gradient.
K, BETA = 2, 0.5


def _exact_setup(hidden=8, horizon=10):
    actor = make_policy(hidden=hidden, seed=0)
    oracle = ExactOracle(TabularGrid(size=5, horizon=horizon, gamma=0.99), actor, num_tasks=2)
    oracle.set_tasks(GOALS)
    return actor, oracle


def _dot(a: TensorDict, b: TensorDict) -> float:
    return float(sum((a[k] * b[k]).sum() for k in a.keys(True, True)))


def _exact_ascent(oracle, w, steps, beta):
    """θ^K of plain exact gradient ascent, written independently of the library (detached)."""
    theta = stack_params(w, oracle.num_tasks)
    for _ in range(steps):
        t = theta.clone().requires_grad_(True)
        grads = torch.autograd.grad(oracle.expected_return(t).sum(), list(t.values(True, True)))
        theta = theta.clone()
        for key, g in zip(t.keys(True, True), grads):
            theta.set_(key, theta[key] + beta * g)
    return theta


def _post_adaptation_objective(oracle, w):
    return float(oracle.expected_return(_exact_ascent(oracle, w, K, BETA)).mean())


def test_maml_meta_gradient_matches_central_finite_difference_of_the_exact_objective():
    """∇_w (1/B)Σ_i J_i(θ^K_i(w)) by autograd through the exact J and K inner steps vs central differences."""
    actor, oracle = _exact_setup()
    maml = MAML(actor, ProximalAscent(steps=K, beta=BETA))
    fomaml = FOMAML(actor, ProximalAscent(steps=K, beta=BETA))
    grad, _, _ = maml.meta_gradient(oracle)
    fo_grad, _, _ = fomaml.meta_gradient(oracle)
    w = maml.w.data.clone()
    gen = torch.Generator().manual_seed(1)
    directions = [grad] + [w.apply(lambda p: torch.randn(p.shape, generator=gen)) for _ in range(3)]
    eps = 3e-3
    fo_misses = 0
    for v in directions:
        v = v / _dot(v, v) ** 0.5
        fd = (_post_adaptation_objective(oracle, w + eps * v) - _post_adaptation_objective(oracle, w - eps * v))
        fd /= 2 * eps
        assert _dot(grad, v) == pytest.approx(fd, rel=1e-2, abs=2e-5)
        fo_misses += abs(_dot(fo_grad, v) - fd) > 0.05 * abs(fd) + 2e-5
    assert fo_misses >= 2, "the second-order term should matter at this inner step size"


def test_fomaml_is_maml_without_the_second_order_term():
    """MAML: Π_k (I + β∇²J(θ^k)) ∇J(θ^K) (Hessian-vector products, built here by hand); FO-MAML: ∇J(θ^K)."""
    actor, oracle = _exact_setup()
    maml = MAML(actor, ProximalAscent(steps=K, beta=BETA))
    fomaml = FOMAML(actor, ProximalAscent(steps=K, beta=BETA))
    w = maml.w.data.clone()
    thetas = [_exact_ascent(oracle, w, k, BETA) for k in range(K + 1)]

    def grad_and_hvp(theta, v=None):
        t = theta.clone().requires_grad_(True)
        leaves = list(t.values(True, True))
        g = torch.autograd.grad(oracle.expected_return(t).sum(), leaves, create_graph=v is not None)
        if v is None:
            return TensorDict(dict(zip(t.keys(True, True), g)), batch_size=t.batch_size)
        gv = sum((gi * v[key]).sum() for key, gi in zip(t.keys(True, True), g))
        hv = torch.autograd.grad(gv, leaves)
        return TensorDict(dict(zip(t.keys(True, True), hv)), batch_size=t.batch_size)

    first_order = grad_and_hvp(thetas[K])
    v = first_order.clone()
    for k in reversed(range(K)):               # v ← (I + β H(θ^k)) v, per task (H is block-diagonal in tasks)
        v = v + BETA * grad_and_hvp(thetas[k], v)
    maml_grad, _, _ = maml.meta_gradient(oracle)
    fo_grad, _, _ = fomaml.meta_gradient(oracle)
    for key in w.keys(True, True):
        torch.testing.assert_close(maml_grad[key], v[key].mean(0), rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(fo_grad[key], first_order[key].mean(0), rtol=1e-4, atol=1e-6)
    second_order = maml_grad - fo_grad
    assert _dot(second_order, second_order) > 1e-3 * _dot(maml_grad, maml_grad)


def test_maml_training_inner_loop_is_its_evaluation_adaptation():
    actor, oracle = _exact_setup()
    maml = MAML(actor, ProximalAscent(steps=3, beta=0.2))
    theta_K, record = maml.adapt_differentiably(oracle, maml.w)
    evaluated = maml.adapt(oracle)
    for key in evaluated.theta.keys(True, True):
        torch.testing.assert_close(theta_K[key].detach(), evaluated.theta[key])
        torch.testing.assert_close(record.theta[key], evaluated.theta[key])
    assert record.steps.tolist() == [3, 3]
    torch.testing.assert_close(record.history["return"], evaluated.history["return"])


def test_maml_step_is_ascent_along_its_meta_gradient():
    actor, oracle = _exact_setup()
    maml = MAML(actor, ProximalAscent(steps=K, beta=BETA), alpha=0.3)
    w0 = maml.w.data.clone()
    grad, _, _ = maml.meta_gradient(oracle)
    step = maml.step(oracle)
    for key, p in maml.w.items(True, True):
        torch.testing.assert_close(p.data, w0[key] + 0.3 * grad[key])
        torch.testing.assert_close(step.meta_gradient[key], grad[key])


def test_maml_needs_plain_gradient_inner_steps():
    actor = make_policy(hidden=8, seed=0)
    with pytest.raises(ValueError, match="inner=sgd"):
        MAML(actor, ProximalAscent(steps=2, beta=0.1, optimizer=torch.optim.Adam))


def test_maml_takes_a_baseline_but_not_gae_advantages():
    actor = make_policy(hidden=8, seed=0)
    with pytest.raises(ValueError, match=r"not GAE advantages.*estimator\.gae_lambda=1"):
        MAML(actor, ProximalAscent(steps=2, beta=0.1), estimator=Estimator(baseline="linear", gae_lambda=0.9))
    maml = MAML(actor, ProximalAscent(steps=2, beta=0.1), estimator=Estimator(baseline="linear"))
    assert maml.loss.baseline == "linear" and maml.loss.gae_lambda == 1.0


@pytest.mark.parametrize("baseline", ["none", "linear"])
def test_maml_inner_objective_is_the_dice_surrogate_of_its_batch(baseline):
    """MAML's sampled inner value is DiCE on the batch it drew (value: the return; gradient: the estimator)."""
    env = GridNavigationEnv(num_tasks=2, num_trajectories=6, horizon=5, seed=0)
    actor = make_policy(hidden=8, seed=0)
    sampler = RecordingSampler(TrajectorySampler(env, actor))
    sampler.set_tasks(GOALS)
    maml = MAML(actor, ProximalAscent(steps=1, beta=0.1), estimator=Estimator(gamma=0.9, baseline=baseline))
    theta = stack_params(maml.w.data, 2).requires_grad_(True)
    value, diag = maml.inner_objective(sampler, theta)
    batch = sampler.batches[0]
    torch.testing.assert_close(value.detach(), diag["return"])
    leaves = list(theta.values(True, True))
    g_dice = torch.autograd.grad(value.sum(), leaves)
    g_loss = torch.autograd.grad(-PolicyGradientLoss(actor, gamma=0.9, baseline=baseline)(batch, params=theta)
                                 ["loss_objective"], leaves)
    for a, b in zip(g_dice, g_loss):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def _sampled_batch(D=6, H=5):
    env = GridNavigationEnv(num_tasks=2, num_trajectories=D, horizon=H, seed=0)
    actor = make_policy(hidden=8, seed=0)
    sampler = TrajectorySampler(env, actor)
    sampler.set_tasks(GOALS)
    return actor, sampler.sample()


@pytest.mark.parametrize("baseline", ["none", "leave_one_out", "linear"])
def test_dice_surrogate_value_is_the_return_and_its_gradient_is_the_papers_estimator(baseline):
    actor, batch = _sampled_batch()
    loss = PolicyGradientLoss(actor, gamma=0.9, baseline=baseline)
    theta = stack_params(loss.actor_network_params.data, 2).requires_grad_(True)
    reward = batch["next", "reward"].reshape(batch.batch_size)
    dice = dice_surrogate(loss.log_prob(batch, theta), reward, 0.9, baseline, observation=batch["observation"])
    torch.testing.assert_close(dice.detach(), discounted_reward_to_go(reward, 0.9)[..., 0].mean(-1))
    leaves = list(theta.values(True, True))
    g_dice = torch.autograd.grad(dice.sum(), leaves)
    g_paper = torch.autograd.grad(-loss(batch, params=theta)["loss_objective"], leaves)   # eq. 8-9
    for a, b in zip(g_dice, g_paper):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("baseline", ["none", "leave_one_out", "linear"])
def test_dice_hessian_estimates_the_exact_hessian_and_the_naive_surrogate_does_not(baseline):
    """The dependence of D on θ: E[∇²L_DiCE] = ∇²J, while ∇² of Σ log π · R misses the score-function term."""
    H, D = 8, 20000
    env = GridNavigationEnv(num_tasks=1, num_trajectories=D, horizon=H, seed=0)
    actor = make_policy(hidden=8, seed=0)
    goal = torch.tensor([[2.0, 1.0]])
    sampler = TrajectorySampler(env, actor)
    sampler.set_tasks(goal)
    oracle = ExactOracle(TabularGrid.from_env(env, gamma=0.99), actor, num_tasks=1)
    oracle.set_tasks(goal)
    loss = PolicyGradientLoss(actor, gamma=0.99, baseline=baseline)
    theta = stack_params(loss.actor_network_params.data, 1).requires_grad_(True)
    leaves = list(theta.values(True, True))
    v = [torch.randn_like(p) for p in leaves]

    def hvp(value):
        g = torch.autograd.grad(value, leaves, create_graph=True)
        return torch.autograd.grad(sum((a * b).sum() for a, b in zip(g, v)), leaves)

    def cos(a, b):
        dot = sum((x * y).sum() for x, y in zip(a, b))
        return float(dot / (sum((x * x).sum() for x in a) * sum((y * y).sum() for y in b)).sqrt())

    exact = hvp(oracle.expected_return(theta).sum())
    batch = sampler.sample(theta)
    reward = batch["next", "reward"].reshape(batch.batch_size)
    dice = hvp(dice_surrogate(loss.log_prob(batch, theta), reward, 0.99, baseline,
                              observation=batch["observation"]).sum())
    weights = policy_gradient_weights(reward, 0.99, baseline, observation=batch["observation"])
    naive = hvp(policy_gradient_surrogate(loss.log_prob(batch, theta), weights).sum())
    assert cos(dice, exact) > 0.99
    if baseline == "none":   # with a baseline the missing term is smaller, but it is still missing
        assert cos(naive, exact) < 0.9
