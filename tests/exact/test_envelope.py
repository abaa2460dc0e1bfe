"""Exact Moreau envelopes and curvature (Section II, eq. 5) and the ascent step behind Theorem 1."""

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.adaptation import ProximalAscent
from memrl_trl.exact import ExactOracle, TabularGrid, max_curvature, moreau_envelope
from memrl_trl.meta import MEMRL
from memrl_trl.modules import make_tabular_policy

GOALS = torch.tensor([[4.0, 4.0], [-4.0, 3.0], [2.0, -4.0]])
LAM, L_HAT = 1.0, 0.5


def _setup(init_std=0.5, horizon=10):
    actor = make_tabular_policy(obs_scale=5, init_std=init_std, seed=0)
    grid = TabularGrid(size=5, horizon=horizon, gamma=0.99, start="uniform")
    oracle = ExactOracle(grid, actor, num_tasks=3)
    oracle.set_tasks(GOALS)
    return actor, grid, oracle


def _sq(td):
    return float(sum(v.pow(2).sum() for v in td.values(True, True)))


def test_envelope_gradient_matches_finite_differences_of_the_envelope():
    actor, _, oracle = _setup()
    w = TensorDict.from_module(actor).data.clone()
    env = moreau_envelope(oracle, w, LAM, L_HAT, tol=1e-6)
    assert bool((env.residual <= 1e-6).all())
    g = env.grad.mean(0)
    d = g.apply(lambda x: x + 0.5 * x.abs().mean() * torch.randn_like(x))      # along ∇V, plus noise
    d = d.apply(lambda x: x / _sq(d) ** 0.5)
    eps = 0.05
    V = [float(moreau_envelope(oracle, w + s * eps * d, LAM, L_HAT, tol=1e-6).value.mean()) for s in (1, -1)]
    fd = (V[0] - V[1]) / (2 * eps)
    exact = float(sum((a * b).sum() for a, b in zip(g.values(True, True), d.values(True, True))))
    assert fd == pytest.approx(exact, rel=2e-2)
    assert abs(exact) > 1e-3                                                     # the check is not vacuous
    # V_i(w) >= J_i(w) (θ = w is feasible) and θ̂_i improves J_i
    assert bool((env.value >= oracle.expected_return(w.expand(3)) - 1e-6).all())


def test_max_curvature_is_the_largest_eigenvalue_of_the_exact_hessian():
    actor, grid, oracle = _setup(init_std=1.0, horizon=6)
    w = TensorDict.from_module(actor).data.clone()
    got = max_curvature(oracle, w)
    table = w["module", "0", "module", "logits"]
    for i in range(3):   # an independent path: the Hessian of J_i as a function of the raw table
        def J_i(x, goal=GOALS[i]):
            return grid.expected_return(torch.softmax(x.view_as(table), -1), goal)

        H = torch.autograd.functional.hessian(J_i, table.reshape(-1), vectorize=True)
        ev = torch.linalg.eigvalsh(H)
        assert got[i].item() == pytest.approx(ev[-1].item(), rel=1e-4, abs=1e-7)


def test_errors_say_how_to_fix_the_input():
    actor, _, oracle = _setup()
    w = TensorDict.from_module(actor).data
    with pytest.raises(ValueError, match="λ > L"):
        moreau_envelope(oracle, w, lam=0.5, smoothness=0.5)
    with pytest.raises(RuntimeError, match="did not reach"):
        moreau_envelope(oracle, w, LAM, L_HAT, tol=1e-9, max_steps=2)
    with pytest.raises(ValueError, match="full Hessian"):
        max_curvature(oracle, w, max_params=100)


def test_exact_memrl_step_obeys_the_ascent_lemma_behind_theorem_1():
    """With θ̃ = θ̂ and all tasks, step 8 is gradient ascent on V with step α: V(w⁺) ≥ V(w) + α/2 ‖∇V(w)‖² when
    α ≤ 1/L_V (L_V ≤ λ/(1 - L̂/λ) = 2 here); summed, (1/T)Σ‖∇V(w^t)‖² ≤ 2(V(w^T) - V(w⁰))/(αT) (Theorem 1)."""
    actor, _, oracle = _setup()
    alpha = 0.4
    algo = MEMRL(actor, ProximalAscent(steps=1000, beta=1 / (LAM + L_HAT), nu=1e-6), lam=LAM, alpha=alpha,
                 meta_batch_size=3)
    V, G = [], []
    for _ in range(6):
        env = moreau_envelope(oracle, algo.w, LAM, L_HAT, tol=1e-6)
        V.append(float(env.value.mean()))
        G.append(_sq(env.grad.mean(0)))
        algo.step(oracle)
    V.append(float(moreau_envelope(oracle, algo.w, LAM, L_HAT, tol=1e-6).value.mean()))
    for t in range(6):
        assert V[t + 1] - V[t] >= 0.5 * alpha * G[t] - 1e-6, (t, V, G)
    assert sum(G) / 6 <= 2 * (V[-1] - V[0]) / (alpha * 6) + 1e-6
    assert V[-1] > V[0] + 1e-3
