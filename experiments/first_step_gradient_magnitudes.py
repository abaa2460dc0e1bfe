"""Per-parameter magnitudes of the sampled inner gradient ∇(-F̃) at a run's w and at a random init.

    python experiments/first_step_gradient_magnitudes.py RUN_DIR

The held-out goals of the run's task sampler, one sampled batch (D trajectories per goal, torch seed 0), as in
first_step_diagnostics.py. Used to choose Adam's ε in the inner-solver screens of generalisation_exploration.md:
Adam's first step is β·g/(|g| + ε) per parameter, so ε decides which coordinates get a sign step.
"""

from __future__ import annotations

import sys

import torch
from hydra.utils import instantiate
from tensordict import TensorDict

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.envs.grid_navigation import ACTIONS
from memrl_trl.evaluate import _load_w, load_run
from memrl_trl.trainer import build


def magnitudes(cfg, algo, policy, env, goals, w0) -> tuple[list[float], float]:
    """(quantiles 10/50/90/99 % of |∂(-F̃)/∂θ_j| over parameters, mean per-goal L2 norm) at θ = w0."""
    _load_w(algo, w0)
    w = algo.w.data.expand(len(goals))
    sampler = TrajectorySampler(env, policy, backend=cfg.get("sampler_backend", "collector"))
    sampler.set_tasks(goals)
    torch.manual_seed(0)
    theta = w.clone().requires_grad_(True)
    out = algo.loss(sampler.sample(theta), params=theta, anchor=w)
    loss = sum(out[k] for k in out.keys() if k.startswith("loss_"))
    g = torch.cat([x.flatten(1) for x in torch.autograd.grad(loss, list(theta.values(True, True)))], 1).abs()
    sample = g[:, torch.randperm(g.shape[1])[:20000]].flatten()
    q = torch.quantile(sample, torch.tensor([0.1, 0.5, 0.9, 0.99]))
    sampler.close()
    return q.tolist(), float(g.norm(dim=1).mean())


def main(run_dir: str) -> None:
    torch.set_num_threads(1)
    cfg, state = load_run(run_dir, ["tasks.num_eval_tasks=null"])
    parts = build(cfg)
    parts["train_sampler"].close()
    parts["eval_sampler"].close()
    algo, policy, goals = parts["algo"], parts["policy"], parts["tasks"].eval_goals()
    env = instantiate(cfg.env)(num_tasks=len(goals), goals=goals, seed=int(cfg.seed) + 2)
    fresh = instantiate(cfg.policy, num_actions=len(ACTIONS), obs_scale=float(env.size), seed=int(cfg.seed) + 1,
                        device="cpu")
    for name, w0 in (("meta w", state["algo"]["w"]), ("random", TensorDict.from_module(fresh).data)):
        q, l2 = magnitudes(cfg, algo, policy, env, goals, w0)
        print(name, "per-param |g| q10/50/90/99", [f"{v:.2e}" for v in q], f"L2 per task {l2:.3e}")


if __name__ == "__main__":
    main(sys.argv[1])
