"""Why one inner step from a random init beats one step from MEMRL's w on held-out goals (issue 5, item 3).

    python experiments/first_step_diagnostics.py outputs/experiments/generalisation/memrl_seed_0

For the run's w and for two random initialisations of the same policy (the ones the adaptation curves use,
seeds seed+1 and seed+2) it prints, exactly (DP on the grid):

* the policy's entropy, mean over cells and under its own discounted state occupancy from the start;
* the share of (cell, unit) pairs of each hidden tanh layer with |h| > 0.9 (saturated units);
* the normalized return after one *sign* step θ¹ = θ⁰ + β·sign(g) on every held-out goal: Adam's first step
  is exactly this (m̂/√v̂ = g/|g|), with g the exact ∇J_i ("exact-sign") or one sampled estimate with the run's
  D, baseline and entropy bonus ("sampled-sign");
* the cosine between that sampled estimate and the exact gradient, and the share of coordinates whose signs agree;
* the size of that sampled gradient: quantiles 10/50/90/99 % of |g_j| over parameters and goals, and its L2 norm
  per goal (Adam's first step is β·g/(|g| + ε) per coordinate, so these decide which coordinates ε turns from a
  sign step into a proportional one; the inner-solver screens of generalisation_exploration.md chose ε with them).

Writes nothing; a second argument writes the per-goal numbers as JSON.
"""

from __future__ import annotations

import json
import sys

import torch

from memrl_trl.adaptation.sampling import TrajectorySampler
from memrl_trl.build import env_factory
from memrl_trl.evaluate import load_run, load_w, random_init
from memrl_trl.exact.tabular import TabularGrid
from memrl_trl.trainer import build


def main(argv: list[str]) -> dict:
    torch.set_num_threads(1)
    cfg, state = load_run(argv[0], ["tasks.num_eval_tasks=null"])
    parts = build(cfg)
    parts.close()
    algo, policy, goals = parts.algo, parts.policy, parts.tasks.eval_tasks()["goal"]
    env = env_factory(cfg.env)(num_tasks=len(goals), goals=goals, seed=int(cfg.seed) + 2)
    tab = TabularGrid.from_env(env, gamma=cfg.gamma)
    j_star = tab.optimal_return(goals)
    beta = float(cfg.inner.beta)
    N = len(goals)

    def sign_step(w, grads, sign=1.0):
        theta = w.expand(N).clone()
        for p, g in zip(theta.values(True, True), grads):
            p.add_(sign * beta * torch.sign(g))
        return tab.expected_return(tab.policy_probs(policy, theta), goals) / j_star

    def stats(name: str, w0) -> dict:
        load_w(algo, w0)
        w = algo.w.data
        probs = tab.policy_probs(policy, w)
        ent = -(probs * probs.clamp_min(1e-30).log()).sum(-1)
        occ = tab.occupancy(probs)
        occ = occ / occ.sum()
        lin = [m for m in policy.modules() if isinstance(m, torch.nn.Linear)]
        sat, h = [], tab.states / float(env.size)
        with w.to_module(policy), torch.no_grad():
            for layer in lin[:-1]:
                h = torch.tanh(layer(h))
                sat.append(float((h.abs() > 0.9).float().mean()))
        theta = w.expand(N).clone().requires_grad_(True)
        exact = torch.autograd.grad(tab.expected_return(tab.policy_probs(policy, theta), goals).sum(),
                                    list(theta.values(True, True)))
        sampler = TrajectorySampler(env, policy, backend=cfg.get("sampler_backend", "collector"))
        sampler.set_tasks(goals)
        torch.manual_seed(0)
        theta = w.expand(N).clone().requires_grad_(True)
        out = algo.loss(sampler.sample(theta), params=theta, anchor=w.expand(N))
        sampled = torch.autograd.grad(sum(out[k] for k in out.keys() if k.startswith("loss_")),
                                      list(theta.values(True, True)))       # gradients of -F̃
        sampler.close()
        with torch.no_grad():
            j0 = tab.expected_return(probs.expand(N, -1, -1), goals) / j_star
            j_exact, j_sampled = sign_step(w, exact), sign_step(w, sampled, -1.0)
            fe = torch.cat([g.flatten(1) for g in exact], 1)
            fs = -torch.cat([g.flatten(1) for g in sampled], 1)
            cos = torch.nn.functional.cosine_similarity(fe, fs, dim=1)
            agree = (torch.sign(fe) == torch.sign(fs)).float().mean(1)
            size_q = torch.quantile(fs.abs().flatten(), torch.tensor([0.1, 0.5, 0.9, 0.99])).tolist()
        row = {"k0": float(j0.mean()), "exact_sign_k1": float(j_exact.mean()),
               "sampled_sign_k1": float(j_sampled.mean()), "entropy_mean_over_cells": float(ent.mean()),
               "entropy_under_occupancy": float((ent * occ).sum()), "saturated_share_per_layer": sat,
               "cos_sampled_exact": float(cos.mean()), "sign_agreement": float(agree.mean()),
               "sampled_abs_grad_q10_50_90_99": size_q, "sampled_grad_l2_per_goal": float(fs.norm(dim=1).mean()),
               "per_goal_exact_sign_k1": j_exact.tolist(), "per_goal_sampled_sign_k1": j_sampled.tolist()}
        print(f"{name:16s} k=0 {row['k0']:.3f} | exact-sign k=1 {row['exact_sign_k1']:.3f} | sampled-sign k=1 "
              f"{row['sampled_sign_k1']:.3f} | entropy {row['entropy_mean_over_cells']:.3f} over cells, "
              f"{row['entropy_under_occupancy']:.3f} under occupancy (max {torch.log(torch.tensor(5.0)):.3f}) | "
              f"|h|>0.9 per layer {[round(x, 2) for x in sat]} | cos(sampled, exact) {row['cos_sampled_exact']:.3f},"
              f" sign agreement {row['sign_agreement']:.3f} | sampled |g| q10/50/90/99 "
              f"{[f'{v:.1e}' for v in size_q]}, L2 per goal {row['sampled_grad_l2_per_goal']:.2f}")
        return row

    res = {"goals": goals.int().tolist(), "meta-learned w": stats("meta-learned w", state["algo"]["w"])}
    for r in range(2):
        res[f"random init {r}"] = stats(f"random init {r}", random_init(cfg, env, int(cfg.seed) + 1 + r))
    if len(argv) > 1:
        with open(argv[1], "w") as f:
            json.dump(res, f, indent=2)
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
