"""The storage problem as tbro sees it: a nominal problem with uncertain, bounded prices.

The predictors work in standardised price units ỹ = (y − μ) / s (μ, s per hour, from the training
split); the robust problem is in $/MWh. The domain declares the map y = μ + s ⊙ ỹ
(``DataSplits.target_map``) and the core maps every predicted set exactly before it reaches the
layer (:meth:`tbro.UncertaintySet.image_params`). PICNN sets are intersected with the physical
price bounds [lower, upper] ($/MWh) declared here, so that the robust problem stays bounded
whatever the learned sublevel set (the compactness guard); :func:`bound_hits` reports how often the
worst case sits on those bounds.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import torch

import tbro
from tbro_domains.storage.problem import BatteryParams, battery_problem

SET_KINDS = ("box", "box_add", "box_cqr", "ellipsoid", "picnn")
#: the protocol's sets (``box_add``, the additive-score box, and ``box_cqr``, the conformalised
#: quantile band, are available as extras)
DEFAULT_SETS = ("box", "ellipsoid", "picnn")


def battery_nominal(battery: BatteryParams | None = None, price_lower: float = 0.0,
                    price_upper: float = 1000.0) -> tbro.NominalProblem:
    """The battery problem as a tbro nominal problem: prices ($/MWh) uncertain, bounded by
    ``[price_lower, price_upper]`` (intersected with PICNN sets, which need bounds to be compact)."""
    if not price_lower < price_upper:
        raise ValueError(
            f"price_lower must be below price_upper, got {price_lower} >= {price_upper}"
        )
    bp = battery_problem(battery or BatteryParams())
    return tbro.NominalProblem(bp.problem, uncertain=bp.parameters[0], variables=bp.variables,
                               bounds=(float(price_lower), float(price_upper)))


def bound_hits(pset: tbro.PICNNSet, price_params: tuple[torch.Tensor, ...], z_in: torch.Tensor,
               z_out: torch.Tensor, rtol: float = 1e-4) -> np.ndarray:
    """Per member: does the worst-case price at the decision touch the price bounds of ``pset``
    (the PICNN set in price units that the layer used)?

    Solves the inner max over the bounded set directly (one LP per member); a hit means the
    compactness guard shaped the decision. Returns a bool array (all False for other sets).
    """
    B = z_in.shape[0]
    if not isinstance(pset, tbro.PICNNSet) or pset.lower is None or pset.upper is None:
        return np.zeros(B, dtype=bool)
    n = pset.n
    d = (z_in - z_out).detach().double().numpy()
    A, b = (p.detach().double().numpy() for p in price_params)
    span = pset.upper - pset.lower
    hits = np.zeros(B, dtype=bool)
    for i in range(B):
        if not np.isfinite(d[i]).all():
            continue
        u, s = cp.Variable(n), cp.Variable(A.shape[-1] - n)
        cons = [A[i, :, :n] @ u + A[i, :, n:] @ s <= b[i], u >= pset.lower, u <= pset.upper]
        prob = cp.Problem(cp.Maximize(d[i] @ u), cons)
        prob.solve(solver=cp.CLARABEL)
        if u.value is None:
            continue
        active = np.abs(d[i]) > 1e-4  # MW; ignores solver noise on idle hours
        near = (np.abs(u.value - pset.lower) <= rtol * span) | (
            np.abs(u.value - pset.upper) <= rtol * span
        )
        hits[i] = bool((near & active).any())
    return hits
