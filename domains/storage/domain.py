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
perfect-foresight optimum on the same days, the price-unit forecast RMSE, for PICNN sets how
often each guard fired (non-emptiness q-lift; worst case on the price bounds) and the share of the
ε-term in the score, and the validation task loss, coverage and q of the cell's model
(``StorageDomain.validation_metrics``: what model selection may look at, never the test split).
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
from tbro.report import Column, format_table, pyplot, save_figure, summarize
from tbro_domains.storage.data import (
    StorageData,
    load_storage_data,
    resolve_data_path,
    split_indices,
    standardize_splits,
)
from tbro_domains.storage.problem import BatteryParams, perfect_foresight, realised_cost
from tbro_domains.storage.robust import DEFAULT_SETS, SET_KINDS, battery_nominal, bound_hits


@dataclass(frozen=True)
class StorageConfig(tbro.SupervisedConfig):
    """Storage benchmark settings (defaults overridden from ``SupervisedConfig`` where the
    protocol differs); see the module docstring for the protocol. E2E batches of 256 (split in
    halves) hold ⌈(n+1)(1−α)⌉ scores down to α = 0.01.
    """

    set_kinds: ClassVar[tuple[str, ...]] = SET_KINDS

    sets: tuple[str, ...] = DEFAULT_SETS
    # the chronological test days are shifted: online recalibration is a baseline here
    methods: tuple[str, ...] = ("eto", "eto_online", "nominal", "oracle", "e2e")
    epochs: int = 100
    e2e_epochs: int = 5
    e2e_lr: float = 1e-4
    patience: int = 10
    e2e_batch_size: int = 256
    e2e_patience: int = 2
    data_path: str = ""
    """The PJM CSV (relative to the repo root); empty: ``$TBRO_PJM_DATA`` or ``../shared/data/pjm``."""
    shuffle: bool = False
    """Draw the test days at random instead of the last ``test_frac`` chronologically."""
    shuffle_test_seed: int | None = 100
    """Seed of the random test days (``shuffle`` only): the same days for every run seed by
    default; ``null``: the run's seed, so each seed also draws its own test days."""
    n_train: int = 1400
    """Training days per seed (``n_val`` of them are held out for early stopping)."""
    n_cal: int = 351
    """Calibration days per seed (conformal calibration only)."""
    n_val: int = 210
    """Validation days, taken out of ``n_train`` (early stopping and E2E candidate selection)."""
    test_frac: float = 0.2
    """Share of all days that are test days."""
    hidden: int = 64
    """Width of the MLP backbone."""
    picnn_hidden: int = 16
    """Hidden width of the PICNN score."""
    picnn_layers: int = 2
    """Layers of the PICNN score."""
    picnn_eps: float = 0.05
    """Weight ε of the PICNN's ε‖y‖₁ term, which makes its sets compact."""
    cqr_levels: tuple[float, ...] = (0.01, 0.05, 0.1, 0.2)
    """The levels α of the quantile band (``box_cqr``): one ETO model learns a band for each, so
    the model does not depend on the run's ``alphas`` (each must be one of these)."""
    price_lower: float = 0.0
    """Lower price bound ($/MWh) intersected with PICNN sets."""
    price_upper: float = 1000.0
    """Upper price bound ($/MWh) intersected with PICNN sets (PJM's offer cap was $1000/MWh)."""
    bound_check_days: int = 146
    """Test days on which the PICNN bound guard is checked."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("hidden", "picnn_hidden", "picnn_layers", "bound_check_days"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.picnn_eps < 0:
            raise ValueError(f"picnn_eps must be >= 0, got {self.picnn_eps}")
        levels = tuple(float(a) for a in self.cqr_levels)
        if not levels or any(not 0.0 < a < 1.0 for a in levels) or len(set(levels)) != len(levels):
            raise ValueError(f"cqr_levels must be distinct levels in (0, 1), got {self.cqr_levels}")
        missing = [a for a in self.alphas if not any(abs(a - b) < 1e-12 for b in levels)]
        if "box_cqr" in self.sets and missing:
            raise ValueError(f"alphas {missing} are not in cqr_levels {levels}: the quantile "
                             "band (box_cqr) serves only the levels it was trained for; add them "
                             "to cqr_levels")
        if not self.price_lower < self.price_upper:
            raise ValueError("price_lower must be below price_upper, got "
                             f"{self.price_lower} >= {self.price_upper}")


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

    preset_docs: ClassVar[dict[str, str]] = {
        "quick": "a smoke run of every set and method: one seed, α = 0.1, short training",
        "full": "the whole protocol: 10 seeds × 4 α × every set, E2E fine-tuning ≤ 5 epochs",
    }

    def __init__(self, config: StorageConfig | None = None) -> None:
        super().__init__(config)
        self.battery = BatteryParams()
        self._pf: dict[tuple[int, ...], float] = {}

    # ----------------------------------------------------------------- data
    def check_inputs(self) -> None:
        """The PJM CSV must exist (``FileNotFoundError`` naming ``data_path`` otherwise)."""
        resolve_data_path(self.config.data_path or None)

    def raw_data(self) -> StorageData:
        """The unstandardised daily data set (cached per path)."""
        return _cached_data(str(resolve_data_path(self.config.data_path or None)))

    def data(self, seed: int) -> tbro.DataSplits:
        """Splits for ``seed``; ``target_map`` maps standardised prices back to $/MWh with this
        seed's training statistics, ``info["test_idx"]`` lists the test days."""
        c: StorageConfig = self.config
        raw = self.raw_data()
        idx = split_indices(raw.n_days, int(seed), c.n_train, c.n_cal, c.n_val, c.test_frac,
                            c.shuffle, c.shuffle_test_seed)
        s = standardize_splits(raw, idx)

        def t(pair: tuple[np.ndarray, np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
            return torch.tensor(pair[0]), torch.tensor(pair[1])

        return tbro.DataSplits(train=t(s.train), cal=t(s.cal), val=t(s.val), test=t(s.test),
                               target_map=tbro.AffineMap(torch.tensor(s.y_scaler.mean),
                                                         torch.tensor(s.y_scaler.std)),
                               info={"test_idx": tuple(int(i) for i in idx.test)})

    # ------------------------------------------------------------ declaration
    def make_predictor(self, set_kind: str,
                       splits: tbro.DataSplits | None = None) -> tbro.SetPredictor:
        """MLP backbone (101 -> hidden -> hidden) + the set head, in float64."""
        c: StorageConfig = self.config
        n_x, n = self.raw_data().X.shape[1], self.battery.horizon
        backbone = nn.Sequential(nn.Linear(n_x, c.hidden), nn.ReLU(),
                                 nn.Linear(c.hidden, c.hidden), nn.ReLU())
        if set_kind == "box":
            model = tbro.BoxPredictor(backbone, c.hidden, n)
        elif set_kind == "box_add":
            model = tbro.AdditiveBoxPredictor(backbone, c.hidden, n)
        elif set_kind == "box_cqr":  # one band per level of cqr_levels, whatever the run's α
            model = tbro.QuantileBandPredictor(backbone, c.hidden, n,
                                               alphas=tuple(float(a) for a in c.cqr_levels))
        elif set_kind == "ellipsoid":
            model = tbro.EllipsoidPredictor(backbone, c.hidden, n)
        elif set_kind == "picnn":
            model = tbro.PICNNPredictor(backbone, c.hidden, n, hidden=c.picnn_hidden,
                                        n_layers=c.picnn_layers, eps=c.picnn_eps)
        else:
            raise ValueError(f"set_kind must be one of {SET_KINDS}, got {set_kind!r}")
        return model.double()

    def nominal(self, splits: tbro.DataSplits | None = None) -> tbro.NominalProblem:
        """The battery problem in $/MWh with the configured price bounds."""
        return battery_nominal(self.battery, self.config.price_lower, self.config.price_upper)

    def task_loss(self, y: torch.Tensor, result: tbro.LayerResult, x: torch.Tensor,
                  splits: tbro.DataSplits) -> torch.Tensor:
        """Realised cost ($/day) of the dispatch under the true prices; NaN where unsolved."""
        z_in, z_out, z_soc = result.solution
        return realised_cost(splits.target_map(y), z_in, z_out, z_soc, self.battery)

    # -------------------------------------------------------------- metrics
    def perfect_foresight_cost(self, splits: tbro.DataSplits) -> float:
        """Mean perfect-foresight cost over the test days of ``splits`` (cached per test set).

        Uses the raw prices of those days, so no round trip through the scaler is involved.
        """
        key = tuple(splits.info["test_idx"])
        if key not in self._pf:
            prices = self.raw_data().Y[np.asarray(key)]
            self._pf[key] = float(perfect_foresight(prices, self.battery).cost.mean())
        return self._pf[key]

    @torch.no_grad()
    def validation_metrics(self, set_kind: str, model: tbro.SetPredictor,
                           splits: tbro.DataSplits, alpha: float,
                           task: tbro.RobustTask) -> dict[str, float]:
        """What model selection may look at: figures on the validation and calibration splits
        only (the test split is never read).

        ``val_task_loss`` / ``val_coverage`` / ``val_q``: realised cost ($/day), coverage and
        threshold of the robust decisions over ``model``'s set calibrated by split conformal on
        ``splits.cal`` at level ``alpha``, on ``splits.val`` — the figure E2E early-stops and
        selects its candidates on (for ``eto_online`` / ``nominal`` / ``oracle`` rows it is that
        of the cell's ETO model's split-conformal set, not of the cell's decision).
        ``picnn_eps_ratio`` (PICNN): median on calibration days of ``ε‖y − μ − y_ref‖₁`` over
        ``|g − ε-term|``, the learned part of the score (below 1: the learned part dominates;
        above 1: the set is mostly the ε-ball).
        """
        m = tbro.evaluate(model, task, splits, alpha, split="val")
        out = {"val_task_loss": m["task_loss"], "val_coverage": m["coverage"], "val_q": m["q"]}
        if set_kind == "picnn":
            out["picnn_eps_ratio"] = model.eps_ratio(*splits.cal)
        return out

    @torch.no_grad()
    def extra_metrics(self, set_kind: str, model: tbro.SetPredictor, splits: tbro.DataSplits,
                      alpha: float, task: tbro.RobustTask) -> dict[str, float]:
        """Perfect foresight, price RMSE and (PICNN) guard statistics on the test split, plus
        the validation figures of :meth:`validation_metrics` as ``extra_val_*`` and
        ``extra_picnn_eps_ratio``.

        ``extra_q_guard_frac``: share of test days whose q was lifted to min g + δ (empty set).
        ``extra_bound_hit_frac``: share of ``bound_check_days`` evenly spaced test days on which
        the worst-case price of a traded hour lies on the price bounds, i.e. the set was clipped
        by ``[price_lower, price_upper]`` where it mattered.
        """
        X, Y = splits.test
        to_price = splits.target_map
        out = {
            "extra_perfect_foresight": self.perfect_foresight_cost(splits),
            "extra_price_rmse": float(((to_price(model.point(X)) - to_price(Y)) ** 2).mean().sqrt()),
            "extra_q_guard_frac": 0.0,
            "extra_bound_hit_frac": 0.0,
        }
        out.update({f"extra_{k}": v for k, v in
                    self.validation_metrics(set_kind, model, splits, alpha, task).items()})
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
        days = np.unique(np.linspace(0, len(X) - 1, min(self.config.bound_check_days, len(X)))
                         .round().astype(int))
        uset = model.make_set()
        sub = tuple(p[days] for p in params)
        pp = task.problem_params(uset, sub)
        res = task.layer(uset)(*pp)
        hits = bound_hits(task.problem_set(uset), pp, res.solution[0], res.solution[1])
        out["extra_bound_hit_frac"] = float(hits.mean())
        return out

    def report(self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame,
               models: dict, splits: dict) -> None:
        """Write ``storage_summary.md`` (with regret vs perfect foresight) and the α plot."""
        write_storage_report(results, Path(run_dir) / "storage_summary.md",
                             Path(run_dir) / "task_loss_vs_alpha.png")


STORAGE_METRICS = ("task_loss", "extra_perfect_foresight", "regret", "coverage", "mse",
                   "extra_price_rmse", "extra_q_guard_frac", "extra_bound_hit_frac")
STORAGE_COLUMNS = (Column("task_loss", "task loss $/day", ".3f"),
                   Column("extra_perfect_foresight", "perfect fsight", ".3f"),
                   Column("regret", "regret", ".3f"), Column("coverage", "coverage", ".3f"),
                   Column("extra_price_rmse", "RMSE $/MWh", ".3f"))


def summarize_storage(results: pd.DataFrame) -> pd.DataFrame:
    """Mean ± std over seeds per (set, method, alpha) of task loss, coverage, regret, etc."""
    if results.empty:
        return pd.DataFrame()
    df = results.copy()
    df["regret"] = df["task_loss"] - df["extra_perfect_foresight"]
    return summarize(df, STORAGE_METRICS, sort=True)


def format_storage_table(summary: pd.DataFrame) -> str:
    """Markdown table: task loss, perfect foresight, regret, coverage (mean ± std over seeds)."""
    return format_table(summary, STORAGE_COLUMNS).replace("| alpha |", "| α |", 1)


def plot_task_loss_vs_alpha(summary: pd.DataFrame, path: Path) -> None:
    """Task loss (mean ± std over seeds) against α, one line per (set, method)."""
    plt = pyplot()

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
    save_figure(fig, path)


def plot_coverage_vs_alpha(summary: pd.DataFrame, path: Path) -> bool:
    """Test coverage (mean ± std over seeds) against α for the methods that have a set — split
    conformal (ETO, E2E) and online recalibration (ETO online) — with the target 1 − α.
    Returns False (and writes nothing) when no row has a coverage."""
    rows = summary[summary["coverage_mean"].notna()] if "coverage_mean" in summary else summary[:0]
    if rows.empty:
        return False
    plt = pyplot()
    colors = {k: f"C{i}" for i, k in enumerate(SET_KINDS)}
    styles = {"eto": ("--", "s"), "eto_online": (":", "^"), "e2e": ("-", "o"),
              "e2e_online": (":", "o")}
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for (kind, method), g in rows.groupby(["set", "method"], sort=True):
        g = g.sort_values("alpha")
        ls, mk = styles.get(method, ("-.", "x"))
        ax.errorbar(g["alpha"], g["coverage_mean"], yerr=g["coverage_std"].fillna(0.0), ls=ls,
                    marker=mk, capsize=3, color=colors.get(kind), label=f"{method} {kind}")
    grid = np.linspace(float(rows["alpha"].min()), float(rows["alpha"].max()), 50)
    ax.plot(grid, 1 - grid, color="k", lw=0.8, label="target 1 − α")
    ax.set_xlabel("α (miscoverage)")
    ax.set_ylabel("test coverage")
    ax.set_title("PJM storage: coverage vs α (split conformal vs online)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path)
    return True


def write_storage_report(results: pd.DataFrame, table_path: Path, plot_path: Path) -> None:
    """Summary table (markdown + CSV beside it), the task-loss-vs-α plot and, beside it, the
    coverage-vs-α plot (``task_loss`` in the plot's name replaced by ``coverage``)."""
    summary = summarize_storage(results)
    tbro.io.atomic_write_text(table_path, format_storage_table(summary) + "\n")
    tbro.io.atomic_write_csv(table_path.with_suffix(".csv"), summary)
    if not summary.empty:
        plot_task_loss_vs_alpha(summary, plot_path)
        plot_coverage_vs_alpha(
            summary, plot_path.with_name(plot_path.name.replace("task_loss", "coverage")))
