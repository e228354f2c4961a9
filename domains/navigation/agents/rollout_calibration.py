"""Split-conformal calibration of NeuRO's target sets from the rollouts already collected.

Each remaining target ``i`` of a step gives a pair ``(x_i, v_i)``: the PICNN's input features and
the true planning cell (from the env's privileged info). The nonconformity score is
``s = g(x_i, e_{v_i})``, so ``e_v ∈ Ω_i = {m : g(x_i, m) ≤ q}`` exactly when ``s ≤ q``. The
calibrator keeps the most recent ``capacity`` pairs of *past* rollouts; :meth:`recalibrate`
(called between PPO updates) recomputes the scores with the current PICNN and sets ``q`` to their
split-conformal quantile (:func:`tbro.conformal_quantile`). Pairs added after that do not change
``q`` until the next :meth:`recalibrate`, so the rollout that uses ``q`` never calibrates it and
its pairs are held-out samples: :meth:`coverage` on them is the empirical coverage that training
logs. (The PICNN and the features keep changing as training goes, so the pairs are only
approximately exchangeable with the next rollout's: that is why coverage is logged.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch

import tbro
from tbro._validation import check_alpha

ScoreFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class RolloutCalibrator:
    """FIFO buffer of ``(x, true cell)`` pairs and the conformal threshold ``q`` computed from it.

    ``q`` is ``+inf`` (the whole simplex: no information yet) until the buffer holds enough
    pairs for level ``alpha`` (``⌈1/α⌉ − 1``).
    """

    def __init__(self, alpha: float, x_dim: int, capacity: int = 4096) -> None:
        self.alpha = check_alpha(alpha)
        if isinstance(x_dim, bool) or int(x_dim) != x_dim or x_dim < 1:
            raise ValueError(f"x_dim must be a positive integer, got {x_dim!r}")
        if isinstance(capacity, bool) or int(capacity) != capacity or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}")
        self.x_dim, self.capacity = int(x_dim), int(capacity)
        self.x = torch.zeros(0, self.x_dim)
        self.cells = torch.zeros(0, dtype=torch.long)
        self.q = math.inf
        self.n_calibrated = 0

    def __len__(self) -> int:
        return int(self.cells.shape[0])

    def add(self, x: torch.Tensor, cells: torch.Tensor) -> None:
        """Append pairs (x (n, x_dim), cells (n,)); the oldest beyond ``capacity`` drop out."""
        x = torch.as_tensor(x).detach().to(torch.float32)
        cells = torch.as_tensor(cells).detach().to(torch.long).reshape(-1)
        if x.ndim != 2 or x.shape[1] != self.x_dim or x.shape[0] != cells.shape[0]:
            raise ValueError(f"x must have shape (n, {self.x_dim}) and cells (n,), got "
                             f"{tuple(x.shape)} and {tuple(cells.shape)}")
        if not bool(torch.isfinite(x).all()):
            raise ValueError("x must be finite")
        self.x = torch.cat([self.x, x])[-self.capacity:]
        self.cells = torch.cat([self.cells, cells])[-self.capacity:]

    @torch.no_grad()
    def recalibrate(self, score: ScoreFn) -> float:
        """``q`` = the conformal quantile of ``score(x, cells)`` over the buffer (``+inf`` while
        it is too small); ``score`` maps (n, x_dim), (n,) to the n scores ``g(x, e_cell)``."""
        n = len(self)
        self.n_calibrated = n
        if n == 0 or tbro.conformal_rank(n, self.alpha) > n:
            self.q = math.inf
            return self.q
        s = score(self.x, self.cells).detach().reshape(-1)
        self.q = float(tbro.conformal_quantile(s.double(), self.alpha, warn=False))
        return self.q

    def coverage(self, scores: torch.Tensor) -> float:
        """Fraction of held-out scores ``≤ q`` (NaN for none)."""
        s = torch.as_tensor(scores).detach().reshape(-1)
        if s.numel() == 0:
            return float("nan")
        return float((s <= self.q).double().mean())

    def state_dict(self) -> dict[str, Any]:
        """The buffer and ``q`` (a checkpoint must carry them for an exact resume)."""
        return {"alpha": self.alpha, "x": self.x.clone(), "cells": self.cells.clone(),
                "q": self.q, "n_calibrated": self.n_calibrated}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; the level must match."""
        if float(state["alpha"]) != self.alpha:
            raise ValueError(f"calibrator state has alpha={state['alpha']}, this one "
                             f"{self.alpha}")
        self.x, self.cells = state["x"].clone(), state["cells"].clone()
        self.q, self.n_calibrated = float(state["q"]), int(state["n_calibrated"])
