"""A complete tbro Domain in under 60 lines: a robust multi-product newsvendor. Order z ≥ 0 before
demand d is known (unit cost c, backorder b, holding h). The domain declares the nominal problem;
tbro makes it robust over each predicted set Ω(x): min_z,t cᵀz + 1ᵀt + 0.01‖z‖² s.t. t ≥ b ∘ (d − z),
t ≥ h ∘ (z − d) ∀ d ∈ Ω(x). Run: tbro run examples/newsvendor.py:Newsvendor --preset quick
"""

from dataclasses import dataclass

import cvxpy as cp
import torch
import torch.nn.functional as F
from torch import nn

import tbro

N, X_DIM = 3, 5
COST, BACK, HOLD = torch.tensor([1.0, 1.5, 0.8]), torch.tensor([4.0, 5.0, 3.0]), torch.full((N,), 0.5)


@dataclass(frozen=True)
class NewsvendorConfig(tbro.SupervisedConfig):
    n_samples: int = 1200  #: samples drawn, split 50/15/15/20 % into train / cal / val / test
    noise: float = 0.3  #: standard deviation of the demand noise


class Newsvendor(tbro.SupervisedDomain):
    """Robust multi-product newsvendor on synthetic demand (the tbro example domain)."""

    name, Config = "newsvendor", NewsvendorConfig
    presets = {"quick": {"epochs": 15, "e2e_epochs": 3, "sets": ("box", "ellipsoid")},
               "full": {"seeds": (0, 1, 2), "sets": ("box", "ellipsoid", "picnn")}}

    def data(self, seed):
        g, n = torch.Generator().manual_seed(seed), self.config.n_samples
        X = torch.randn(n, X_DIM, generator=g, dtype=torch.float64)
        W = torch.randn(X_DIM, N, generator=torch.Generator().manual_seed(1234), dtype=torch.float64)
        Y = 2 + F.softplus(X @ W) + self.config.noise * torch.randn(n, N, generator=g, dtype=torch.float64)
        a, b, c = int(0.5 * n), int(0.65 * n), int(0.8 * n)
        return tbro.DataSplits((X[:a], Y[:a]), (X[a:b], Y[a:b]), (X[b:c], Y[b:c]), (X[c:], Y[c:]))

    def make_predictor(self, set_kind, splits=None):
        backbone = nn.Sequential(nn.Linear(X_DIM, 32), nn.ReLU())
        return tbro.predictors.PREDICTORS[set_kind](backbone, 32, N).double()

    def nominal(self, splits=None):
        z, t, d = cp.Variable(N, nonneg=True), cp.Variable(N), cp.Parameter(N, name="demand")
        prob = cp.Problem(cp.Minimize(COST.numpy() @ z + cp.sum(t) + 0.01 * cp.sum_squares(z)),
                          [t >= cp.multiply(BACK.numpy(), d - z), t >= cp.multiply(HOLD.numpy(), z - d)])
        return tbro.NominalProblem(prob, uncertain=d, variables=[z])

    def task_loss(self, y, result, x=None, splits=None):
        z = result.solution[0]
        return z @ COST.to(z) + (BACK.to(z) * F.relu(y - z)).sum(-1) + (HOLD.to(z) * F.relu(z - y)).sum(-1)


tbro.register_domain(Newsvendor)

if __name__ == "__main__":
    print(Newsvendor.from_preset("quick").run("runs/newsvendor-quick")["summary"])
