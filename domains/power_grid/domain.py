"""``PowerGridDomain``: robust battery dispatch on a 3-phase LinDistFlow feeder, ETO vs NeuRO.

The NeuRO paper's Appendix G case study, with the modelling errors fixed (DESIGN 3 and 8). An LSTM
over the last K irregularly sampled hours of (humidity, sunlight, precipitation, price, dt) predicts
a set for the next T hourly prices (a box: centre + radius, or a PICNN sublevel set); conformal
calibration sizes it; the dispatch minimises the worst-case energy cost over the set. Prices are
standardised with training statistics (y = mu + sigma * u); the sets live in u-space. Reported
metrics are in physical units: prediction MSE in ($/MWh)^2 and task loss in $ per day.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import torch

import tbro
from tbro.io import atomic_write_text
from tbro.report import write_table
from tbro_domains.power_grid.data import (
    FEATURES,
    Standardiser,
    chronological_split,
    generate_series,
    make_windows,
)
from tbro_domains.power_grid.dispatch import DispatchModel
from tbro_domains.power_grid.feeder import Feeder, default_feeder
from tbro_domains.power_grid.model import IrregularLSTM

SET_KINDS = ("box", "picnn")


@dataclass(frozen=True)
class PowerGridConfig(tbro.SupervisedConfig):
    """Experiment settings (typed: an unknown key is an error).

    ``task_scale`` ($) divides the realised cost inside training and the core's ``task_loss``
    column, so that 0.8 * MSE (standardised) + 0.2 * task are of comparable size; the domain's own
    table reports dollars.
    """

    data_seed: int = 0
    """Seed of the synthetic weather and price series (the same for every training seed)."""
    n_days: int = 365
    """Days of hourly data generated."""
    history: int = 48
    """Observed hours (K) the LSTM reads before each forecast origin."""
    horizon: int = 24
    """Hourly prices (T) predicted and dispatched per day."""
    missing_rate: float = 0.1
    """Probability that an hour is missing from the observation record."""
    outage_rate: float = 0.01
    """Probability per hour that a multi-hour outage of the record starts."""
    split: tuple[float, ...] = (0.6, 0.15, 0.1, 0.15)
    """Chronological train / calibration / validation / test fractions."""
    hidden: int = 32
    """Hidden size of the LSTM backbone."""
    picnn_hidden: int = 16
    """Hidden width of the PICNN score."""
    picnn_layers: int = 2
    """Layers of the PICNN score."""
    reg: float = 100.0
    """Weight of the quadratic battery-power regulariser in the dispatch objective."""
    task_scale: float = 100.0
    """Dollars per unit of the training task loss (and of the ``task_loss`` column)."""
    feeder_json: str = ""
    """A feeder JSON file replacing the default 7-node feeder (empty: the default)."""
    plot_days: int = 7
    """Test days shown in the price-band plot."""

    set_kinds: ClassVar[tuple[str, ...]] = SET_KINDS

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.history < 2:
            raise ValueError(f"history must be >= 2, got {self.history}")
        if self.n_days < 30:
            raise ValueError(f"n_days must be >= 30, got {self.n_days}")
        if len(self.split) != 4:
            raise ValueError(f"split must have 4 fractions (train, cal, val, test), got {self.split}")
        if not self.task_scale > 0:
            raise ValueError(f"task_scale must be > 0, got {self.task_scale}")


class PowerGridDomain(tbro.SupervisedDomain):
    """Robust battery dispatch on a 3-phase LinDistFlow feeder (NeuRO Appendix G)."""

    name: ClassVar[str] = "power_grid"
    Config: ClassVar[type] = PowerGridConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {
        # < 5 min on 2 shared cores: one seed, both set families, every method and baseline,
        # short training
        "quick": {
            "seeds": (0,),
            "sets": ("box", "picnn"),
            "methods": ("eto", "nominal", "oracle", "e2e", "e2e_gvm"),
            "n_days": 365,
            "epochs": 25,
            "e2e_epochs": 2,
            "batch_size": 32,
            "patience": 5,
        },
        # paper scale: three years of hourly data (about 650 training days), three seeds;
        # about 35-45 min on one core
        "full": {
            "seeds": (0, 1, 2),
            "sets": ("box", "picnn"),
            "methods": ("eto", "nominal", "oracle", "e2e", "e2e_gvm"),
            "n_days": 1095,
            "epochs": 40,
            "e2e_epochs": 3,
            "batch_size": 64,
            "patience": 6,
        },
    }

    preset_docs: ClassVar[dict[str, str]] = {
        "quick": "the case study in minutes: one seed, both sets, every method, short training",
        "full": "the paper's scale: three years of data, three seeds (35-45 min on one core)",
    }

    def __init__(self, config: PowerGridConfig | None = None) -> None:
        super().__init__(config)
        c = self.config
        self.feeder: Feeder = Feeder.from_json(c.feeder_json) if c.feeder_json else default_feeder()
        self._splits: tbro.DataSplits | None = None
        self._models: dict[tuple[float, float], DispatchModel] = {}
        self._task: tbro.RobustTask | None = None
        self._references: dict[str, float] | None = None

    # ------------------------------------------------------------------------------------- data
    def data(self, seed: int = 0) -> tbro.DataSplits:
        """Chronological splits of the synthetic series (``config.data_seed``; the same for every
        training seed, so seeds vary only the networks). X standardised per feature, Y as
        standardised prices, both with training statistics only; ``info`` carries the price
        standardisation (``price_mean``, ``price_scale``) and each split's window ``origins``."""
        if self._splits is not None:
            return self._splits
        c = self.config
        series = generate_series(
            c.n_days, seed=c.data_seed, missing_rate=c.missing_rate, outage_rate=c.outage_rate
        )
        X, Y, origins = make_windows(series, history=c.history, horizon=c.horizon, stride=24)
        parts = chronological_split(len(X), tuple(c.split))  # type: ignore[arg-type]
        tr = parts[0]
        xs = Standardiser.fit(X[tr])
        mu, sd = float(Y[tr].mean()), float(Y[tr].std())

        def pack(sl: slice) -> tuple[torch.Tensor, torch.Tensor]:
            return (
                torch.tensor(xs(X[sl]), dtype=torch.float32),
                torch.tensor((Y[sl] - mu) / sd, dtype=torch.float32),
            )

        names = ("train", "cal", "val", "test")
        info = {"price_mean": mu, "price_scale": sd,
                "origins": {n: origins[p] for n, p in zip(names, parts, strict=True)}}
        self._splits = tbro.DataSplits(*(pack(p) for p in parts), info=info)
        return self._splits

    def _sp(self, splits: tbro.DataSplits | None) -> tbro.DataSplits:
        return self.data() if splits is None else splits

    def dispatch_model(self, splits: tbro.DataSplits | None = None) -> DispatchModel:
        """The dispatch problem's constant matrices for the price standardisation of ``splits``."""
        info = self._sp(splits).info
        key = (info["price_mean"], info["price_scale"])
        if key not in self._models:
            self._models[key] = DispatchModel(self.feeder, horizon=self.config.horizon,
                                              price_mean=key[0], price_scale=key[1],
                                              reg=self.config.reg)
        return self._models[key]

    @property
    def model(self) -> DispatchModel:
        """The dispatch model of this domain's data (the same for every seed)."""
        return self.dispatch_model()

    @property
    def price_mean(self) -> float:
        return float(self.data().info["price_mean"])

    @property
    def price_scale(self) -> float:
        return float(self.data().info["price_scale"])

    @property
    def origins(self) -> dict[str, np.ndarray]:
        return self.data().info["origins"]

    def to_price(self, y: torch.Tensor, splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """Standardised prices -> $/MWh."""
        info = self._sp(splits).info
        return info["price_mean"] + info["price_scale"] * y

    # ------------------------------------------------------------------------------------- model
    def make_predictor(self, set_kind: str,
                       splits: tbro.DataSplits | None = None) -> tbro.SetPredictor:
        c = self.config
        backbone = IrregularLSTM(len(FEATURES), hidden=c.hidden, dt_column=FEATURES.index("dt"))
        if set_kind == "box":
            return tbro.BoxPredictor(backbone, backbone.feat_dim, c.horizon)
        if set_kind == "picnn":
            info = self._sp(splits).info
            mu, sd = info["price_mean"], info["price_scale"]
            # physical price bounds keep the set compact: 0 <= y <= 10 * mean price
            return tbro.PICNNPredictor(
                backbone,
                backbone.feat_dim,
                c.horizon,
                hidden=c.picnn_hidden,
                n_layers=c.picnn_layers,
                lower=(0.0 - mu) / sd,
                upper=(10.0 * mu - mu) / sd,
            )
        raise ValueError(f"set_kind must be one of {list(SET_KINDS)}, got {set_kind!r}")

    def nominal(self, splits: tbro.DataSplits | None = None) -> tbro.NominalProblem:
        """The dispatch problem, prices in standardised units (the map is inside the problem)."""
        nominal = self.dispatch_model(splits).build()
        return tbro.NominalProblem(nominal.problem, uncertain=nominal.price,
                                   variables=[nominal.x_ch, nominal.x_dis])

    def task_loss(self, y: torch.Tensor, result: tbro.LayerResult, x: torch.Tensor | None = None,
                  splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """Realised cost of the dispatch under the true prices (standardised ``y``), in units of
        ``config.task_scale`` dollars (energy cost + the dispatch regulariser), shape (B,)."""
        return self.realised_cost_usd(y, result, splits) / self.config.task_scale

    def objective_value(self, result: tbro.LayerResult,
                        splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """The dispatch problem's value (robust: worst case over the set) in task-loss units."""
        return result.value * self.dispatch_model(splits).obj_scale / self.config.task_scale

    def realised_cost_usd(self, y: torch.Tensor, result: tbro.LayerResult,
                          splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """Realised cost in $ of ``result``'s dispatch under the true standardised prices ``y``."""
        model = self.dispatch_model(splits)
        y = torch.as_tensor(y)
        if y.shape[-1] != self.config.horizon:
            raise ValueError(
                f"y must have horizon {self.config.horizon} in its last dimension, got shape {tuple(y.shape)}"
            )
        if not bool(torch.isfinite(y).all()):
            raise ValueError("y (true prices) contains NaN or inf values")
        x_ch, x_dis = result.solution
        p_ch, p_dis = model.powers(x_ch, x_dis)
        prices = self.to_price(y.to(p_ch.dtype), splits)
        if prices.ndim == 1:
            prices, p_ch, p_dis = prices[None], p_ch[None], p_dis[None]
            return model.realised_cost(prices, p_ch, p_dis)[0]
        return model.realised_cost(prices, p_ch, p_dis)

    # ---------------------------------------------------------------------- conveniences
    def set_of(self, set_kind: str) -> tbro.UncertaintySet:
        """The predictor set of ``set_kind`` (built without touching torch's global RNG)."""
        with torch.random.fork_rng():
            return self.make_predictor(set_kind).make_set()

    def default_task(self) -> tbro.RobustTask:
        """The robust task of this domain's data (the same for every seed), built once."""
        if self._task is None:
            self._task = self.task(self.data())
        return self._task

    def layer(self, set_kind: str) -> tbro.RobustLayer:
        """The robust dispatch layer for ``set_kind`` (built once, then cached)."""
        return self.default_task().layer(self.set_of(set_kind))

    def decide(self, set_kind: str, set_params: tuple[torch.Tensor, ...],
               x: torch.Tensor | None = None) -> tbro.LayerResult:
        """Robust dispatch for a batch of sets in standardised price units.

        Box: ``(center (B, T), radius (B, T) >= 0)``; PICNN: ``(A, b)`` of the lifted polyhedron.
        """
        return self.default_task().decide(self.set_of(set_kind), set_params, x)

    # ------------------------------------------------------------------------------------- run
    def extra_metrics(self, set_kind, model, splits, alpha, task) -> dict[str, float]:
        """Test-split references in $ per day: idle batteries (no decision) and the
        perfect-foresight dispatch (the best any predictor could do); computed once."""
        if self._references is None:
            m = self.dispatch_model(splits)
            y = self.to_price(splits.test[1].to(torch.float64), splits)
            self._references = {
                "extra_idle_cost_usd": float(m.no_battery_cost(y).mean()),
                "extra_oracle_cost_usd": float(m.perfect_foresight_cost(y.numpy()).mean()),
            }
        return dict(self._references)

    def report(
        self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame, models: dict, splits: dict
    ) -> None:
        """Table 6 in physical units (CSV, JSON, markdown) and the band and dispatch plots."""
        from tbro_domains.power_grid.report import dispatch_plot, price_band_plot, table6

        table, md = table6(results, self.price_scale, self.config.task_scale)
        write_table(run_dir / "table6", table, md)
        # the CLI prints summary.md: put the physical-units table first, the core's table after it
        core = (run_dir / "summary.md").read_text() if (run_dir / "summary.md").exists() else ""
        atomic_write_text(
            run_dir / "summary.md",
            md + "\n\n(core summary, standardised MSE and task loss / task_scale)\n\n" + core,
        )
        seed = self.config.seeds[0]
        sp = splits.get(seed, self.data(seed))
        alpha = float(self.config.alphas[0])
        box_models = {k[2]: v for k, v in models.items() if k[1] == "box" and k[3] == alpha}
        if box_models:
            price_band_plot(self, box_models, sp, alpha, run_dir / "price_band.png")
            dispatch_plot(self, box_models, sp, alpha, run_dir / "dispatch.png")
