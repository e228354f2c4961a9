"""LSTM backbone over an irregularly sampled history of (weather, price, dt) observations."""

from __future__ import annotations

import torch
from torch import nn


class IrregularLSTM(nn.Module):
    """LSTM over (B, K, F) standardised observations -> (B, feat_dim) features.

    Irregular sampling enters twice: the gap dt to the previous observation and the age (time to
    the forecast origin) are input features, and the hidden state is decayed by
    ``exp(-softplus(tau) * dt)`` before each step (a learned forgetting per hidden unit, as in
    time-aware LSTMs), so a long gap weakens stale memory. ``dt_column`` is the (standardised) dt
    feature's column; it is mapped to a nonneg gap by softplus. ``None`` disables the decay.
    """

    def __init__(
        self,
        n_features: int,
        hidden: int = 32,
        feat_dim: int | None = None,
        dt_column: int | None = None,
    ) -> None:
        super().__init__()
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        if hidden < 1:
            raise ValueError(f"hidden must be >= 1, got {hidden}")
        self.n_features = n_features
        self.hidden = hidden
        self.dt_column = dt_column
        self.cell = nn.LSTMCell(n_features, hidden)
        self.log_rate = nn.Parameter(torch.full((hidden,), -3.0))
        self.feat_dim = feat_dim or hidden
        self.out = nn.Sequential(nn.Linear(hidden + n_features, self.feat_dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 3 or x.shape[-1] != self.n_features:
            raise ValueError(f"x must have shape (B, K, {self.n_features}), got {tuple(x.shape)}")
        b, k, _ = x.shape
        h = x.new_zeros(b, self.hidden)
        c = x.new_zeros(b, self.hidden)
        rate = nn.functional.softplus(self.log_rate)
        for step in range(k):
            xt = x[:, step]
            if self.dt_column is not None:
                # standardised dt is shifted to be >= 0 so the decay factor stays in (0, 1]
                gap = nn.functional.softplus(xt[:, self.dt_column : self.dt_column + 1])
                decay = torch.exp(-rate * gap)
                h, c = h * decay, c * decay
            h, c = self.cell(xt, (h, c))
        return self.out(torch.cat([h, x[:, -1]], dim=-1))


class DayAheadMLP(nn.Module):
    """MLP over one day-ahead feature vector (B, F) -> (B, feat_dim) features (ReLU, dropout-free).

    The power-grid case study's features are already a fixed-length summary of the past (lagged
    profiles, temperature, calendar), so no recurrence is needed.
    """

    def __init__(self, n_features: int, hidden: int = 64, feat_dim: int = 32) -> None:
        super().__init__()
        if n_features < 1 or hidden < 1 or feat_dim < 1:
            raise ValueError(f"n_features, hidden and feat_dim must be >= 1, got {n_features}, "
                             f"{hidden}, {feat_dim}")
        self.n_features, self.feat_dim = n_features, feat_dim
        self.net = nn.Sequential(nn.Linear(n_features, hidden), nn.ReLU(),
                                 nn.Linear(hidden, feat_dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 2 or x.shape[-1] != self.n_features:
            raise ValueError(f"x must have shape (B, {self.n_features}), got {tuple(x.shape)}")
        return self.net(x)
