import functools

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent
from tests.quadratic import random_problem


def _setup(B=2, d=3, seed=0):
    problem, w = random_problem(B, d, seed)
    return problem, TensorDict(theta=w.expand(B, d).clone(), batch_size=[B])


def test_plain_ascent_follows_the_update_formula():
    """θ^{k+1} = θ^k + β[∇J(θ^k) - λ(θ^k - w)], θ^0 = w (Algorithm 1, step 6)."""
    lam, beta, K = 2.0, 0.1, 4
    problem, w = _setup()
    result = ProximalAscent(steps=K, beta=beta).solve(w, problem.objective(w, lam))
    th = w["theta"].clone()
    for _ in range(K):
        th = th + beta * (problem.grad_J(th) - lam * (th - w["theta"]))
    torch.testing.assert_close(result.theta["theta"], th)
    assert result.steps.tolist() == [K, K]
    assert result.history.batch_size == torch.Size([K])
    torch.testing.assert_close(result.history["J"][0], problem.J(w["theta"]))


def test_nu_stop_rule_is_honoured_per_task():
    """A task stops at the first k with ‖∇F(θ^k)‖ <= ν and stays there; the others go on."""
    lam, beta, K = 1.0, 0.2, 50
    problem, w = _setup(B=2, d=3, seed=1)
    problem.c[1] = w["theta"][1] + 1e-3 * (problem.c[1] - w["theta"][1])   # task 1 starts near its optimum

    def manual(i, nu):
        th = w["theta"][i].clone()
        for k in range(K):
            g = -(th - problem.c[i]) @ problem.A - lam * (th - w["theta"][i])
            if g.norm() <= nu:
                return k, th
            th = th + beta * g
        return K, th

    nu = 0.05
    result = ProximalAscent(steps=K, beta=beta, nu=nu).solve(w, problem.objective(w, lam))
    for i in range(2):
        k, th = manual(i, nu)
        assert result.steps[i].item() == k
        torch.testing.assert_close(result.theta["theta"][i], th)
    assert result.steps[1] < result.steps[0]
    assert (result.grad_norm <= nu).any()


def test_huge_nu_stops_before_any_step():
    problem, w = _setup()
    result = ProximalAscent(steps=5, beta=0.1, nu=1e9).solve(w, problem.objective(w, 1.0))
    assert result.steps.tolist() == [0, 0]
    torch.testing.assert_close(result.theta["theta"], w["theta"])


def test_torch_optimizers_plug_in():
    lam, beta, K = 2.0, 0.1, 5
    problem, w = _setup()
    plain = ProximalAscent(steps=K, beta=beta).solve(w, problem.objective(w, lam))
    sgd = ProximalAscent(steps=K, beta=beta, optimizer=torch.optim.SGD).solve(w, problem.objective(w, lam))
    torch.testing.assert_close(sgd.theta["theta"], plain.theta["theta"])
    adam = ProximalAscent(steps=200, beta=0.05, optimizer=functools.partial(torch.optim.Adam, betas=(0.9, 0.99)))
    out = adam.solve(w, problem.objective(w, lam))
    torch.testing.assert_close(out.theta["theta"], problem.prox(w["theta"], lam), atol=1e-2, rtol=0)


def test_stopped_tasks_stay_put_under_an_optimizer():
    problem, w = _setup(B=2, d=3, seed=1)
    problem.c[1] = w["theta"][1].clone()                  # task 1's gradient is 0 at w
    result = ProximalAscent(steps=5, beta=0.1, nu=1e-6, optimizer=torch.optim.Adam).solve(w, problem.objective(w, 1.0))
    assert result.steps.tolist() == [5, 0]
    torch.testing.assert_close(result.theta["theta"][1], w["theta"][1])


@pytest.mark.parametrize("kwargs, match", [
    ({"steps": 0}, r"inner\.steps \(K\) must be an integer >= 1"),
    ({"beta": 0.0}, r"inner\.beta .* must be > 0"),
    ({"nu": -1.0}, r"inner\.nu .* must be >= 0"),
])
def test_bad_solver_settings_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ProximalAscent(**kwargs)
