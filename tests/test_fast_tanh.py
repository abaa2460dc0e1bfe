"""``fast_tanh`` (memrl_trl/modules/fast_tanh.py): tanh as 2σ(2x) − 1 to an absolute error bound, with tanh's
backward, differentiable twice, under vmap, and as the MLP policies' ``activation="fast_tanh"``."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from memrl_trl.modules import make_gaussian_policy
from memrl_trl.modules.fast_tanh import FastTanh, fast_tanh
from memrl_trl.modules.policy import PolicyNetwork

#: 2 ulp of 1.0 in float32: σ's rounding (≤ ulp(σ)/2 ≤ 2^-25 on [1/2, 1)) doubled, plus the shift's (≤ 2^-24)
BOUND = 2 * torch.finfo(torch.float32).eps


def test_fast_tanh_is_tanh_within_an_absolute_bound():
    x = torch.cat([torch.linspace(-12, 12, 2_000_001), torch.tensor([0.0, -0.0, 1e-30, -1e-30, 1e-6, 60.0, -60.0,
                                                                      float("inf"), float("-inf")])])
    exact = torch.tanh(x.double())
    err = (fast_tanh(x).double() - exact).abs()
    assert err.max().item() <= BOUND, err.max().item()
    # torch.tanh's own float32 error is far smaller: the bound is fast_tanh's, not float32's
    assert (torch.tanh(x).double() - exact).abs().max().item() < BOUND / 2
    assert torch.isnan(fast_tanh(torch.tensor([float("nan")]))).all()
    assert fast_tanh(torch.tensor([60.0, -60.0])).tolist() == [1.0, -1.0]


def test_fast_tanh_backward_is_tanhs_formula_and_twice_differentiable():
    x = torch.linspace(-4, 4, 101, requires_grad=True)
    g = torch.randn(101, generator=torch.Generator().manual_seed(0))
    y = fast_tanh(x)
    (grad,) = torch.autograd.grad(y, x, g)
    assert torch.equal(grad, torch.ops.aten.tanh_backward(g, y.detach()))   # tanh's backward at y: g·(1 − y²)
    torch.testing.assert_close(grad, g * (1 - y.detach() ** 2))
    xt = x.detach().clone().requires_grad_()
    (ref,) = torch.autograd.grad(torch.tanh(xt), xt, g)
    torch.testing.assert_close(grad, ref, rtol=0, atol=4 * BOUND * g.abs().max().item())
    x64 = torch.linspace(-3, 3, 13, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fast_tanh, (x64,))
    assert torch.autograd.gradgradcheck(fast_tanh, (x64,))                   # second-order MAML goes through it


def test_fast_tanh_under_no_grad_vmap_and_func_grad():
    x = torch.randn(5, 7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        plain = fast_tanh(x)
    assert torch.equal(plain, fast_tanh(x.clone().requires_grad_()).detach())   # the same floats with a graph
    assert torch.equal(torch.func.vmap(fast_tanh)(x), plain)
    grad = torch.func.vmap(torch.func.grad(lambda v: fast_tanh(v).sum()))(x)
    torch.testing.assert_close(grad, 1 - plain * plain)
    assert torch.equal(FastTanh()(x), plain)


@pytest.mark.parametrize("stacked", [False, True])
def test_policies_with_fast_tanh_match_tanh_within_the_bound(stacked):
    obs = torch.rand(3, 4, 2, generator=torch.Generator().manual_seed(2)) * 2 - 1
    outs = {}
    for act in ("tanh", "fast_tanh"):
        torch.manual_seed(0)
        net = PolicyNetwork(num_actions=5, obs_scale=1.0, hidden=16, depth=2, activation=act)
        if stacked:
            params = TensorDict.from_module(net).expand(3).clone()
            with params.to_module(net):
                outs[act] = net(obs)
        else:
            outs[act] = net(obs)
    assert not torch.equal(outs["tanh"], outs["fast_tanh"])                   # it is another function's floats
    torch.testing.assert_close(outs["fast_tanh"], outs["tanh"], rtol=0, atol=1e-5)
    actor = make_gaussian_policy(hidden=8, activation="fast_tanh", seed=0)
    assert any(isinstance(m, FastTanh) for m in actor.modules())


def test_an_unknown_activation_names_the_choices():
    with pytest.raises(ValueError, match="fast_tanh"):
        PolicyNetwork(activation="tanhh")
