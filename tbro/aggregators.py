"""Combining several objectives into one update direction (DESIGN 2.7).

Per-objective gradients come from ``torch.autograd.grad`` (no repeated backward passes); an
aggregator maps the (k, d) matrix of flattened gradients to one direction and writes it into
``.grad``. :class:`GVM` is NeuRO's "Goal Vector Method", which we define as the MGDA min-norm
common-descent direction (Désidéri 2012; Sener & Koltun 2018); the name has no canonical source.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence

import numpy as np
import torch


class Aggregator(abc.ABC):
    """Maps per-objective gradients G (k, d) to one update direction (d,)."""

    @abc.abstractmethod
    def combine(self, grads: torch.Tensor) -> torch.Tensor:
        """Combine the rows of ``grads`` into one direction."""

    def backward(self, losses: Sequence[torch.Tensor], params: Sequence[torch.nn.Parameter],
                 retain_graph: bool = False) -> torch.Tensor:
        """Compute each loss's gradient, combine them and write the result into ``p.grad``."""
        params = [p for p in params if p.requires_grad]
        if not losses:
            raise ValueError("losses must hold at least one objective")
        rows = []
        for i, loss in enumerate(losses):
            gs = torch.autograd.grad(loss, params, retain_graph=retain_graph or i < len(losses) - 1,
                                     allow_unused=True)
            rows.append(torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                                   for g, p in zip(gs, params, strict=True)]))
        direction = self.combine(torch.stack(rows))
        offset = 0
        for p in params:
            n = p.numel()
            p.grad = direction[offset: offset + n].view_as(p).clone()
            offset += n
        return direction


class WeightedSum(Aggregator):
    """``Σ_i w_i g_i`` — the plain scalarisation (NeuRO's default 0.8 / 0.2 split)."""

    def __init__(self, weights: Sequence[float]) -> None:
        self.weights = torch.as_tensor(list(weights), dtype=torch.float64)
        if self.weights.ndim != 1 or len(self.weights) == 0:
            raise ValueError("weights must be a non-empty sequence")

    def combine(self, grads: torch.Tensor) -> torch.Tensor:
        if grads.shape[0] != len(self.weights):
            raise ValueError(f"got {grads.shape[0]} gradients for {len(self.weights)} weights")
        return (self.weights.to(grads.dtype).unsqueeze(1) * grads).sum(0)


def min_norm_weights(grads: torch.Tensor, max_iter: int = 250, tol: float = 1e-10) -> torch.Tensor:
    """Convex weights ``a`` minimising ``‖Σ a_i g_i‖`` (closed form for k = 2, Frank–Wolfe else)."""
    k = grads.shape[0]
    G = grads.double()
    if k == 1:
        return torch.ones(1, dtype=torch.float64)
    if k == 2:
        g1, g2 = G[0], G[1]
        diff = g1 - g2
        denom = float(diff @ diff)
        a = 0.5 if denom <= 1e-30 else float(((g2 - g1) @ g2) / denom)
        a = min(max(a, 0.0), 1.0)
        return torch.tensor([a, 1.0 - a], dtype=torch.float64)
    gram = (G @ G.T).numpy()
    a = np.full(k, 1.0 / k)
    for _ in range(max_iter):  # Frank–Wolfe with exact line search (Sener & Koltun 2018)
        t = int(np.argmin(gram @ a))
        vv, vt, tt = float(a @ gram @ a), float(a @ gram[:, t]), float(gram[t, t])
        denom = vv - 2 * vt + tt
        gamma = 1.0 if denom <= 1e-30 else min(max((vv - vt) / denom, 0.0), 1.0)
        new = (1 - gamma) * a
        new[t] += gamma
        done = float(np.abs(new - a).sum()) < tol
        a = new
        if done:
            break
    # polish: projected gradient on the simplex (FW converges sublinearly near the optimum)
    step = 1.0 / max(float(np.linalg.eigvalsh(gram)[-1]), 1e-30)
    for _ in range(20 * max_iter):
        new = _project_simplex(a - step * (gram @ a))
        if float(np.abs(new - a).max()) < 1e-15:
            break
        a = new
    return torch.from_numpy(a)


def _project_simplex(v: np.ndarray) -> np.ndarray:
    """Euclidean projection onto the probability simplex (Duchi et al. 2008)."""
    u = np.sort(v)[::-1]
    css = np.cumsum(u)
    rho = np.nonzero(u * np.arange(1, len(v) + 1) > (css - 1))[0][-1]
    theta = (css[rho] - 1) / (rho + 1.0)
    return np.maximum(v - theta, 0.0)


class GVM(Aggregator):
    """Min-norm point of the convex hull of the (optionally goal-weighted) gradients.

    With weights ``w`` the gradients are scaled first, ``g̃_i = w_i g_i``, and ``d`` is the
    min-norm point of ``conv{g̃_i}``; then ``dᵀg̃_i ≥ ‖d‖² ≥ 0``, so ``d`` is a common descent
    direction of every objective (``w_i > 0``), zero exactly at Pareto-stationary points, and
    invariant to the order of the objectives (weights permuted with them). Scaling all gradients
    by ``c > 0`` scales ``d`` by ``c``; raising one weight pulls ``d`` toward that objective.
    """

    def __init__(self, weights: Sequence[float] | None = None, max_iter: int = 250) -> None:
        self.weights = None if weights is None else torch.as_tensor(list(weights), dtype=torch.float64)
        if self.weights is not None and (self.weights.ndim != 1 or len(self.weights) == 0
                                         or not bool((self.weights > 0).all())):
            raise ValueError(f"weights must be a non-empty sequence of positive numbers, got "
                             f"{list(weights)}")
        self.max_iter = max_iter
        self.last_weights: torch.Tensor | None = None

    def combine(self, grads: torch.Tensor) -> torch.Tensor:
        G = grads
        if self.weights is not None:
            if len(self.weights) != grads.shape[0]:
                raise ValueError(f"got {grads.shape[0]} gradients for {len(self.weights)} weights")
            G = self.weights.to(grads.dtype).unsqueeze(1) * grads
        a = min_norm_weights(G, self.max_iter)
        self.last_weights = a
        return (a.to(G.dtype).unsqueeze(1) * G).sum(0)


#: aggregator names accepted by ``TrainConfig.aggregator`` (the one list of them)
AGGREGATORS: dict[str, type[Aggregator]] = {"weighted": WeightedSum, "gvm": GVM}


def make_aggregator(name: str, weights: Sequence[float]) -> Aggregator:
    """``"weighted"`` → ``WeightedSum(weights)``; ``"gvm"`` → ``GVM(weights)`` (goal weights)."""
    if name not in AGGREGATORS:
        raise ValueError(f"aggregator must be one of {sorted(AGGREGATORS)}, got {name!r}")
    return AGGREGATORS[name](weights)
