"""A concave quadratic J(θ) = -½ (θ - c)ᵀ A (θ - c) per task, with a closed-form Moreau envelope."""

import torch
from tensordict import TensorDict

from memrl_trl.objectives import squared_distance


class Quadratic:
    def __init__(self, centres: torch.Tensor, A: torch.Tensor):
        self.c, self.A = centres, A                                   # c [B, d], A [d, d] symmetric PD

    def J(self, theta: torch.Tensor) -> torch.Tensor:                 # [B, d] -> [B]
        z = theta - self.c
        return -0.5 * torch.einsum("bi,ij,bj->b", z, self.A, z)

    def grad_J(self, theta: torch.Tensor) -> torch.Tensor:
        return -(theta - self.c) @ self.A

    def prox(self, w: torch.Tensor, lam: float) -> torch.Tensor:
        """θ̂ = argmax J(θ) - λ/2‖θ - w‖² = (A + λI)⁻¹ (A c + λ w)."""
        M = self.A + lam * torch.eye(len(self.A))
        return torch.linalg.solve(M, (self.c @ self.A + lam * w).T).T

    def envelope(self, w: torch.Tensor, lam: float) -> torch.Tensor:
        th = self.prox(w, lam)
        return self.J(th) - 0.5 * lam * (th - w).pow(2).sum(-1)

    def objective(self, w_td: TensorDict, lam: float):
        """The solver's objective: loss_* entries summing to -Σ_i F_i(θ_i; w)."""
        def f(theta_td):
            th = theta_td["theta"]
            return TensorDict(loss_objective=-self.J(th).sum(),
                              loss_proximal=0.5 * lam * squared_distance(theta_td, w_td).sum(),
                              J=self.J(th).detach())
        return f


def random_problem(B=2, d=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    Q = torch.randn(d, d, generator=g, dtype=torch.float64)
    A = Q @ Q.T / d + 0.5 * torch.eye(d, dtype=torch.float64)
    c = torch.randn(B, d, generator=g, dtype=torch.float64)
    w = torch.randn(d, generator=g, dtype=torch.float64)
    return Quadratic(c, A), w
