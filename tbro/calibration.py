"""Split conformal calibration (DESIGN 2.3) and the score functions of box and ellipsoid sets."""

from __future__ import annotations

import math
import warnings

import torch

from tbro._validation import check_alpha, check_finite


def conformal_rank(n: int, alpha: float) -> int:
    """The 1-based rank ``k = ⌈(n + 1)(1 − α)⌉`` of the calibrated score (k > n means q = +∞)."""
    alpha = check_alpha(alpha)
    if n < 1:
        raise ValueError(f"the calibration set must hold at least one score, got n={n}")
    # round before ceil so that e.g. (99+1)*(1-0.1) = 90.00000000000001 gives 90, not 91
    return int(math.ceil(round((n + 1) * (1.0 - alpha), 9)))


def conformal_quantile(scores: torch.Tensor, alpha: float, warn: bool = True) -> torch.Tensor:
    """Differentiable split-conformal threshold: the k-th smallest score.

    The result is an order statistic, so its gradient is that of the selected score (an exact
    subgradient; Yeh et al. 2024). Returns ``+inf`` (with a warning) when ``k > n``.
    """
    if scores.ndim != 1:
        raise ValueError(f"scores must be one-dimensional, got shape {tuple(scores.shape)}")
    check_finite(scores, "scores")
    k = conformal_rank(scores.shape[0], alpha)
    if k > scores.shape[0]:
        if warn:
            warnings.warn(f"calibration set of size {scores.shape[0]} is too small for "
                          f"alpha={alpha}: need at least {math.ceil(1 / alpha) - 1} scores; "
                          "the set is the whole space (q = +inf)", RuntimeWarning, stacklevel=2)
        return torch.full((), float("inf"), dtype=scores.dtype)
    return torch.sort(scores).values[k - 1]


def coverage_bounds(n: int, alpha: float) -> tuple[float, float]:
    """Split-conformal guarantee ``1 − α ≤ P(covered) ≤ 1 − α + 1/(n + 1)`` (no ties)."""
    alpha = check_alpha(alpha)
    if n < 1:
        raise ValueError(f"the calibration set must hold at least one score, got n={n}")
    return 1.0 - alpha, min(1.0, 1.0 - alpha + 1.0 / (n + 1))


class ConformalCalibrator:
    """Split conformal calibration of any score function.

    ``alpha`` is the miscoverage level (MAPIE users: ``confidence_level = 1 − alpha``; either may
    be given). ``calibrate(scores)`` stores and returns ``q``; ``coverage(scores)`` is the
    fraction of scores ``≤ q``; ``bounds`` is the guaranteed coverage interval.
    """

    def __init__(self, alpha: float | None = None, confidence_level: float | None = None) -> None:
        if (alpha is None) == (confidence_level is None):
            raise ValueError("give exactly one of alpha (miscoverage) or confidence_level "
                             "(= 1 - alpha)")
        if alpha is None:
            check_alpha(confidence_level, "confidence_level")
            alpha = 1.0 - float(confidence_level)
        self.alpha = check_alpha(alpha)
        self.q: float | None = None
        self.n: int | None = None

    def calibrate(self, scores: torch.Tensor) -> float:
        """Compute ``q̂`` from calibration scores (a 1-D tensor of finite values)."""
        scores = torch.as_tensor(scores).detach().reshape(-1)
        if scores.numel() == 0:
            raise ValueError("scores is empty: the calibration set must not be empty")
        self.q = float(conformal_quantile(scores, self.alpha))
        self.n = int(scores.numel())
        return self.q

    @property
    def bounds(self) -> tuple[float, float]:
        """The guaranteed coverage interval for the calibration set's size (see :func:`coverage_bounds`)."""
        if self.n is None:
            raise RuntimeError("call calibrate() before asking for bounds")
        return coverage_bounds(self.n, self.alpha)

    def coverage(self, scores: torch.Tensor) -> float:
        """Empirical coverage of held-out scores: the fraction with ``s ≤ q``."""
        if self.q is None:
            raise RuntimeError("call calibrate() before coverage()")
        scores = torch.as_tensor(scores).detach().reshape(-1)
        check_finite(scores, "scores")
        return float((scores <= self.q).double().mean())

    def __repr__(self) -> str:
        return f"ConformalCalibrator(alpha={self.alpha}, q={self.q})"


def box_score(y: torch.Tensor, center: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Normalised residual ``max_t |y_t − c_t| / r_t``: y is in the box (c, q·r) iff score ≤ q."""
    if bool((radius <= 0).any()):
        raise ValueError("radius must be strictly positive for the box score")
    return ((y - center).abs() / radius).amax(-1)


def ellipsoid_score(y: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """Mahalanobis distance ``‖L⁻¹(y − μ)‖₂``: y ∈ {μ + qLw : ‖w‖ ≤ 1} iff score ≤ q."""
    r = torch.linalg.solve_triangular(chol, (y - mean).unsqueeze(-1), upper=False)
    return r.squeeze(-1).norm(dim=-1)
