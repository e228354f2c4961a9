"""``StorageDomain``: robust battery arbitrage on real PJM day-ahead prices (Donti et al. 2017,
Yeh et al. 2024), ETO vs E2E for box / ellipsoid / PICNN conformal price sets.

Protocol (DESIGN 3, "Storage benchmark"): test = last 20% of days chronologically (a real
distribution shift; ``shuffle=True`` draws the test days at random instead), the other 1751 days
split per seed into 1400 training and 351 calibration days; the validation split for early
stopping is carved out of the training split (its last ``n_val`` = 210 days in the seed's
permutation, so predictors are fitted on 1190 days) and never overlaps calibration. Features and
prices are standardised with statistics of the fitted training rows only; predicted sets are
mapped back to $/MWh exactly (``storage.robust``) before the robust problem is solved.

Metrics per cell: test task loss (realised cost under the true prices, $ per day; negative is
profit), conformal test coverage, MSE (standardised units) and, as ``extra_*`` columns: the
perfect-foresight optimum on the same days, the price-unit forecast RMSE, and for PICNN sets how
often each guard fired (non-emptiness q-lift; worst case on the price bounds).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import torch
from torch import nn

import tbro
from domains.power_grid.storage.data import (
    StorageData,
    load_storage_data,
    resolve_data_path,
    split_indices,
    standardize_splits,
)
from domains.power_grid.storage.problem import BatteryParams, perfect_foresight, realised_cost
from domains.power_grid.storage.robust import SET_KINDS, StorageLayers, to_price_units


@dataclass(frozen=True)
class StorageConfig(tbro.SupervisedConfig):
    """Storage benchmark settings; see the module docstring for the protocol.

    ``data_path``: the PJM CSV (relative paths from the repo root); empty means
    ``$TBRO_PJM_DATA`` or ``../shared/data/pjm/storage_data.csv``. ``shuffle``: random instead
    of chronological test days. ``n_train``/``n_cal``/``n_val``/``test_frac``: split sizes
    (``n_val`` is taken out of ``n_train``). ``hidden``: MLP backbone width.
    ``picnn_hidden``/``picnn_layers``/``picnn_eps``: PICNN score (ε‖y‖₁ term for compactness).
    ``price_lower``/``price_upper``: $/MWh bounds intersected with PICNN sets (PJM's offer cap
    was $1000/MWh). ``e2e_batch_size``/``e2e_patience``: E2E batch (split in halves for
    calibration and task loss) and early-stopping patience. ``bound_check_days``: test days on
    which the PICNN bound guard is checked. ``torch_threads``: torch CPU threads during ``run``.
    """

    seeds: tuple[int, ...] = (0,)
    sets: tuple[str, ...] = SET_KINDS
    methods: tuple[str, ...] = ("eto", "e2e")
    alphas: tuple[float, ...] = (0.1,)
    epochs: int = 100
    e2e_epochs: int = 5
    batch_size: int = 64
    lr: float = 1e-3
    e2e_lr: float = 1e-4
    w_pred: float = 0.8
    w_task: float = 0.2
    patience: int = 10
    data_path: str = ""
    shuffle: bool = False
    n_train: int = 1400
    n_cal: int = 351
    n_val: int = 210
    test_frac: float = 0.2
    hidden: int = 64
    picnn_hidden: int = 16
    picnn_layers: int = 2
    picnn_eps: float = 0.05
    price_lower: float = 0.0
    price_upper: float = 1000.0
    e2e_batch_size: int = 256
    e2e_patience: int = 2
    bound_check_days: int = 146
    torch_threads: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = [s for s in self.sets if s not in SET_KINDS]
        if bad:
            raise ValueError(f"sets: must be drawn from {list(SET_KINDS)}, got {bad}")
        for a in self.alphas:
            if not 0.0 < float(a) < 1.0:
                raise ValueError(f"alphas: each must be in (0, 1), got {a}")
        for name in ("hidden", "picnn_hidden", "picnn_layers", "e2e_batch_size", "e2e_patience",
                     "epochs", "e2e_epochs", "batch_size", "patience", "bound_check_days",
                     "torch_threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if self.picnn_eps < 0:
            raise ValueError(f"picnn_eps: must be >= 0, got {self.picnn_eps}")
        if not self.price_lower < self.price_upper:
            raise ValueError("price_lower, price_upper: need price_lower < price_upper")


@lru_cache(maxsize=4)
def _cached_data(path: str) -> StorageData:
    return load_storage_data(path)


class StorageDomain(tbro.SupervisedDomain):
    """Robust battery arbitrage on PJM day-ahead prices (box / ellipsoid / PICNN, ETO vs E2E)."""

    name: ClassVar[str] = "storage"
    Config: ClassVar[type] = StorageConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {
        # One seed, one alpha, short ETO, one E2E epoch: about 1.5 CPU-minutes (measured).
        "quick": {"seeds": [0], "alphas": [0.1], "epochs": 30, "patience": 5,
                  "e2e_epochs": 1, "e2e_patience": 1, "bound_check_days": 50},
        # The whole protocol: 10 seeds x 4 alphas x 3 sets x (ETO, E2E); E2E fine-tunes the
        # ETO model for at most 5 epochs (patience 2 on the validation task loss).
        "full": {"seeds": list(range(10)), "alphas": [0.01, 0.05, 0.1, 0.2], "e2e_epochs": 5},
    }

    def __init__(self, config: StorageConfig | None = None) -> None:
        super().__init__(config)
        c: StorageConfig = self.config
        self.battery = BatteryParams()
        self.layers = StorageLayers(self.battery, c.price_lower, c.price_upper)
        self._seed: int | None = None
        self._y_mean: torch.Tensor | None = None
        self._y_std: torch.Tensor | None = None
        self._test_idx: tuple[int, ...] = ()
        self._pf: dict[tuple[int, ...], float] = {}

    # ----------------------------------------------------------------- data
    def raw_data(self) -> StorageData:
        """The unstandardised daily data set (cached per path)."""
        return _cached_data(str(resolve_data_path(self.config.data_path or None)))

    def data(self, seed: int) -> tbro.DataSplits:
        """Splits for ``seed``; also makes this seed's price scaler the current one.

        ``decide`` and ``task_loss`` map standardised prices back with the scaler of the most
        recent ``data(seed)`` call (the training split of that seed).
        """
        c: StorageConfig = self.config
        raw = self.raw_data()
        idx = split_indices(raw.n_days, int(seed), c.n_train, c.n_cal, c.n_val, c.test_frac,
                            c.shuffle)
        s = standardize_splits(raw, idx)
        self._seed = int(seed)
        self._y_mean = torch.tensor(s.y_scaler.mean)
        self._y_std = torch.tensor(s.y_scaler.std)
        self._test_idx = tuple(int(i) for i in idx.test)

        def t(pair: tuple[np.ndarray, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
            return torch.tensor(pair[0]), torch.tensor(pair[1])

        return tbro.DataSplits(train=t(s.train), cal=t(s.cal), val=t(s.val), test=t(s.test))

    def _scaler(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self._y_mean is None or self._y_std is None:
            raise RuntimeError("call data(seed) before decide/task_loss (sets the price scaler)")
        return self._y_mean, self._y_std

    def to_prices(self, y_std_units: torch.Tensor) -> torch.Tensor:
        """Standardised prices -> $/MWh with the current seed's training statistics."""
        mu, sd = self._scaler()
        return mu.to(y_std_units.dtype) + sd.to(y_std_units.dtype) * y_std_units

    # ------------------------------------------------------------ predictor
    def make_predictor(self, set_kind: str) -> tbro.SetPredictor:
        """MLP backbone (101 -> hidden -> hidden) + the set head, in float64."""
        c: StorageConfig = self.config
        n_x, n = self.raw_data().X.shape[1], self.battery.horizon
        backbone = nn.Sequential(nn.Linear(n_x, c.hidden), nn.ReLU(),
                                 nn.Linear(c.hidden, c.hidden), nn.ReLU())
        if set_kind == "box":
            model = tbro.BoxPredictor(backbone, c.hidden, n)
        elif set_kind == "ellipsoid":
            model = tbro.EllipsoidPredictor(backbone, c.hidden, n)
        elif set_kind == "picnn":
            model = tbro.PICNNPredictor(backbone, c.hidden, n, hidden=c.picnn_hidden,
                                        n_layers=c.picnn_layers, eps=c.picnn_eps)
        else:
            raise ValueError(f"set_kind: must be one of {SET_KINDS}, got {set_kind!r}")
        return model.double()

    # -------------------------------------------------------- robust layer
    def decide(self, set_kind: str, set_params: tuple[torch.Tensor, ...],
               x: torch.Tensor) -> tbro.LayerResult:
        """Map the standardised set to $/MWh and solve the robust dispatch (batched)."""
        mu, sd = self._scaler()
        return self.layers.solve(set_kind, to_price_units(set_kind, tuple(set_params), mu, sd))

    def task_loss(self, y: torch.Tensor, result: tbro.LayerResult,
                  x: torch.Tensor) -> torch.Tensor:
        """Realised cost ($/day) of the dispatch under the true prices; NaN where unsolved."""
        z_in, z_out, z_soc = result.solution
        return realised_cost(self.to_prices(y), z_in, z_out, z_soc, self.battery)

    def train_config(self, method: str, seed: int, alpha: float) -> tbro.TrainConfig:
        """As the default, but E2E uses its own batch size (half-batches must hold
        ⌈(n+1)(1−α)⌉ scores: 256 works down to α = 0.01) and patience."""
        c: StorageConfig = self.config
        cfg = super().train_config(method, seed, alpha)
        if method == "eto":
            return cfg
        return tbro.TrainConfig(epochs=cfg.epochs, batch_size=c.e2e_batch_size, lr=cfg.lr,
                                weight_decay=cfg.weight_decay, alpha=alpha, w_pred=cfg.w_pred,
                                w_task=cfg.w_task, aggregator=cfg.aggregator,
                                patience=c.e2e_patience, seed=seed)

    # -------------------------------------------------------------- metrics
    def perfect_foresight_cost(self, y_test: torch.Tensor) -> float:
        """Mean perfect-foresight cost over the current seed's test days (cached per test set).

        Uses the raw prices of those days, so no round trip through the scaler is involved.
        """
        key = self._test_idx
        if len(key) != len(y_test):
            raise ValueError(f"y_test: expected the {len(key)} test days of the current seed, "
                             f"got {len(y_test)} rows")
        if key not in self._pf:
            prices = self.raw_data().Y[np.asarray(key)]
            self._pf[key] = float(perfect_foresight(prices, self.battery).cost.mean())
        return self._pf[key]

    @torch.no_grad()
    def extra_metrics(self, set_kind: str, model: tbro.SetPredictor, splits: tbro.DataSplits,
                      alpha: float) -> dict[str, float]:
        """Perfect foresight, price RMSE and (PICNN) guard statistics on the test split.

        ``extra_q_guard_frac``: share of test days whose q was lifted to min g + δ (empty set).
        ``extra_bound_hit_frac``: share of ``bound_check_days`` evenly spaced test days on which
        the worst-case price of a traded hour lies on the price bounds, i.e. the set was clipped
        by ``[price_lower, price_upper]`` where it mattered.
        """
        X, Y = splits.test
        out = {
            "extra_perfect_foresight": self.perfect_foresight_cost(Y),
            "extra_price_rmse": float(
                ((self.to_prices(model.point(X)) - self.to_prices(Y)) ** 2).mean().sqrt()
            ),
            "extra_q_guard_frac": 0.0,
            "extra_bound_hit_frac": 0.0,
        }
        if set_kind != "picnn":
            return out
        cal = tbro.ConformalCalibrator(alpha)
        q = cal.calibrate(model.score(*splits.cal))
        if not math.isfinite(q):
            return {**out, "extra_q_guard_frac": math.nan, "extra_bound_hit_frac": math.nan}
        before = model.guard_fired
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            params = model.set_params(X, q)
        out["extra_q_guard_frac"] = (model.guard_fired - before) / len(X)
        mu, sd = self._scaler()
        days = np.unique(np.linspace(0, len(X) - 1, min(self.config.bound_check_days, len(X)))
                         .round().astype(int))
        pp = to_price_units(set_kind, tuple(p[days] for p in params), mu, sd)
        res = self.layers.solve(set_kind, pp)
        hits = self.layers.bound_hits(set_kind, pp, res.solution[0], res.solution[1])
        out["extra_bound_hit_frac"] = float(hits.mean())
        return out

    def run(self, run_dir: Path, progress: bool = True) -> dict[str, Any]:
        """The default ETO/E2E sweep, with torch limited to ``torch_threads`` threads (the
        networks are tiny; extra threads only add overhead on a shared CPU)."""
        torch.set_num_threads(self.config.torch_threads)
        return super().run(run_dir, progress)

    def report(self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame,
               models: dict, splits: dict) -> None:
        """Write ``storage_summary.md`` (with regret vs perfect foresight) and the α plot."""
        write_storage_report(results, Path(run_dir) / "storage_summary.md",
                             Path(run_dir) / "task_loss_vs_alpha.png")


def summarize_storage(results: pd.DataFrame) -> pd.DataFrame:
    """Mean ± std over seeds per (set, method, alpha) of task loss, coverage, regret, etc."""
    if results.empty:
        return pd.DataFrame()
    df = results.copy()
    df["regret"] = df["task_loss"] - df["extra_perfect_foresight"]
    cols = ["task_loss", "extra_perfect_foresight", "regret", "coverage", "mse",
            "extra_price_rmse", "extra_q_guard_frac", "extra_bound_hit_frac", "train_seconds"]
    cols = [c for c in cols if c in df.columns]
    g = df.groupby(["set", "method", "alpha"], sort=True)
    out = g[cols].agg(["mean", "std"])
    out.columns = [f"{m}_{s}" for m, s in out.columns]
    out["seeds"] = g.size()
    out["seed_list"] = g["seed"].apply(lambda s: ",".join(str(int(v)) for v in sorted(s)))
    return out.reset_index()


def format_storage_table(summary: pd.DataFrame) -> str:
    """Markdown table: task loss, perfect foresight, regret, coverage (mean ± std over seeds)."""
    if summary.empty:
        return "(no results)"
    metrics = [("task_loss", "task loss $/day", 3), ("extra_perfect_foresight", "perfect fsight", 3),
               ("regret", "regret", 3), ("coverage", "coverage", 3),
               ("extra_price_rmse", "RMSE $/MWh", 3)]
    head = ["set", "method", "α", *[m[1] for m in metrics], "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for _, r in summary.iterrows():
        cells = [str(r["set"]), str(r["method"]), f"{r['alpha']:g}"]
        for key, _, digits in metrics:
            m, s = r.get(f"{key}_mean", math.nan), r.get(f"{key}_std", math.nan)
            sd = "n/a" if pd.isna(s) else f"{s:.{digits}f}"  # std needs two or more seeds
            cells.append(f"{m:.{digits}f} ± {sd}")
        cells.append(str(int(r["seeds"])))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_task_loss_vs_alpha(summary: pd.DataFrame, path: Path) -> None:
    """Task loss (mean ± std over seeds) against α, one line per (set, method)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {k: f"C{i}" for i, k in enumerate(SET_KINDS)}
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for (kind, method), g in summary.groupby(["set", "method"], sort=True):
        g = g.sort_values("alpha")
        std = g["task_loss_std"].fillna(0.0)
        ls, mk = ("-", "o") if method != "eto" else ("--", "s")
        ax.errorbar(g["alpha"], g["task_loss_mean"], yerr=std, ls=ls, marker=mk, capsize=3,
                    color=colors.get(kind), label=f"{method.upper()} {kind}")
    if "extra_perfect_foresight_mean" in summary:
        ax.axhline(float(summary["extra_perfect_foresight_mean"].mean()), color="k", lw=0.8,
                   ls=":", label="perfect foresight")
    ax.set_xlabel("α (miscoverage)")
    ax.set_ylabel("test task loss ($/day, lower is better)")
    ax.set_title("PJM storage: robust dispatch cost vs α")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_storage_report(results: pd.DataFrame, table_path: Path, plot_path: Path) -> None:
    """Summary table (markdown + CSV beside it) and the task-loss-vs-α plot."""
    summary = summarize_storage(results)
    tbro.io.atomic_write_text(table_path, format_storage_table(summary) + "\n")
    tbro.io.atomic_write_csv(table_path.with_suffix(".csv"), summary)
    if not summary.empty:
        plot_task_loss_vs_alpha(summary, plot_path)
