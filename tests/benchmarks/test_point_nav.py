"""The point-navigation benchmark compares like with like: its pure-torch loop is the project's algorithm."""

import platform

import pytest
import torch

from benchmarks.loops_point import PureTorchPointMEMRL, load_point_policy_params, point_policy_params
from memrl_trl.adaptation import ProximalAscent, TrajectorySampler
from memrl_trl.envs import PointNavigationEnv
from memrl_trl.meta import MEMRL
from memrl_trl.modules.gaussian import make_gaussian_policy
from memrl_trl.objectives import Estimator
from tests.helpers import run_quick_benchmark

#: runs whole trainings, scripts or notebooks: the `slow` tier (make test; make test-fast skips it)
pytestmark = pytest.mark.slow

# small steps keep the parameters in a sane range over a few iterations; the benchmark's own values diverge
HYPER = dict(beta=0.002, lam=1.5, alpha=0.5, gamma=0.99)
B, D, H, K = 3, 4, 10, 2


def _project(tasks, hyper=HYPER):
    actor = make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, seed=0)
    algo = MEMRL(actor, ProximalAscent(steps=K, beta=hyper["beta"]), lam=hyper["lam"], alpha=hyper["alpha"],
                 meta_batch_size=B, estimator=Estimator(gamma=hyper["gamma"]))
    sampler = TrajectorySampler(PointNavigationEnv(B, D, horizon=H, seed=0), actor, backend="direct")
    sampler.set_tasks(tasks)
    return actor, algo, sampler


def _tasks():
    return PointNavigationEnv(B, 1, horizon=H).sample_tasks(B, torch.Generator().manual_seed(3))


@pytest.mark.parametrize("hyper", [HYPER, dict(beta=0.05, lam=1.0, alpha=0.5, gamma=0.99)],
                         ids=["small-steps", "benchmark-values"])
def test_pure_torch_loop_reaches_the_projects_w(hyper):
    """Same seed, same tasks, same random draws: both reach the same w and θ̃, bit for bit."""
    tasks = _tasks()
    actor, algo, sampler = _project(tasks, hyper)
    w0 = point_policy_params(actor)
    loop = PureTorchPointMEMRL(w0, tasks["goal"], D=D, H=H, K=K, **hyper)
    iterations = 3 if hyper is HYPER else 1      # the benchmark's values run away after one iteration
    torch.manual_seed(1)
    for _ in range(iterations):
        step = algo.step(sampler)
    torch.manual_seed(1)
    for _ in range(iterations):
        theta = loop.step()
    mirror = make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, seed=0)
    load_point_policy_params(mirror, loop.w)
    for p, q in zip(point_policy_params(actor), point_policy_params(mirror)):
        torch.testing.assert_close(q, p, rtol=0, atol=0)
    assert any(not torch.equal(p, q) for p, q in zip(loop.w, w0))            # w did move
    project_theta = step.adaptation.theta
    net = "module", "0", "module"
    keys = [(*net, "mean", "net", str(j), name) for j in (0, 2, 4) for name in ("weight", "bias")]
    for key, t in zip([*keys, (*net, "log_std")], theta):
        torch.testing.assert_close(t, project_theta[key], rtol=0, atol=0)
    assert not torch.allclose(theta[0][0], theta[0][1])                    # the tasks adapted apart


def test_pure_torch_rollout_follows_the_point_dynamics():
    """s_0 = 0, s' = s + clip(a, ±0.1), r = -‖s' - g‖, actions drawn around the policy's mean with its σ."""
    tasks = _tasks()
    actor = make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, init_std=0.5, seed=0)
    loop = PureTorchPointMEMRL(point_policy_params(actor), tasks["goal"], D=200, H=H, K=1, **HYPER)
    theta = [p.expand(B, *p.shape).clone() for p in loop.w]
    obs, act, rew, loc = loop.rollout(theta)
    assert loc is None                                  # kept only with reuse_rollout_mean
    assert obs.shape == (B, 200, H, 2) and act.shape == (B, 200, H, 2) and rew.shape == (B, 200, H)
    assert torch.equal(obs[:, :, 0], torch.zeros(B, 200, 2))
    nxt = obs + act.clamp(-0.1, 0.1)
    torch.testing.assert_close(obs[:, :, 1:], nxt[:, :, :-1])
    torch.testing.assert_close(rew, -(nxt - tasks["goal"][:, None, None]).norm(dim=-1))
    noise = act - loop.mean(theta, obs)
    assert abs(noise.std().item() - 0.5) < 0.01 and abs(noise.mean().item()) < 0.01


def test_pure_torch_log_prob_is_the_normal_density():
    tasks = _tasks()
    actor = make_gaussian_policy(obs_dim=2, action_dim=2, hidden=8, init_std=0.7, seed=0)
    loop = PureTorchPointMEMRL(point_policy_params(actor), tasks["goal"], D=2, H=3, K=1, **HYPER)
    theta = [p.expand(B, *p.shape).clone() for p in loop.w]
    obs, act = torch.randn(B, 2, 3, 2), torch.randn(B, 2, 3, 2)
    expected = torch.distributions.Normal(loop.mean(theta, obs), 0.7).log_prob(act).sum(-1)
    torch.testing.assert_close(loop.log_prob(theta, obs, act), expected)


@pytest.mark.parametrize("variant", [{"reuse_rollout_mean": True}, {"activation": "sigmoid"}],
                         ids=["reuse-rollout-mean", "tanh-as-sigmoid"])
def test_pure_torch_variants_adapt_as_the_plain_loop(variant):
    """The benchmark's variants do the same algorithm: from the same draws their θ̃ and w match the plain loop's
    up to rounding (the rollout's per-step GEMMs against one batched GEMM; 2σ(2x) - 1 against tanh x)."""
    tasks = _tasks()
    w0 = point_policy_params(make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, seed=0))
    plain, other = (PureTorchPointMEMRL(w0, tasks["goal"], D=D, H=H, K=K, **HYPER, **v) for v in ({}, variant))
    torch.manual_seed(1)
    theta = plain.step()
    torch.manual_seed(1)
    theta_other = other.step()
    for a, b, w in zip(theta, theta_other, w0):
        assert not torch.equal(a[0], w)                                     # θ moved from w
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    for a, b in zip(plain.w, other.w):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    theta = [p.expand(B, *p.shape).clone().requires_grad_(True) for p in w0]
    loc = other.rollout(theta)[3]
    assert (loc is not None and loc.grad_fn is not None) == bool(variant.get("reuse_rollout_mean"))


def test_pure_torch_sigmoid_activation_is_tanh_up_to_rounding():
    tasks = _tasks()
    w0 = point_policy_params(make_gaussian_policy(obs_dim=2, action_dim=2, hidden=16, seed=0))
    tanh, sig = (PureTorchPointMEMRL(w0, tasks["goal"], D=D, H=H, K=1, activation=a, **HYPER)
                 for a in ("tanh", "sigmoid"))
    x = torch.linspace(-12, 12, 10001)
    err = (torch.sigmoid(2 * x).mul(2).sub(1) - torch.tanh(x)).abs().max()
    assert err <= 2 * torch.finfo(torch.float32).eps                          # within 2 ulps of 1, absolute
    theta = [p.expand(B, *p.shape).clone() for p in w0]
    obs = torch.randn(B, D, H, 2) * 3
    torch.testing.assert_close(sig.mean(theta, obs), tanh.mean(theta, obs), rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="activation must be 'tanh' or 'sigmoid'"):
        PureTorchPointMEMRL(w0, tasks["goal"], D=D, H=H, K=1, activation="relu", **HYPER)


def test_quick_point_nav_benchmark_writes_json_png_and_markdown(tmp_path):
    stdout, report = run_quick_benchmark("point_nav", tmp_path)
    assert "| work | implementation |" in stdout and "pytorch-maml-rl" in stdout
    assert {"machine", "setting", "command", "commit", "results", "sampling", "ratios", "targets", "floor",
            "quoted"} <= set(report) and report["quick"]
    assert set(report["results"]) == {"torchrl/direct", "torchrl/collector", "pure-torch",
                                      "torchrl/direct+linear-baseline+normalized", "torchrl/direct+fast-tanh",
                                      "pure-torch/reuse-rollout-mean", "pure-torch/tanh-as-sigmoid"}
    assert set(report["sampling"]) == {"torchrl/direct", "pure-torch"}
    s = report["setting"]
    assert s["H"] == 100 and s["K"] == 2 and s["transitions_per_iteration"] == s["K"] * s["B"] * s["D"] * s["H"]
    for r in (*report["results"].values(), *report["sampling"].values()):
        assert r["ms"] > 0 and r["transitions_per_s"] > 0 and r["repeats"] >= 1 and r["finite"]
    direct = report["results"]["torchrl/direct"]
    assert direct["transitions_per_s"] == pytest.approx(s["transitions_per_iteration"] / (direct["ms"] / 1e3))
    assert report["ratios"]["pure-torch"] == 1.0
    assert [t["target"] for t in report["targets"]] == ["transitions/s", "time / pure-torch"]
    assert all(isinstance(t["met"], bool) for t in report["targets"])
    assert report["quoted"]["transitions_per_s"] == 13_000 and "not by this script" in report["quoted"]["source"]
    # the default --malloc keep takes effect where the C library is glibc
    assert report["keep_freed_memory"] is (platform.libc_ver()[0] == "glibc")
    for loop in (report["whole_loop"], report["whole_loop_fast_tanh"]):   # train() at the quick [B, D], 3 iterations
        assert loop["transitions"] == loop["iterations"] * s["K"] * s["B"] * s["D"] * s["H"]
        for run in loop["runs"]:
            assert 0 < run["loop_s"] < run["wall_s"] and run["evaluation_s"] > 0 and run["finish_s"] > 0
            assert run["loop_s"] == pytest.approx(run["wall_s"] - run["evaluation_s"] - run["finish_s"])
        assert loop["transitions_per_s"] == pytest.approx(loop["transitions"] / loop["runs"][0]["loop_s"])
    assert "whole train() loop" in stdout
    assert (tmp_path / "point_nav.png").read_bytes()[:4] == b"\x89PNG"
    md = (tmp_path / "point_nav.md").read_text()
    assert "python benchmarks/point_nav.py --quick" in md and "Targets" in md
