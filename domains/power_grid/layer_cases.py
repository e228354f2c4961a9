"""The power-grid and storage robust layers at representative inputs, for gradient checks and speed.

Each case builds the domain's real robust counterpart (the same builder calls the domains use)
with any backend and gives batched set parameters and a scalar task loss (value + a fixed linear
function of the decisions, so that both the value's and the solution's gradients are exercised).
``tests/domains/power_grid/test_layer_gradients.py`` checks them against finite differences and
``benchmarks/layer_speed.py`` times them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import tbro
from tbro_domains.power_grid.dispatch import DispatchModel
from tbro_domains.power_grid.feeder import default_feeder
from tbro_domains.storage.problem import BatteryParams, battery_problem

T = 24
_H = np.arange(T)
#: a synthetic daily price shape ($/MWh) with a morning trough and an evening peak
PRICE = 30 + 25 * np.exp(-((_H - 17) ** 2) / 8.0) - 8 * np.exp(-((_H - 4) ** 2) / 6.0)


@dataclass
class LayerCase:
    """A robust layer factory, batched inputs for it and a scalar loss of its result.

    ``path(e)`` is a smooth curve of inputs with ``path(0) == inputs``: a straight line for box and
    ellipsoid parameters, and for PICNN sets the lift ``(A, b)`` of the network at ``x + e·dx`` and
    level ``q + e·dq`` (how training moves them; arbitrary perturbations of a lift's entries also
    move its structural zeros and can hit the kinks of a degenerate polyhedron).
    """

    name: str
    build: Callable[..., tbro.RobustLayer]
    inputs: tuple[torch.Tensor, ...]
    weights: tuple[torch.Tensor, ...]
    path: Callable[[Any], tuple[torch.Tensor, ...]]

    def loss(self, result: tbro.LayerResult) -> torch.Tensor:
        """``Σ value + Σ ⟨w_k, solution_k⟩`` over the batch."""
        out = result.value.sum()
        for w, s in zip(self.weights, result.solution, strict=True):
            out = out + (w * s).sum()
        return out

    def directional(self, layer: tbro.RobustLayer) -> float:
        """The layer's derivative of :meth:`loss` along ``path`` at 0 (by its backward pass)."""
        e = torch.zeros((), dtype=torch.float64, requires_grad=True)
        out = layer(*self.path(e))
        if not bool(out.ok.all()):
            raise RuntimeError(f"{self.name}: the layer failed: {layer.last_failures}")
        (g,) = torch.autograd.grad(self.loss(out), [e])
        return float(g)

    def finite_difference(self, layer: tbro.RobustLayer, h: float) -> float:
        """Central finite difference of :meth:`loss` along ``path`` with step ``h``."""
        if not h > 0:
            raise ValueError(f"h must be positive, got {h}")
        with torch.no_grad():
            return (float(self.loss(layer(*self.path(h))))
                    - float(self.loss(layer(*self.path(-h))))) / (2 * h)


def _weights(variables: list[Any], batch: int, seed: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(batch, *v.shape, generator=g, dtype=torch.float64) for v in variables)


def picnn_path(y_dim: int, batch: int, seed: int, hidden: int = 16, n_layers: int = 2,
               center: np.ndarray | None = None, margin: float = 1.0
               ) -> Callable[[Any], tuple[torch.Tensor, torch.Tensor]]:
    """``e ↦ (A, b)``: a random PICNN's exact lift at input ``x + e·dx`` and level
    ``q = g(x, center) + margin + e·dq`` (non-empty: the centre is strictly inside at e = 0)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = tbro.PICNN(4, y_dim, hidden=hidden, n_layers=n_layers, eps=0.05).double()
    x0 = torch.randn(batch, 4, generator=g, dtype=torch.float64)
    dx = torch.randn(batch, 4, generator=g, dtype=torch.float64)
    dq = torch.randn(batch, generator=g, dtype=torch.float64)
    y0 = torch.zeros(batch, y_dim, dtype=torch.float64) if center is None else \
        torch.as_tensor(center, dtype=torch.float64).expand(batch, y_dim)
    with torch.no_grad():
        q0 = net(x0, y0) + margin
    for p in net.parameters():
        p.requires_grad_(False)

    def path(e: Any) -> tuple[torch.Tensor, torch.Tensor]:
        lift = net.lift(x0 + e * dx, q0 + e * dq)
        return lift.A, lift.b

    return path


def _line(start: tuple[torch.Tensor, ...], rng: np.random.Generator
          ) -> Callable[[Any], tuple[torch.Tensor, ...]]:
    """``e ↦ start + e·d`` for a random direction d of unit scale."""
    dirs = tuple(torch.tensor(rng.normal(size=tuple(t.shape))) for t in start)
    return lambda e: tuple(t + e * d for t, d in zip(start, dirs, strict=True))


def storage_case(set_kind: str = "picnn", batch: int = 8, seed: int = 0,
                 hidden: int = 16) -> LayerCase:
    """The PJM storage battery problem (Donti et al.) over a box / ellipsoid / PICNN price set
    (``hidden``: the PICNN's width)."""
    rng = np.random.default_rng(seed)
    bp = battery_problem(BatteryParams())
    price = torch.tensor(PRICE)
    if set_kind == "box":
        uset: tbro.UncertaintySet = tbro.BoxSet(T)
        line: tuple[torch.Tensor, ...] = (
            price + torch.tensor(rng.normal(0, 2.0, (batch, T))),
            torch.tensor(rng.uniform(2.0, 8.0, (batch, T))))
        path = _line(line, rng)
    elif set_kind == "ellipsoid":
        uset = tbro.EllipsoidSet(T)
        L = np.tril(rng.normal(0, 0.5, (batch, T, T))) + 4.0 * np.eye(T)
        path = _line((price + torch.tensor(rng.normal(0, 2.0, (batch, T))), torch.tensor(L)), rng)
    else:
        # a PICNN over standardised prices y = (u - PRICE) / 8, mapped exactly to $/MWh
        std = picnn_path(T, batch, seed, hidden=hidden)

        def path(e: Any) -> tuple[torch.Tensor, ...]:
            A, b = std(e)
            b = b + torch.einsum("bmn,n->bm", A[..., :T], price / 8.0)
            return torch.cat([A[..., :T] / 8.0, A[..., T:]], -1), b

        A0 = path(0.0)[0]
        uset = tbro.PICNNSet(T, A0.shape[1], A0.shape[2] - T, lower=0.0, upper=300.0)
    inputs = tuple(t.detach() for t in path(0.0))
    rp = tbro.robust_counterpart(bp.problem, uncertain=bp.parameters[0], uset=uset)

    def build(**kw: Any) -> tbro.RobustLayer:
        return tbro.RobustLayer(rp.problem, rp.parameters, bp.variables, **kw)

    return LayerCase(f"storage_{set_kind}", build, inputs, _weights(bp.variables, batch, seed + 1),
                     path)


def grid_case(set_kind: str = "box", batch: int = 8, seed: int = 0) -> LayerCase:
    """The 3-phase feeder's robust battery dispatch (LinDistFlow) over a box / PICNN price set."""
    mu, sigma = 40.0, 12.0
    m = DispatchModel(default_feeder(), price_mean=mu, price_scale=sigma, reg=100.0)
    nominal = m.build()
    rng = np.random.default_rng(seed)
    shape = (PRICE - PRICE.mean()) / PRICE.std()
    if set_kind == "box":
        uset: tbro.UncertaintySet = tbro.BoxSet(T)
        path = _line((torch.tensor(shape + 0.1 * rng.normal(size=(batch, T))),
                      torch.tensor(0.3 + 0.3 * rng.random((batch, T)))), rng)
    else:
        path = picnn_path(T, batch, seed, center=shape)
        A0 = path(0.0)[0]
        lower, upper = -mu / sigma, 9 * mu / sigma
        uset = tbro.PICNNSet(T, A0.shape[1], A0.shape[2] - T, lower=lower, upper=upper)
    inputs = tuple(t.detach() for t in path(0.0))
    rp = tbro.robust_counterpart(nominal.problem, uncertain=nominal.price, uset=uset)

    def build(**kw: Any) -> tbro.RobustLayer:
        return tbro.RobustLayer.from_robust(rp, variables=[nominal.x_ch, nominal.x_dis], **kw)

    return LayerCase(f"grid_{set_kind}", build, inputs,
                     _weights([nominal.x_ch, nominal.x_dis], batch, seed + 1), path)


#: a summer weekday on IEEE-13: load factor with an evening peak, clear-sky PV
LOAD = 0.75 + 0.45 * np.exp(-((_H - 18) ** 2) / 10.0)
PV_SHAPE = np.clip(np.sin(np.pi * (_H - 6) / 13.0), 0.0, None)


REG = 100.0


def ieee13_case(set_kind: str = "box", batch: int = 8, seed: int = 0) -> LayerCase:
    """Robust dispatch on IEEE-13 (price in the objective, load and PV in the voltage rows) over
    a product set: a box or a PICNN set for the price times a box for load and PV factors."""
    from tbro_domains.power_grid.network import ieee13, lindistflow
    from tbro_domains.power_grid.network_dispatch import NetworkDispatchModel

    net = ieee13()
    m = NetworkDispatchModel(net, lindistflow(net), margin_hi=0.02, margin_lo=0.006,
                             reg=REG)
    nominal = m.build()
    rng = np.random.default_rng(seed)
    net_center = np.concatenate([LOAD, 0.8 * PV_SHAPE])
    net_line = (torch.tensor(net_center + 0.02 * rng.normal(size=(batch, 2 * T))),
                torch.tensor(0.05 + 0.1 * rng.random((batch, 2 * T))))
    if set_kind == "box":
        price_set: tbro.UncertaintySet = tbro.BoxSet(T)
        path = _line((torch.tensor(PRICE + 2.0 * rng.normal(size=(batch, T))),
                      torch.tensor(3.0 + 3.0 * rng.random((batch, T))), *net_line), rng)
    else:
        std = picnn_path(T, batch, seed)
        net_path = _line(net_line, rng)

        def path(e: Any) -> tuple[torch.Tensor, ...]:  # PICNN over (price - PRICE) / 8
            A, b = std(e)
            b = b + torch.einsum("bmn,n->bm", A[..., :T], torch.tensor(PRICE) / 8.0)
            return (torch.cat([A[..., :T] / 8.0, A[..., T:]], -1), b, *net_path(e))

        A0 = path(0.0)[0]
        price_set = tbro.PICNNSet(T, A0.shape[1], A0.shape[2] - T, lower=0.0, upper=300.0)
    uset = tbro.ProductSet([price_set, tbro.BoxSet(2 * T)])
    inputs = tuple(t.detach() for t in path(0.0))
    rp = tbro.robust_counterpart(nominal.problem, uncertain=nominal.data, uset=uset)

    def build(**kw: Any) -> tbro.RobustLayer:
        return tbro.RobustLayer.from_robust(rp, variables=[nominal.x_ch, nominal.x_dis], **kw)

    return LayerCase(f"ieee13_{set_kind}", build, inputs,
                     _weights([nominal.x_ch, nominal.x_dis], batch, seed + 1), path)


CASES: dict[str, Callable[..., LayerCase]] = {
    "storage_box": lambda **k: storage_case("box", **k),
    "storage_ellipsoid": lambda **k: storage_case("ellipsoid", **k),
    "storage_picnn": lambda **k: storage_case("picnn", **k),
    "grid_box": lambda **k: grid_case("box", **k),
    "grid_picnn": lambda **k: grid_case("picnn", **k),
    "ieee13_box": lambda **k: ieee13_case("box", **k),
    "ieee13_picnn": lambda **k: ieee13_case("picnn", **k),
}
