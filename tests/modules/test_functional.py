"""TaskVmap and make_actor: any nn.Module with task-stacked parameters computes task i's policy on row i."""

import hydra.utils
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal

from memrl_trl.modules.distributions import InverseCDFCategorical, StreamNormal, StreamTanhNormal
from memrl_trl.modules.functional import TaskVmap, make_actor
from memrl_trl.modules.policy import PolicyNetwork, make_policy, stack_params

B = 3


def perturbed(module, num_tasks=B, scale=0.3):
    """Task-stacked parameters of ``module``, different per task."""
    return stack_params(TensorDict.from_module(module), num_tasks).apply(lambda p: p + scale * torch.randn_like(p))


def twin_actors(hidden=16):
    """The paper's batched MLP (obs_scale 1) and a plain nn.Sequential with the same weights, as actors."""
    batched = PolicyNetwork(num_actions=5, obs_scale=1.0, hidden=hidden, depth=2, activation="tanh")
    plain = nn.Sequential(nn.Linear(2, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                          nn.Linear(hidden, 5))
    plain.load_state_dict(batched.net.state_dict())
    return make_actor(batched), make_actor(plain)


def to_plain_keys(theta_batched):
    """The batched actor's θ under the plain actor's keys (PolicyNetwork.net -> TaskVmap.module)."""
    flat = theta_batched.flatten_keys(".")
    renamed = {k.replace(".module.net.", ".module.module."): v for k, v in flat.items()}
    return TensorDict(renamed, batch_size=theta_batched.batch_size).unflatten_keys(".")


def leaves(td):
    return dict(td.flatten_keys(".").items())


def test_make_actor_wraps_only_modules_that_are_not_task_batched():
    batched, plain = twin_actors()
    assert isinstance(batched.module[0].module, PolicyNetwork)
    assert isinstance(plain.module[0].module, TaskVmap)
    assert batched.module[1].distribution_class is InverseCDFCategorical
    assert list(plain.module[1].in_keys) == ["logits"] and plain.module[1].return_log_prob is False


def test_vmap_path_equals_batched_path_outputs_and_per_task_gradients():
    batched, plain = twin_actors()
    theta_b = perturbed(batched).requires_grad_(True)
    theta_p = to_plain_keys(theta_b.detach()).requires_grad_(True)
    obs = torch.randn(B, 4, 6, 2)
    weights = torch.randn(B, 4, 6, 5)
    with theta_b.to_module(batched, preserve_module_state=False):
        out_b = batched.module[0].module(obs)
    with theta_p.to_module(plain, preserve_module_state=False):
        out_p = plain.module[0].module(obs)
    torch.testing.assert_close(out_p, out_b, rtol=1e-5, atol=1e-6)
    (out_b * weights).sum().backward()
    (out_p * weights).sum().backward()
    grads_b, grads_p = leaves(to_plain_keys(theta_b.grad)), leaves(theta_p.grad)
    assert grads_b.keys() == grads_p.keys()
    for k in grads_b:
        torch.testing.assert_close(grads_p[k], grads_b[k], rtol=1e-5, atol=1e-6)
    # slice i of the gradient is task i's alone: zero where task i's output does not enter the loss
    theta_1 = theta_p.detach().clone().requires_grad_(True)
    with theta_1.to_module(plain, preserve_module_state=False):
        plain.module[0].module(obs)[1].sum().backward()
    for g in leaves(theta_1.grad).values():
        assert g[0].abs().max() == 0 and g[2].abs().max() == 0 and g[1].abs().max() > 0


def test_categorical_actor_log_prob_and_its_gradients_agree_between_paths():
    batched, plain = twin_actors()
    theta_b = perturbed(batched).requires_grad_(True)
    theta_p = to_plain_keys(theta_b.detach()).requires_grad_(True)
    td = TensorDict(observation=torch.randn(B, 4, 6, 2), action=torch.randint(0, 5, (B, 4, 6)), batch_size=[B, 4, 6])
    with theta_b.to_module(batched, preserve_module_state=False):
        lp_b = batched.get_dist(td).log_prob(td["action"])
    with theta_p.to_module(plain, preserve_module_state=False):
        lp_p = plain.get_dist(td).log_prob(td["action"])
    assert lp_p.shape == (B, 4, 6)
    torch.testing.assert_close(lp_p, lp_b, rtol=1e-5, atol=1e-6)
    lp_b.sum().backward()
    lp_p.sum().backward()
    grads_b, grads_p = leaves(to_plain_keys(theta_b.grad)), leaves(theta_p.grad)
    for k in grads_b:
        torch.testing.assert_close(grads_p[k], grads_b[k], rtol=1e-5, atol=1e-6)


def _maml_meta_gradient(actor, theta, td, td2, alpha=0.5, second_order=True):
    """∇_θ of the post-adaptation loss after one inner policy-gradient step θ' = θ + α ∇ Σ log π · R."""
    names = list(leaves(theta))
    flat = leaves(theta)
    with theta.to_module(actor, preserve_module_state=False):
        inner = (actor.get_dist(td).log_prob(td["action"]) * td["R"]).sum()
    grads = torch.autograd.grad(inner, [flat[k] for k in names], create_graph=second_order)
    adapted = {k: flat[k] + alpha * g for k, g in zip(names, grads)}
    adapted = TensorDict(adapted, batch_size=theta.batch_size).unflatten_keys(".")
    with adapted.to_module(actor, preserve_module_state=False):
        outer = (actor.get_dist(td2).log_prob(td2["action"]) * td2["R"]).sum()
    if not second_order:
        adapted_leaves = leaves(adapted)
        return dict(zip(names, torch.autograd.grad(outer, [adapted_leaves[k] for k in names])))
    return dict(zip(names, torch.autograd.grad(outer, [flat[k] for k in names])))


def test_second_order_meta_gradient_agrees_between_paths():
    batched, plain = twin_actors(hidden=8)
    theta_b = perturbed(batched).requires_grad_(True)
    theta_p = to_plain_keys(theta_b.detach()).requires_grad_(True)

    def batch():
        return TensorDict(observation=torch.randn(B, 3, 5, 2), action=torch.randint(0, 5, (B, 3, 5)),
                          R=torch.randn(B, 3, 5), batch_size=[B, 3, 5])

    td, td2 = batch(), batch()
    meta_b = {k.replace(".module.net.", ".module.module."): v
              for k, v in _maml_meta_gradient(batched, theta_b, td, td2).items()}
    meta_p = _maml_meta_gradient(plain, theta_p, td, td2)
    first_order = _maml_meta_gradient(plain, to_plain_keys(theta_b.detach()).requires_grad_(True), td, td2,
                                      second_order=False)
    assert meta_b.keys() == meta_p.keys()
    differs = False
    for k in meta_p:
        torch.testing.assert_close(meta_p[k], meta_b[k], rtol=1e-4, atol=1e-6)
        differs |= not torch.allclose(meta_p[k], first_order[k], rtol=1e-3, atol=1e-5)
    assert differs, "the Hessian term of the meta-gradient did not reach the stacked parameters"


def _loop(module, theta, *inputs):
    """Task i's parameters on task i's inputs, one task at a time."""
    outs = []
    for i in range(theta.batch_size[0]):
        with theta[i].to_module(module, preserve_module_state=False):
            outs.append(module(*(x[i] for x in inputs)))
    if isinstance(outs[0], tuple):
        return tuple(torch.stack(o) for o in zip(*outs))
    return torch.stack(outs)


def test_layernorm_net_with_stacked_params_equals_the_loop_over_tasks():
    net = TaskVmap(nn.Sequential(nn.Linear(3, 8), nn.LayerNorm(8), nn.Tanh(), nn.Linear(8, 2)))
    theta = perturbed(net)
    x = torch.randn(B, 4, 5, 3)
    with theta.to_module(net, preserve_module_state=False):
        out = net(x)
    assert out.shape == (B, 4, 5, 2)
    torch.testing.assert_close(out, _loop(net, theta, x), rtol=1e-5, atol=1e-6)


def test_state_independent_scale_net_as_normal_actor_with_stacked_params():
    seq = nn.Sequential(nn.Linear(2, 64), nn.Tanh(), nn.Linear(64, 2), AddStateIndependentNormalScale(2))
    actor = make_actor(seq, distribution="normal")
    assert actor.module[1].distribution_class is StreamNormal  # TorchRL's, drawing from the task streams
    assert issubclass(StreamNormal, IndependentNormal)
    theta = perturbed(actor)
    obs = torch.randn(B, 4, 6, 2)
    # without TaskVmap the stacked scale [B, 2] cannot be expanded to loc [B, 4, 6, 2]
    with theta.to_module(actor, preserve_module_state=False), pytest.raises(RuntimeError):
        seq(obs)
    net = actor.module[0].module
    with theta.to_module(actor, preserve_module_state=False):
        loc, scale = net(obs)
        td = TensorDict(observation=obs, action=torch.randn(B, 4, 6, 2), batch_size=[B, 4, 6])
        lp = actor.get_dist(td).log_prob(td["action"])
    theta_net = theta["module", "0", "module"]
    loc_loop, scale_loop = _loop(net, theta_net, obs)
    torch.testing.assert_close(loc, loc_loop, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(scale, scale_loop)
    # each task's scale is its own state-independent one, the same at every state
    torch.testing.assert_close(scale, theta_net["module", "3", "state_independent_scale"].exp()
                               .view(B, 1, 1, 2).expand_as(scale))
    expected = torch.distributions.Normal(loc_loop, scale_loop).log_prob(td["action"]).sum(-1)
    torch.testing.assert_close(lp, expected, rtol=1e-5, atol=1e-5)


def test_unstacked_params_behave_exactly_like_the_plain_module():
    seq = nn.Sequential(nn.Linear(2, 8), nn.Tanh(), nn.Linear(8, 3))
    wrapped = TaskVmap(seq)
    x = torch.randn(5, 7, 2)
    assert torch.equal(wrapped(x), seq(x))
    assert wrapped.task_dim() is None
    wrapped(x).sum().backward()
    g_wrapped = [p.grad.clone() for p in seq.parameters()]
    seq.zero_grad()
    seq(x).sum().backward()
    for a, b in zip(g_wrapped, (p.grad for p in seq.parameters())):
        assert torch.equal(a, b)
    theta = TensorDict.from_module(wrapped).data.clone().apply(lambda p: p + 1.0)
    with theta.to_module(wrapped, preserve_module_state=False):
        swapped = wrapped(x)
    with theta["module"].to_module(seq, preserve_module_state=False):
        torch.testing.assert_close(swapped, seq(x), rtol=0, atol=0)


def test_outer_vmap_over_tasks_meets_the_same_interface():
    """vmap over tasks outside the actor (each call sees one task's θ) gives TaskVmap's stacked result."""
    actor = make_actor(nn.Sequential(nn.Linear(2, 8), nn.Tanh(), nn.Linear(8, 5)))
    theta = perturbed(actor)
    td = TensorDict(observation=torch.randn(B, 4, 2), action=torch.randint(0, 5, (B, 4)), batch_size=[B, 4])

    def log_prob(p, t):
        with p.to_module(actor, preserve_module_state=False):
            return actor.get_dist(t).log_prob(t["action"])

    outer = torch.vmap(log_prob)(theta, td)
    torch.testing.assert_close(outer, log_prob(theta, td), rtol=1e-5, atol=1e-6)


def test_mixed_or_multiple_task_dims_are_refused():
    wrapped = TaskVmap(nn.Sequential(nn.Linear(2, 4), nn.Tanh(), nn.Linear(4, 1)))
    mixed = leaves(perturbed(wrapped))
    mixed["module.2.bias"] = torch.zeros(1)                            # one leaf left unstacked
    theta = TensorDict(mixed, batch_size=[]).unflatten_keys(".")
    with theta.to_module(wrapped, preserve_module_state=False):
        with pytest.raises(ValueError, match=r"stacked inconsistently: .*'2\.bias'.*expand\(B\)\.clone\(\)"):
            wrapped(torch.zeros(B, 5, 2))
    two_dims = TensorDict.from_module(wrapped).data.expand(2, B).clone()
    with two_dims.to_module(wrapped, preserve_module_state=False):
        with pytest.raises(ValueError, match=r"exactly one task dim is supported.*reshape\(-1\)"):
            wrapped(torch.zeros(2, B, 5, 2))


def test_inputs_must_start_with_the_task_dim():
    wrapped = TaskVmap(nn.Linear(2, 3))
    with perturbed(wrapped).to_module(wrapped, preserve_module_state=False):
        with pytest.raises(ValueError, match=r"stacked for B=3 tasks but input 0 has shape \(2, 5, 2\).*task dim B"):
            wrapped(torch.zeros(2, 5, 2))


def test_lazy_modules_are_refused_at_construction():
    with pytest.raises(ValueError, match=r"lazy \(uninitialised\) tensors .*nn\.Linear\(in_features"):
        TaskVmap(nn.Sequential(nn.LazyLinear(4), nn.Tanh()))


def test_distribution_errors_name_the_options_and_the_fix():
    net = nn.Linear(2, 5)
    with pytest.raises(ValueError, match=r"distribution must be one of \['categorical', 'normal', 'tanh_normal'\]"):
        make_actor(net, distribution="beta")
    with pytest.raises(ValueError, match=r"pass both action_low and action_high"):
        make_actor(nn.Sequential(nn.Linear(2, 2), AddStateIndependentNormalScale(2)), distribution="tanh_normal",
                   action_low=-1.0)
    with pytest.raises(ValueError, match=r"action_low must be < action_high"):
        make_actor(nn.Sequential(nn.Linear(2, 2), AddStateIndependentNormalScale(2)), distribution="tanh_normal",
                   action_low=[-1.0, 1.0], action_high=[1.0, 1.0])
    with pytest.raises(ValueError, match=r"needs out_keys .* Beta"):
        make_actor(net, distribution=torch.distributions.Beta)


def test_tanh_normal_actor_samples_inside_per_dim_bounds():
    seq = nn.Sequential(nn.Linear(2, 2), AddStateIndependentNormalScale(2, init_value=1.0))
    actor = make_actor(seq, distribution="tanh_normal", action_low=[-1.0, 0.0], action_high=[1.0, 0.5])
    assert actor.module[1].distribution_class is StreamTanhNormal
    assert issubclass(StreamTanhNormal, TanhNormal)
    theta = perturbed(actor)
    td = TensorDict(observation=3 * torch.randn(B, 200, 2), batch_size=[B, 200])
    with theta.to_module(actor, preserve_module_state=False):
        a = actor.get_dist(td).sample()
    assert a.shape == (B, 200, 2)
    assert bool((a[..., 0] >= -1).all() and (a[..., 0] <= 1).all() and (a[..., 1] >= 0).all()
                and (a[..., 1] <= 0.5).all())


def test_hydra_node_builds_an_actor_from_a_plain_sequential():
    cfg = {"_target_": "memrl_trl.modules.functional.make_actor", "distribution": "normal",
           "net": {"_target_": "torch.nn.Sequential", "_args_": [
               {"_target_": "torch.nn.Linear", "in_features": 2, "out_features": 8},
               {"_target_": "torch.nn.Tanh"},
               {"_target_": "torch.nn.Linear", "in_features": 8, "out_features": 2},
               {"_target_": "tensordict.nn.AddStateIndependentNormalScale", "scale_shape": 2}]}}
    actor = hydra.utils.instantiate(cfg)
    assert isinstance(actor, ProbabilisticActor) and isinstance(actor.module[0].module, TaskVmap)
    theta = perturbed(actor)
    td = TensorDict(observation=torch.randn(B, 4, 2), batch_size=[B, 4])
    with theta.to_module(actor, preserve_module_state=False):
        out = actor(td)
    assert out["loc"].shape == out["scale"].shape == out["action"].shape == (B, 4, 2)
    # the same node with the net left as a config (non-recursive instantiation) builds the same kind of actor
    actor2 = hydra.utils.instantiate(cfg, _recursive_=False)
    assert isinstance(actor2.module[0].module.module, nn.Sequential)


def test_make_policy_obs_dim_defaults_to_the_grid_and_can_be_set():
    assert make_policy(hidden=4, seed=0).module[0].module._linears[0].in_features == 2
    actor = make_policy(hidden=4, seed=0, obs_dim=3)
    assert actor.module[0].module._linears[0].in_features == 3
    td = TensorDict(observation=torch.randn(2, 5, 3), batch_size=[2, 5])
    with perturbed(actor, 2).to_module(actor, preserve_module_state=False):
        assert actor.get_dist(td).logits.shape == (2, 5, 5)
