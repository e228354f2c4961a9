"""Set predictors: a backbone network plus a head that parametrises one family of sets.

Each predictor gives a conformal score ``score(x, y)``, a prediction loss for ETO training, a
point forecast, and ``set_params(x, q)`` — the tensors of its :class:`UncertaintySet`'s cvxpy
parameters for the calibrated set ``{y : score(x, y) ≤ q}``.
"""

from __future__ import annotations

import abc
import copy
import warnings
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tbro.calibration import box_score, ellipsoid_score
from tbro.nn.picnn import PICNN
from tbro.sets import BoxSet, EllipsoidSet, PICNNSet, ProductSet, UncertaintySet


class SetPredictor(nn.Module, abc.ABC):
    """Backbone ``x → features`` followed by a set head for ``n``-dimensional targets."""

    kind: str = ""

    def __init__(self, backbone: nn.Module, feat_dim: int, n: int) -> None:
        super().__init__()
        if feat_dim < 1 or n < 1:
            raise ValueError(f"feat_dim and n must be positive, got {feat_dim}, {n}")
        self.backbone, self.feat_dim, self.n = backbone, int(feat_dim), int(n)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The backbone's features of ``x`` (B, feat_dim); non-finite inputs are an error."""
        if not bool(torch.isfinite(x).all()):
            raise ValueError("x contains NaN or inf values")
        f = self.backbone(x)
        if f.shape[-1] != self.feat_dim:
            raise ValueError(f"backbone output has {f.shape[-1]} features, expected "
                             f"feat_dim={self.feat_dim}")
        return f

    @abc.abstractmethod
    def score(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Conformal score (B,)."""

    @abc.abstractmethod
    def pred_loss(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Scalar prediction loss used by ETO (and as ``L_pred`` in E2E)."""

    @abc.abstractmethod
    def point(self, x: torch.Tensor) -> torch.Tensor:
        """Point forecast (B, n) — used for prediction MSE."""

    @abc.abstractmethod
    def set_params(self, x: torch.Tensor, q: torch.Tensor | float) -> tuple[torch.Tensor, ...]:
        """Tensors for ``make_set().parameters`` describing ``{y : score(x, y) ≤ q}``; ``q`` is
        one threshold or one per member (shape (B,))."""

    @abc.abstractmethod
    def make_set(self) -> UncertaintySet:
        """A fresh uncertainty set of this predictor's family."""

    def at_level(self, alpha: float) -> SetPredictor:
        """The predictor to calibrate at miscoverage ``alpha``: ``self`` for every family whose
        score does not depend on α; a view sharing the parameters for families that learn one
        set per level (:class:`QuantileBandPredictor`). The trainers and the evaluation call it
        before scoring."""
        return self


def _per_member(q: torch.Tensor | float, like: torch.Tensor) -> torch.Tensor | float:
    """A threshold per member (shape (B,)) as a column that broadcasts over ``like`` (B, n)."""
    if isinstance(q, torch.Tensor) and q.ndim == 1:
        return q.to(like.dtype).unsqueeze(-1)
    return q


class BoxPredictor(SetPredictor):
    """Centre + non-negative radius; score = normalised residual; set = box (c, q·r).

    ``lower`` / ``upper``: known bounds of the data (per coordinate, predictor units; e.g. PV
    output is 0 at night). The set is then ``{y : score ≤ q} ∩ [lower, upper]`` — the box clipped
    to the bounds, exactly; since the data always lie within their bounds, coverage is unchanged.
    """

    kind = "box"

    def __init__(self, backbone: nn.Module, feat_dim: int, n: int, min_radius: float = 1e-3,
                 lower: np.ndarray | float | None = None,
                 upper: np.ndarray | float | None = None) -> None:
        super().__init__(backbone, feat_dim, n)
        self.center = nn.Linear(feat_dim, n)
        self.radius = nn.Linear(feat_dim, n)
        self.min_radius = float(min_radius)
        lo = -np.inf if lower is None else lower
        hi = np.inf if upper is None else upper
        lo, hi = (np.broadcast_to(np.asarray(a, float), (n,)).copy() for a in (lo, hi))
        if (lo > hi).any():
            raise ValueError("BoxPredictor: lower must not exceed upper")
        self.register_buffer("lower", torch.as_tensor(lo), persistent=False)
        self.register_buffer("upper", torch.as_tensor(hi), persistent=False)

    def _clip(self, c: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The box (c, r) intersected with [lower, upper], as (centre, radius)."""
        if not (torch.isfinite(self.lower).any() or torch.isfinite(self.upper).any()):
            return c, r
        lo = torch.maximum(c - r, self.lower.to(c.dtype))
        hi = torch.minimum(c + r, self.upper.to(c.dtype))
        hi = torch.maximum(hi, lo)  # an empty intersection keeps one point, at the bound
        return (lo + hi) / 2, (hi - lo) / 2

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Centre (B, n) and radius (B, n) of the unit box, before calibration scales it."""
        f = self.features(x)
        return self.center(f), F.softplus(self.radius(f)) + self.min_radius

    def score(self, x, y):
        c, r = self.heads(x)
        return box_score(y, c, r)

    def pred_loss(self, x, y):
        c, r = self.heads(x)
        return F.mse_loss(c, y) + F.mse_loss(r, (y - c).detach().abs())

    def point(self, x):
        return self.heads(x)[0]

    def set_params(self, x, q):
        c, r = self.heads(x)
        q = _per_member(q, r)
        return self._clip(c, r * q)

    def make_set(self) -> BoxSet:
        return BoxSet(self.n)


class AdditiveBoxPredictor(BoxPredictor):
    """Box with an *additive* conformal score ``max_t (|y_t − c_t| − r_t)``: set = (c, r + q).

    The normalised score of :class:`BoxPredictor` multiplies the learned radius by q, so when the
    radius shrinks faster than the residuals (a level shift: PJM prices fell, the radius halved,
    the residuals fell a quarter) coverage collapses; the additive score moves every half-width by
    the same q instead. A negative q shrinks the box; the half-width is clipped at 0 (a superset
    of ``{y : score ≤ q}``, so coverage is kept). Same heads and training as the box predictor.
    """

    kind = "box_add"

    def score(self, x, y):
        c, r = self.heads(x)
        return ((y - c).abs() - r).amax(-1)

    def set_params(self, x, q):
        c, r = self.heads(x)
        q = _per_member(q, r)
        return self._clip(c, F.relu(r + q))


def pinball_loss(y: torch.Tensor, pred: torch.Tensor, tau: float) -> torch.Tensor:
    """Mean quantile (pinball) loss ``max(τ(y − p), (τ − 1)(y − p))``: minimised by the τ-quantile."""
    r = y - pred
    return torch.maximum(tau * r, (tau - 1.0) * r).mean()


class QuantileBandPredictor(SetPredictor):
    """Conformalised quantile regression (Romano et al. 2019) as a box, one band per level.

    Heads: a median ``m`` and, for every miscoverage level α in ``alphas``, non-negative offsets
    giving the band ``[lo_α, hi_α] = [m − d⁻_α, m + d⁺_α]`` (so bands never cross their median),
    trained by pinball losses at ``α/2``, ``1/2`` and ``1 − α/2``. Score at level α:
    ``max_t max(lo_t − y_t, y_t − hi_t)`` (additive, so a level shift moves every half-width by
    the same q); calibrated set: the box ``[lo − q, hi + q]`` (half-width clipped at 0, a superset,
    so coverage is kept). :meth:`at_level` selects the band; one model serves all levels.
    """

    kind = "box_cqr"

    def __init__(self, backbone: nn.Module, feat_dim: int, n: int,
                 alphas: tuple[float, ...] | list[float] = (0.01, 0.05, 0.1, 0.2),
                 level: float | None = None) -> None:
        super().__init__(backbone, feat_dim, n)
        alphas = tuple(float(a) for a in alphas)
        if not alphas or any(not (0.0 < a < 1.0) for a in alphas):
            raise ValueError(f"alphas must be levels in (0, 1), got {alphas}")
        if len(set(alphas)) != len(alphas):
            raise ValueError(f"alphas must be distinct, got {alphas}")
        self.alphas = alphas
        self.median = nn.Linear(feat_dim, n)
        self.offsets = nn.Linear(feat_dim, 2 * n * len(alphas))
        self.level_index = self._index(alphas[0] if level is None else level)

    def _index(self, alpha: float) -> int:
        for j, a in enumerate(self.alphas):
            if abs(a - float(alpha)) < 1e-12:
                return j
        raise ValueError(f"alpha={alpha} is not one of this predictor's levels {self.alphas}; "
                         "build it with alphas=... including it")

    @property
    def level(self) -> float:
        """The miscoverage level α whose band this (view of the) predictor scores and sets."""
        return self.alphas[self.level_index]

    def at_level(self, alpha: float) -> QuantileBandPredictor:
        """A view at level α sharing every parameter (a shallow copy with another band)."""
        j = self._index(alpha)
        if j == self.level_index:
            return self
        view = copy.copy(self)
        view.level_index = j
        return view

    def bands(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(median (B, n), lower (B, L, n), upper (B, L, n))`` for all L levels."""
        f = self.features(x)
        m = self.median(f)
        d = F.softplus(self.offsets(f)).view(*f.shape[:-1], 2, len(self.alphas), self.n)
        return m, m.unsqueeze(-2) - d[..., 0, :, :], m.unsqueeze(-2) + d[..., 1, :, :]

    def heads(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(lower, upper)`` (B, n) of the band at :attr:`level`."""
        _, lo, hi = self.bands(x)
        return lo[..., self.level_index, :], hi[..., self.level_index, :]

    def score(self, x, y):
        lo, hi = self.heads(x)
        return torch.maximum(lo - y, y - hi).amax(-1)

    def pred_loss(self, x, y):
        m, lo, hi = self.bands(x)
        loss = pinball_loss(y, m, 0.5)
        for j, a in enumerate(self.alphas):
            loss = loss + pinball_loss(y, lo[..., j, :], a / 2) + pinball_loss(y, hi[..., j, :],
                                                                                1 - a / 2)
        return loss / (1 + 2 * len(self.alphas))

    def point(self, x):
        return self.bands(x)[0]

    def set_params(self, x, q):
        lo, hi = self.heads(x)
        q = _per_member(q, lo)
        return 0.5 * (lo + hi), F.relu(0.5 * (hi - lo) + q)

    def make_set(self) -> BoxSet:
        return BoxSet(self.n)


class EllipsoidPredictor(SetPredictor):
    """Gaussian mean + Cholesky factor; score = Mahalanobis distance; set = {μ + qLw}."""

    kind = "ellipsoid"

    def __init__(self, backbone: nn.Module, feat_dim: int, n: int, min_diag: float = 1e-3):
        super().__init__(backbone, feat_dim, n)
        self.mean = nn.Linear(feat_dim, n)
        self.tril = nn.Linear(feat_dim, n * (n + 1) // 2)
        self.min_diag = float(min_diag)
        self.register_buffer("_rows", torch.tril_indices(n, n)[0], persistent=False)
        self.register_buffer("_cols", torch.tril_indices(n, n)[1], persistent=False)

    def heads(self, x):
        """Mean (B, n) and lower-triangular Cholesky factor L (B, n, n) of the unit ellipsoid."""
        f = self.features(x)
        raw = self.tril(f)
        L = raw.new_zeros(raw.shape[0], self.n, self.n)
        L[:, self._rows, self._cols] = raw
        diag = F.softplus(torch.diagonal(L, dim1=-2, dim2=-1)) + self.min_diag
        L = torch.tril(L, -1) + torch.diag_embed(diag)
        return self.mean(f), L

    def score(self, x, y):
        mu, L = self.heads(x)
        return ellipsoid_score(y, mu, L)

    def pred_loss(self, x, y):
        """Gaussian negative log-likelihood (per dimension)."""
        mu, L = self.heads(x)
        m = ellipsoid_score(y, mu, L)
        logdet = torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)
        return (0.5 * m**2 + logdet).mean() / self.n

    def point(self, x):
        return self.heads(x)[0]

    def set_params(self, x, q):
        mu, L = self.heads(x)
        q = torch.as_tensor(q, dtype=L.dtype)
        q = q.view(-1, 1, 1) if q.ndim == 1 else q
        return mu, L * q

    def make_set(self) -> EllipsoidSet:
        return EllipsoidSet(self.n)


class PICNNPredictor(SetPredictor):
    """PICNN score on the residual ``y − μ(x)``; set = exact lift of ``{y : g ≤ q}``.

    A mean head μ (trained by MSE) gives the point forecast. The PICNN is trained ETO by
    regressing ``g(x, y')`` on ``‖y' − y‖₂/√n`` at perturbed points ``y'``, whose minimiser is the
    expected distance ``E‖y' − Y‖`` given x — convex in y', small near the data. By default
    ``y_in_output=False`` and ``eps > 0`` make every sublevel set compact; ``lower`` / ``upper``
    bounds are added to the set. The non-emptiness guard ``q_eff = max(q, min g + δ)`` fires
    only where the centre is outside the set; firings are counted in ``guard_fired``.
    """

    kind = "picnn"

    def __init__(self, backbone: nn.Module, feat_dim: int, n: int, hidden: int = 16,
                 n_layers: int = 2, eps: float = 0.05, y_in_output: bool = False,
                 lower: np.ndarray | float | None = None, upper: np.ndarray | float | None = None,
                 n_perturb: int = 4, delta: float = 1e-4) -> None:
        super().__init__(backbone, feat_dim, n)
        self.mean = nn.Linear(feat_dim, n)
        self.picnn = PICNN(feat_dim, n, hidden=hidden, n_layers=n_layers,
                           y_in_output=y_in_output, eps=eps)
        if not self.picnn.compact_sublevel_sets and (lower is None or upper is None):
            raise ValueError("PICNNPredictor: with eps = 0 or y_in_output=True the sets can be "
                             "unbounded; give both lower and upper bounds")
        self.lower = None if lower is None else np.broadcast_to(np.asarray(lower, float), (n,)).copy()
        self.upper = None if upper is None else np.broadcast_to(np.asarray(upper, float), (n,)).copy()
        if self.lower is not None and self.upper is not None and (self.lower > self.upper).any():
            raise ValueError("PICNNPredictor: lower must not exceed upper")
        self.n_perturb, self.delta = int(n_perturb), float(delta)
        self.guard_fired = 0

    def score(self, x, y):
        f = self.features(x)
        return self.picnn(f, y - self.mean(f))

    def pred_loss(self, x, y):
        f = self.features(x)
        mu = self.mean(f)
        mse = F.mse_loss(mu, y)
        fd = f.detach()
        resid = (y - mu).detach()
        reps = [resid] + [resid + torch.randn_like(resid) * s
                          for s in torch.linspace(0.25, 1.5, self.n_perturb).tolist()]
        loss = mse
        scale = float(np.sqrt(self.n))
        for yp in reps:
            target = (yp - resid).norm(dim=-1) / scale
            loss = loss + F.mse_loss(self.picnn(fd, yp), target) / len(reps)
        return loss

    def point(self, x):
        return self.mean(self.features(x))

    @torch.no_grad()
    def eps_ratio(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Median over members of ``ε‖y − μ − y_ref‖₁ / |learned part of g|``: above 1 the set is
        mostly the ε-ball that guarantees compactness rather than the learned shape."""
        f = self.features(x)
        r = y - self.mean(f)
        g = self.picnn(f, r)
        eps_term = self.picnn.eps * (r - self.picnn.y_ref).abs().sum(-1)
        learned = (g - eps_term).abs().clamp_min(1e-12)
        return float((eps_term / learned).median())

    def set_params(self, x, q):
        f = self.features(x)
        mu = self.mean(f)
        B = f.shape[0]
        q = torch.as_tensor(q, dtype=f.dtype)
        q = q.expand(B) if q.ndim == 0 else q
        # guard: the set (∩ bounds) is non-empty if the centre y' = 0, i.e. y = μ, is inside both;
        # else lift q to the bounded minimum of g plus δ (one LP per such member)
        g0 = self.picnn(f, torch.zeros_like(mu))
        need = (g0 > q).detach()
        if self.lower is not None:
            need = need | (mu.detach() < torch.as_tensor(self.lower, dtype=mu.dtype)).any(-1)
        if self.upper is not None:
            need = need | (mu.detach() > torch.as_tensor(self.upper, dtype=mu.dtype)).any(-1)
        if bool(need.any()):
            q_eff = q.clone()
            m = mu.detach().double().numpy()
            for i in torch.nonzero(need).flatten().tolist():
                lo = None if self.lower is None else self.lower - m[i]
                up = None if self.upper is None else self.upper - m[i]
                mins = self.picnn.min_score(f[i : i + 1].detach(), lo, up)
                q_eff[i] = torch.maximum(q[i], mins[0].to(f.dtype) + self.delta)
            fired = int((q_eff > q).sum())
            if fired:
                self.guard_fired += fired
                warnings.warn(f"PICNN non-emptiness guard fired for {fired} of {B} sets "
                              "(q raised to the bounded min g + delta)", RuntimeWarning,
                              stacklevel=2)
            q = q_eff
        lift = self.picnn.lift(f, q)
        # shift y' = y − μ:  A_y (y − μ) + A_s s ≤ b  ⇔  A_y y + A_s s ≤ b + A_y μ
        b = lift.b + torch.einsum("bmn,bn->bm", lift.A[:, :, : self.n], mu)
        return lift.A, b

    def n_rows(self) -> int:
        """Rows of the lift, i.e. of the set's ``A`` parameter."""
        k = self.n if self.picnn.eps > 0 else 0
        return 2 * self.picnn.n_layers * self.picnn.hidden + 1 + 2 * k

    def make_set(self) -> PICNNSet:
        n_aux = self.picnn.n_layers * self.picnn.hidden + (self.n if self.picnn.eps > 0 else 0)
        return PICNNSet(self.n, self.n_rows(), n_aux, lower=self.lower, upper=self.upper,
                        compact=self.picnn.compact_sublevel_sets)


class ProductPredictor(SetPredictor):
    """One backbone, one set head per block of ``y``; set = the product of the block sets.

    ``parts`` are predictors built on the *features*: each with ``nn.Identity()`` as backbone and
    ``feat_dim`` equal to this predictor's (see :meth:`build`); part ``k`` predicts
    ``y[..., offsets[k] : offsets[k+1]]``. The conformal score is the largest *normalised* block
    score ``max_k (s_k − m_k) / d_k``, so one threshold q calibrates the whole product exactly
    (``score ≤ q`` ⇔ every block score ``s_k ≤ m_k + d_k q``). The normalisation (m_k, d_k) is a
    running mean and standard deviation of each block's score, updated from *training* batches
    only (in ``pred_loss`` while the module is in training mode, like batch-norm statistics) and
    frozen in evaluation mode, so calibration data never shape the score.
    """

    kind = "product"

    def __init__(self, backbone: nn.Module, feat_dim: int, parts: Sequence[SetPredictor],
                 momentum: float = 0.1) -> None:
        parts = list(parts)
        if not parts:
            raise ValueError("parts must list at least one set predictor")
        for p in parts:
            if not isinstance(p, SetPredictor):
                raise TypeError(f"parts must be SetPredictors, got {type(p).__name__}")
            if p.feat_dim != feat_dim:
                raise ValueError(f"every part must take feat_dim={feat_dim} features, got "
                                 f"{p.feat_dim} ({type(p).__name__})")
        if not 0 < momentum <= 1:
            raise ValueError(f"momentum must lie in (0, 1], got {momentum}")
        super().__init__(backbone, feat_dim, sum(p.n for p in parts))
        self.parts = nn.ModuleList(parts)
        self.offsets = np.cumsum([0] + [p.n for p in parts]).tolist()
        self.momentum = float(momentum)
        self.register_buffer("score_shift", torch.zeros(len(parts)))
        self.register_buffer("score_scale", torch.ones(len(parts)))
        self.register_buffer("score_seen", torch.zeros((), dtype=torch.long))

    @classmethod
    def build(cls, backbone: nn.Module, feat_dim: int,
              parts: Sequence[tuple[type[SetPredictor], int, dict]]) -> ProductPredictor:
        """``parts``: ``(predictor class, block size, keyword arguments)`` per block."""
        made = [k(nn.Identity(), feat_dim, n, **kw) for k, n, kw in parts]
        return cls(backbone, feat_dim, made)

    def _blocks(self, y: torch.Tensor) -> list[torch.Tensor]:
        if y.shape[-1] != self.n:
            raise ValueError(f"y must have {self.n} columns, got shape {tuple(y.shape)}")
        return [y[..., a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:], strict=True)]

    def block_scores(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Raw block scores (B, n_parts), before normalisation."""
        f = self.features(x)
        return torch.stack([p.score(f, yb) for p, yb in zip(self.parts, self._blocks(y),
                                                            strict=True)], dim=-1)

    def score(self, x, y):
        s = self.block_scores(x, y)
        return ((s - self.score_shift) / self.score_scale).amax(-1)

    @torch.no_grad()
    def _update_stats(self, s: torch.Tensor) -> None:
        mean = s.mean(0)
        std = s.std(0).clamp_min(1e-6) if s.shape[0] > 1 else torch.ones_like(mean)
        m = 1.0 if int(self.score_seen) == 0 else self.momentum
        # out of place: a score computed earlier in the same step (E2E's threshold) keeps the
        # statistics it was computed with for its backward pass
        self.score_shift = (1 - m) * self.score_shift + m * mean
        self.score_scale = (1 - m) * self.score_scale + m * std
        self.score_seen = self.score_seen + 1

    def pred_loss(self, x, y):
        f = self.features(x)
        blocks = self._blocks(y)
        if self.training:
            self._update_stats(torch.stack([p.score(f.detach(), yb) for p, yb in
                                            zip(self.parts, blocks, strict=True)], dim=-1))
        return sum(p.pred_loss(f, yb) for p, yb in zip(self.parts, blocks, strict=True))

    def point(self, x):
        f = self.features(x)
        return torch.cat([p.point(f) for p in self.parts], dim=-1)

    def block_thresholds(self, q: torch.Tensor | float) -> list[torch.Tensor]:
        """Each block's threshold ``m_k + d_k q`` for the product threshold ``q``."""
        q = torch.as_tensor(q, dtype=self.score_shift.dtype)
        return [self.score_shift[k] + self.score_scale[k] * q for k in range(len(self.parts))]

    def set_params(self, x, q):
        f = self.features(x)
        out: list[torch.Tensor] = []
        for p, qk in zip(self.parts, self.block_thresholds(q), strict=True):
            out += list(p.set_params(f, qk))
        return tuple(out)

    def make_set(self) -> ProductSet:
        return ProductSet([p.make_set() for p in self.parts])

    def at_level(self, alpha: float) -> ProductPredictor:
        """``self``, or a view whose parts are their views at level α (parameters shared)."""
        views = [p.at_level(alpha) for p in self.parts]
        if all(v is p for v, p in zip(views, self.parts, strict=True)):
            return self
        view = copy.copy(self)
        view._modules = dict(self._modules)
        view._modules["parts"] = nn.ModuleList(views)
        return view


PREDICTORS: dict[str, type[SetPredictor]] = {
    "box": BoxPredictor, "box_add": AdditiveBoxPredictor, "box_cqr": QuantileBandPredictor,
    "ellipsoid": EllipsoidPredictor, "picnn": PICNNPredictor}
"""Predictor class by set kind: ``PREDICTORS[kind](backbone, feat_dim, n)``."""
