"""A complete tbro Domain in under 100 lines: a robust multi-product newsvendor.

Order z ≥ 0 of n products before demand d is known; each unit costs c, unmet demand costs b,
leftovers cost h. The robust problem hedges against every demand in the calibrated set:

    min_z,t  cᵀz + 1ᵀt + 0.01‖z‖²   s.t.  t ≥ b ∘ (d − z),  t ≥ h ∘ (z − d)   ∀ d ∈ Ω(x)

Run:  tbro run examples/newsvendor.py:Newsvendor --preset quick     (or python examples/newsvendor.py)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cvxpy as cp
import torch
import torch.nn.functional as F
from torch import nn

import tbro

N, X_DIM = 3, 5
COST, BACKORDER, HOLDING = torch.tensor([1.0, 1.5, 0.8]), torch.tensor([4.0, 5.0, 3.0]), torch.tensor(
    [0.5, 0.5, 0.5])


@dataclass(frozen=True)
class NewsvendorConfig(tbro.SupervisedConfig):
    n_samples: int = 1200
    noise: float = 0.3


class Newsvendor(tbro.SupervisedDomain):
    """Robust multi-product newsvendor on synthetic demand (the tbro example domain)."""

    name = "newsvendor"
    Config = NewsvendorConfig
    presets = {"quick": {"epochs": 15, "e2e_epochs": 3, "sets": ("box", "ellipsoid")},
               "full": {"seeds": (0, 1, 2), "sets": ("box", "ellipsoid", "picnn")}}

    def data(self, seed: int) -> tbro.DataSplits:
        g = torch.Generator().manual_seed(seed)
        n = self.config.n_samples
        X = torch.randn(n, X_DIM, generator=g, dtype=torch.float64)
        W = torch.randn(X_DIM, N, generator=torch.Generator().manual_seed(1234), dtype=torch.float64)
        Y = 2 + F.softplus(X @ W) + self.config.noise * torch.randn(n, N, generator=g, dtype=torch.float64)
        a, b, c = int(0.5 * n), int(0.65 * n), int(0.8 * n)
        return tbro.DataSplits((X[:a], Y[:a]), (X[a:b], Y[a:b]), (X[b:c], Y[b:c]), (X[c:], Y[c:]))

    def make_predictor(self, set_kind: str) -> tbro.SetPredictor:
        backbone = nn.Sequential(nn.Linear(X_DIM, 32), nn.ReLU())
        return tbro.predictors.PREDICTORS[set_kind](backbone, 32, N).double()

    def _layer(self, set_kind: str) -> tbro.RobustLayer:
        if not hasattr(self, "_layers"):
            self._layers: dict[str, tbro.RobustLayer] = {}
        if set_kind not in self._layers:
            z, t, d = cp.Variable(N, nonneg=True), cp.Variable(N), cp.Parameter(N, name="demand")
            b, h = BACKORDER.numpy(), HOLDING.numpy()
            prob = cp.Problem(cp.Minimize(COST.numpy() @ z + cp.sum(t) + 0.01 * cp.sum_squares(z)),
                              [t >= cp.multiply(b, d - z), t >= cp.multiply(h, z - d)])
            uset = self.make_predictor(set_kind).make_set()
            self._layers[set_kind] = tbro.RobustLayer.from_robust(
                tbro.robust_counterpart(prob, d, uset), variables=[z])
        return self._layers[set_kind]

    def decide(self, set_kind, set_params, x):
        return self._layer(set_kind)(*set_params)

    def task_loss(self, y, result, x):
        z = result.solution[0]
        return (z @ COST.to(z) + (BACKORDER.to(z) * F.relu(y - z)).sum(-1)
                + (HOLDING.to(z) * F.relu(z - y)).sum(-1))


tbro.register_domain(Newsvendor)

if __name__ == "__main__":
    out = Newsvendor.from_preset("quick").run(Path("runs/newsvendor-quick"))
    print(tbro.domain.format_table(__import__("pandas").DataFrame(out["summary"])))
