"""Online conformal calibration under distribution shift: q for test day t from days < t only.

Split conformal assumes exchangeable calibration and test data; a chronological split with a
level shift breaks that (the storage benchmark's box sets cover 58 % at a 90 % target).
:class:`OnlineConformal` updates the threshold as labelled test days arrive:

* **adaptive conformal inference** (ACI, Gibbs & Candès 2021): the working level moves by
  ``α_{t+1} = α_t + γ (α − err_t)`` with ``err_t = 1{s_t > q_t}``; ``q_t`` is the conformal
  quantile at level ``α_t`` of the reference scores. Whatever the data, the long-run miscoverage
  satisfies ``|mean(err) − α| ≤ (max(α_1, 1 − α_1) + γ) / (γ T)``.
* **rolling window**: the reference scores are the ``window`` most recent labelled scores
  (calibration scores first, then revealed test scores), so the threshold tracks the new level.

Both can be combined (``gamma > 0`` and ``window``); ``gamma = 0`` with a window is the plain
rolling-window split conformal. ``q_t`` may be ``+inf`` (``α_t ≤ 0``: the whole space) or ``-inf``
(``α_t ≥ 1``: the empty set), as ACI requires for its guarantee; :meth:`thresholds` clips to the
range of the reference scores with ``clip=True`` for use as set sizes.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import torch

from tbro._validation import check_alpha


class OnlineConformal:
    """Threshold ``q_t`` before each new score, then :meth:`update` with the revealed score."""

    def __init__(self, cal_scores: torch.Tensor | np.ndarray, alpha: float, gamma: float = 0.005,
                 window: int | None = None) -> None:
        self.alpha = check_alpha(alpha)
        if not (math.isfinite(gamma) and gamma >= 0):
            raise ValueError(f"gamma must be a finite number >= 0, got {gamma}")
        scores = np.asarray(torch.as_tensor(cal_scores).detach().reshape(-1), dtype=float)
        if scores.size == 0 or not np.isfinite(scores).all():
            raise ValueError("cal_scores must be a non-empty array of finite scores")
        if window is not None and (int(window) != window or window < 1):
            raise ValueError(f"window must be a positive integer or None, got {window!r}")
        self.gamma = float(gamma)
        self.window = None if window is None else int(window)
        self.scores: deque[float] = deque(scores.tolist(), maxlen=self.window)
        self.alpha_t = self.alpha
        self.errors: list[bool] = []

    def quantile(self, clip: bool = False) -> float:
        """The current threshold: the ⌈(n+1)(1−α_t)⌉-th smallest reference score."""
        ref = np.sort(np.fromiter(self.scores, dtype=float))
        n = ref.size
        if self.alpha_t <= 0:
            return float(ref[-1]) if clip else math.inf
        if self.alpha_t >= 1:
            return float(ref[0]) if clip else -math.inf
        k = int(math.ceil(round((n + 1) * (1.0 - self.alpha_t), 9)))
        if k > n:
            return float(ref[-1]) if clip else math.inf
        return float(ref[max(k, 1) - 1])

    def update(self, score: float) -> bool:
        """Reveal the score of the day just decided; returns whether it was covered."""
        score = float(score)
        if not math.isfinite(score):
            raise ValueError(f"score must be finite, got {score}")
        covered = score <= self.quantile()
        self.errors.append(not covered)
        self.alpha_t += self.gamma * (self.alpha - (0.0 if covered else 1.0))
        self.scores.append(score)
        return covered

    def thresholds(self, scores: torch.Tensor | np.ndarray,
                   clip: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Run over a stream: ``q_t`` (computed before ``s_t`` is seen) and coverage per day."""
        qs, cov = [], []
        for s in np.asarray(torch.as_tensor(scores).detach().reshape(-1), dtype=float):
            qs.append(self.quantile(clip=clip))
            cov.append(self.update(s))
        return np.asarray(qs), np.asarray(cov)

    def aci_bound(self) -> float:
        """ACI's bound on ``|mean(err) − α|`` after the updates so far (``inf`` if γ = 0)."""
        T = len(self.errors)
        if T == 0 or self.gamma == 0:
            return math.inf
        return (max(self.alpha, 1 - self.alpha) + self.gamma) / (self.gamma * T)
