"""``PowerGridDomain``: robust battery dispatch on the IEEE 13-node feeder under uncertain prices
and net load, with real PJM data, PV from pvlib and every dispatch re-solved in OpenDSS.

The NeuRO paper's Appendix G case study, rebuilt where it could not show anything (issue 9): the
feeder is IEEE-13 with PV and three batteries placed so that voltage limits bind (over-voltage
from midday PV at light load, under-voltage at evening peaks); the uncertain data of a day are its
hourly price, feeder load factor and PV factor (``realdata``); the dispatch pays for the batteries'
energy and for voltage violations (``network_dispatch``); a predictor sees the previous days and
the day's temperature and predicts a *product* set: the price block (a box or a PICNN sublevel
set) times a box for the net-load block. Data seed = training seed: seed s trains on its own
chronological window of the six years (``realdata.chronological_windows``), so seeds vary the data
as well as the networks.

Every test-day dispatch is re-solved in OpenDSS (when ``opendssdirect`` is installed): the rows
report the realised voltage violations and the realised cost with the violation penalty from the
nonlinear flow next to the LinDistFlow figures used in training.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd
import torch

import tbro
from tbro_domains.power_grid.margins import load_margins
from tbro_domains.power_grid.model import DayAheadMLP
from tbro_domains.power_grid.network import Network, ieee13, lindistflow
from tbro_domains.power_grid.network_dispatch import NetworkDispatchModel
from tbro_domains.power_grid.realdata import (
    LOAD,
    PRICE,
    PV,
    DailyData,
    chronological_windows,
    fit_standardiser,
    load_daily,
    pv_factor_by_hour_of_year,
)

SET_KINDS = ("box", "picnn")


@dataclass(frozen=True)
class PowerGridConfig(tbro.SupervisedConfig):
    """Experiment settings (typed: an unknown key is an error)."""

    data_path: str = ""
    """PJM CSV (``storage_data.csv``); empty: ``$TBRO_PJM_DATA`` or ``../shared/data/pjm/``."""
    window_days: int = 730
    """Days in each seed's chronological window (train / cal / val / test by ``split``)."""
    split: tuple[float, ...] = (0.6, 0.15, 0.1, 0.15)
    """Chronological train / calibration / validation / test fractions of the window."""
    hidden: int = 64
    """Hidden width of the MLP backbone."""
    feat_dim: int = 32
    """Features the backbone hands to the set heads."""
    picnn_hidden: int = 16
    """Hidden width of the price block's PICNN score."""
    picnn_layers: int = 2
    """Layers of the PICNN score."""
    penalty: tuple[float, ...] = (50_000.0, 1_000.0)
    """$ per p.u.-hour of |V| below v_min / above v_max: the curtailment that would avoid it.

    IEEE-13's end buses move 0.04-0.09 p.u. per MW per phase (LinDistFlow), so one p.u.-hour
    takes 11-25 MWh: load shed at a value of lost load of $3,000/MWh (under-voltage) or PV
    curtailed at about $50/MWh (over-voltage); rounded to 50,000 and 1,000."""
    margins: str = "measured"
    """LP voltage margins: ``measured`` (per bus-phase, LinDistFlow vs OpenDSS over the PJM days,
    ``feeders/ieee13_margins.json``) or ``none``."""
    reg: float = 10.0
    """Weight ($ per p.u.²) of the quadratic regulariser on battery powers."""
    task_scale: float = 100.0
    """Dollars per unit of the training task loss (and of the core's ``task_loss`` column)."""
    opendss: bool = True
    """Re-solve every test-day dispatch in OpenDSS (skipped with a note if not installed)."""
    plot_days: int = 7
    """Test days shown in the band plot."""

    set_kinds: ClassVar[tuple[str, ...]] = SET_KINDS

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.window_days < 60:
            raise ValueError(f"window_days must be >= 60, got {self.window_days}")
        if len(self.split) != 4:
            raise ValueError(f"split must have 4 fractions (train, cal, val, test), got {self.split}")
        if self.margins not in ("measured", "none"):
            raise ValueError(f"margins must be 'measured' or 'none', got {self.margins!r}")
        if not self.task_scale > 0:
            raise ValueError(f"task_scale must be > 0, got {self.task_scale}")
        if len(self.penalty) != 2 or not all(p >= 0 for p in self.penalty):
            raise ValueError(f"penalty must be (under, over) >= 0, got {self.penalty}")


@functools.lru_cache(maxsize=4)
def _daily(path: str) -> DailyData:
    return load_daily(path or None)


class PowerGridDomain(tbro.SupervisedDomain):
    """Robust battery dispatch on IEEE-13 with uncertain price and net load (NeuRO Appendix G)."""

    name: ClassVar[str] = "power_grid"
    Config: ClassVar[type] = PowerGridConfig
    presets: ClassVar[dict[str, dict[str, Any]]] = {
        # < 5 min on 2 shared cores: one seed (= one data window of a year), both set families,
        # every method and baseline, short training
        "quick": {
            "seeds": (0,),
            "sets": ("box", "picnn"),
            "methods": ("eto", "nominal", "oracle", "e2e", "e2e_gvm"),
            "window_days": 365,
            "epochs": 60,
            "e2e_epochs": 3,
            "batch_size": 32,
            "patience": 8,
        },
        # three data windows of two years each, three α levels, plus ETO with its threshold
        # recalibrated online as test days arrive (the test periods are shifted in season);
        # a resumable benchmark
        "full": {
            "seeds": (0, 1, 2),
            "sets": ("box", "picnn"),
            "methods": ("eto", "eto_online", "nominal", "oracle", "e2e", "e2e_gvm"),
            "alphas": (0.05, 0.1, 0.2),
            "window_days": 730,
            "epochs": 100,
            "e2e_epochs": 10,
            "e2e_patience": 4,
            "batch_size": 32,
            "patience": 10,
        },
    }

    preset_docs: ClassVar[dict[str, str]] = {
        "quick": "the case study in minutes: one data window, both sets, every method, short training",
        "full": "three data windows x three alphas x both sets x every method (resumable benchmark)",
    }

    def __init__(self, config: PowerGridConfig | None = None) -> None:
        super().__init__(config)
        c = self.config
        self.network: Network = ieee13()
        self.flow = lindistflow(self.network)
        hi, lo = load_margins() if c.margins == "measured" else (0.0, 0.0)
        self.model = NetworkDispatchModel(self.network, self.flow,
                                          penalty=tuple(c.penalty),  # type: ignore[arg-type]
                                          margin_hi=hi, margin_lo=lo, reg=c.reg)
        self._splits: dict[int, tbro.DataSplits] = {}
        self._dss: Any = None
        self._dss_checked = False

    # ------------------------------------------------------------------------------------- data
    @property
    def daily(self) -> DailyData:
        """All days of the PJM file as (features, data) pairs."""
        return _daily(self.config.data_path)

    def data(self, seed: int = 0) -> tbro.DataSplits:
        """Seed ``seed``'s window, split chronologically; X standardised per feature and Y per
        block (price / load / PV) with training statistics; ``target_map`` maps back to physical
        units; ``info`` carries each split's day indices and dates."""
        if seed in self._splits:
            return self._splits[seed]
        c, d = self.config, self.daily
        idx = chronological_windows(d.n_days, c.window_days, tuple(c.split),  # type: ignore[arg-type]
                                    data_seed=int(seed))
        st = fit_standardiser(d, idx["train"])

        def pack(ix: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
            return (torch.tensor(st.x_std(d.X[ix]), dtype=torch.float32),
                    torch.tensor(st.y_to_u(d.Y[ix]), dtype=torch.float32))

        info = {"days": idx, "dates": {k: d.dates[v] for k, v in idx.items()},
                "y_shift": st.y_shift, "y_scale": st.y_scale}
        self._splits[seed] = tbro.DataSplits(*(pack(idx[k]) for k in ("train", "cal", "val", "test")),
                                             info=info, target_map=st.target_map())
        return self._splits[seed]

    def physical(self, y: torch.Tensor, splits: tbro.DataSplits) -> torch.Tensor:
        """Predictor units -> physical data ($/MWh, load factor, PV factor)."""
        m = splits.target_map
        return m.shift.to(y.dtype) + m.scale.to(y.dtype) * y

    # ------------------------------------------------------------------------------------- model
    def _price_bounds(self, splits: tbro.DataSplits) -> tuple[np.ndarray, np.ndarray]:
        """Known bounds of the data (physical): price in [min(0, train min), 5 × train max]."""
        y = self.physical(splits.train[1].double(), splits).numpy()
        lo = np.full(72, -np.inf)
        hi = np.full(72, np.inf)
        lo[PRICE] = min(0.0, float(y[:, PRICE].min()))
        hi[PRICE] = 5.0 * float(y[:, PRICE].max())
        return lo, hi

    def make_predictor(self, set_kind: str, splits: tbro.DataSplits | None = None) -> tbro.SetPredictor:
        """A product of three set heads on one MLP backbone: the price block (an additive box,
        or a PICNN sublevel set), then additive boxes for the load and the PV factors. Each box
        is clipped to bounds the data cannot leave (PV in [0, the TMY year's maximum for the
        hour] — so no PV uncertainty at night —, load and price as in :meth:`_price_bounds`)."""
        c = self.config
        splits = self.data() if splits is None else splits
        sh, sc = splits.info["y_shift"], splits.info["y_scale"]
        lo, hi = self._price_bounds(splits)
        backbone = DayAheadMLP(splits.train[0].shape[1], hidden=c.hidden, feat_dim=c.feat_dim)
        if set_kind == "box":
            price: tuple = (tbro.AdditiveBoxPredictor, 24,
                            {"lower": (lo[PRICE] - sh[PRICE]) / sc[PRICE],
                             "upper": (hi[PRICE] - sh[PRICE]) / sc[PRICE]})
        elif set_kind == "picnn":
            price = (tbro.PICNNPredictor, 24, {"hidden": c.picnn_hidden, "n_layers": c.picnn_layers,
                                               "lower": (lo[PRICE] - sh[PRICE]) / sc[PRICE],
                                               "upper": (hi[PRICE] - sh[PRICE]) / sc[PRICE]})
        else:
            raise ValueError(f"set_kind must be one of {list(SET_KINDS)}, got {set_kind!r}")
        load = (tbro.AdditiveBoxPredictor, 24, {"lower": (0.0 - sh[LOAD]) / sc[LOAD]})
        pv_max = pv_factor_by_hour_of_year().reshape(365, 24).max(0)
        pv = (tbro.AdditiveBoxPredictor, 24, {"lower": (0.0 - sh[PV]) / sc[PV],
                                              "upper": (pv_max - sh[PV]) / sc[PV]})
        return tbro.ProductPredictor.build(backbone, c.feat_dim, [price, load, pv])

    def nominal(self, splits: tbro.DataSplits | None = None) -> tbro.NominalProblem:
        """The day's dispatch problem; its uncertain parameter is the physical data (3T,)."""
        dp = self.model.build()
        splits = self.data() if splits is None else splits
        lo, hi = self._price_bounds(splits)
        lo, hi = np.where(np.isfinite(lo), lo, -1e6), np.where(np.isfinite(hi), hi, 1e6)
        return tbro.NominalProblem(dp.problem, uncertain=dp.data, variables=[dp.x_ch, dp.x_dis],
                                   bounds=(lo, hi))

    def _costs(self, y: torch.Tensor, result: tbro.LayerResult,
               splits: tbro.DataSplits) -> dict[str, torch.Tensor]:
        y = torch.as_tensor(y)
        if y.shape[-1] != self.model.n_data:
            raise ValueError(f"y must have {self.model.n_data} values in its last dimension, got "
                             f"shape {tuple(y.shape)}")
        if not bool(torch.isfinite(y).all()):
            raise ValueError("y (true data) contains NaN or inf values")
        x_ch, x_dis = result.solution
        p_ch, p_dis = self.model.powers(x_ch, x_dis)
        yp = self.physical(y.to(p_ch.dtype), splits)
        if yp.ndim == 1:
            return {k: v for k, v in self.model.realised_cost(yp[None], p_ch[None],
                                                              p_dis[None]).items()}
        return self.model.realised_cost(yp, p_ch, p_dis)

    def task_loss(self, y: torch.Tensor, result: tbro.LayerResult, x: torch.Tensor | None = None,
                  splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """Realised cost under the true data (LinDistFlow voltages): the batteries' energy bill
        + the violation penalty + the regulariser, in units of ``task_scale`` dollars (B,)."""
        splits = self.data() if splits is None else splits
        total = self._costs(y, result, splits)["total"]
        return (total if torch.as_tensor(y).ndim > 1 else total[0]) / self.config.task_scale

    def objective_value(self, result: tbro.LayerResult,
                        splits: tbro.DataSplits | None = None) -> torch.Tensor:
        """The dispatch problem's value (robust: the worst case over the set) in task-loss units."""
        return result.value * self.model.obj_scale / self.config.task_scale

    # ------------------------------------------------------------------------------- validation
    def opendss(self) -> Any:
        """The OpenDSS model of the feeder, or None (``opendss = false`` or not installed)."""
        if not self._dss_checked:
            self._dss_checked = True
            if self.config.opendss:
                try:
                    from tbro_domains.power_grid.opendss import OpenDSSFeeder
                    self._dss = OpenDSSFeeder(self.network)
                except ImportError:
                    self._dss = None
        return self._dss

    def nonlinear_voltages(self, y_phys: np.ndarray, p_ch: np.ndarray,
                           p_dis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """OpenDSS |V| (T, n_rows) and losses (T,) kW of one day's dispatch under data (3T,)."""
        dss = self.opendss()
        if dss is None:
            raise RuntimeError("OpenDSS is not available (pip install 'tbro[power_grid]')")
        _, load, pv = self.model.split(y_phys)
        flow = dss.solve_day(np.asarray(load, float), np.clip(np.asarray(pv, float), 0, None),
                             (np.asarray(p_dis) - np.asarray(p_ch)).T)
        return flow.v, flow.losses_kw

    def decision_metrics(self, y: torch.Tensor, result: tbro.LayerResult, x: torch.Tensor,
                         splits: tbro.DataSplits) -> dict[str, torch.Tensor]:
        """Per test day: energy bill, LinDistFlow violation (p.u.-h) and, re-solved in OpenDSS,
        the realised violation, realised cost (energy + penalty + regulariser) and losses."""
        costs = self._costs(y, result, splits)
        out = {"energy_usd": costs["energy"], "lin_violation_puh": costs["violation"],
               "cost_lin_usd": costs["total"]}
        if self.opendss() is None:
            return out
        x_ch, x_dis = result.solution
        p_ch, p_dis = (t.detach().double().numpy() for t in self.model.powers(x_ch, x_dis))
        yp = self.physical(torch.as_tensor(y).double(), splits).numpy()
        m = self.model
        rec: dict[str, list[float]] = {k: [] for k in ("under", "over", "cost", "loss", "err")}
        for i in range(len(yp)):
            v, losses = self.nonlinear_voltages(yp[i], p_ch[i], p_dis[i])
            under, over = (float(t[0]) for t in m.violations(torch.as_tensor(v)[None]))
            rec["under"].append(under)
            rec["over"].append(over)
            rec["cost"].append(float(costs["energy"][i] + costs["reg"][i])
                               + m.penalty_under * under + m.penalty_over * over)
            rec["loss"].append(float(losses.sum()) * m.dt)
            w = m.voltages_sq(torch.as_tensor(yp[i]), torch.as_tensor(p_ch[i]),
                              torch.as_tensor(p_dis[i])).clamp_min(0).sqrt().numpy()
            rec["err"].append(float(np.abs(w - v).max()))
        t = {k: torch.tensor(v, dtype=torch.float64) for k, v in rec.items()}
        out.update({"dss_violation_puh": t["under"] + t["over"], "dss_under_puh": t["under"],
                    "dss_over_puh": t["over"], "cost_usd": t["cost"], "dss_losses_kwh": t["loss"],
                    "lin_error_pu": t["err"]})
        return out

    # ------------------------------------------------------------------------------------- run
    def extra_metrics(self, set_kind, model, splits, alpha, task) -> dict[str, float]:
        """Test-split reference — idle batteries (no dispatch) by LinDistFlow and OpenDSS: the
        violations the feeder has on its own — and the point forecast's MSE per block in physical
        units (price in ($/MWh)²)."""
        key = ("idle", id(splits))
        if getattr(self, "_idle", (None,))[0] != key:
            yp = self.physical(splits.test[1].double(), splits).numpy()
            zeros = np.zeros((self.model.n_batteries, self.model.T))
            out = {"extra_idle_lin_violation_puh": float(self.model.violation_pu_h(
                self.model.voltages_sq(torch.as_tensor(yp), torch.as_tensor(zeros),
                                       torch.as_tensor(zeros)).clamp_min(0).sqrt()).mean())}
            if self.opendss() is not None:
                v = [self.nonlinear_voltages(y, zeros, zeros)[0] for y in yp]
                out["extra_idle_dss_violation_puh"] = float(self.model.violation_pu_h(
                    torch.as_tensor(np.stack(v))).mean())
            self._idle = (key, out)
        out = dict(self._idle[1])
        if model is not None:
            with torch.no_grad():
                pred = self.physical(model.point(splits.test[0]).double(), splits)
            truth = self.physical(splits.test[1].double(), splits)
            for name, sl in (("price", PRICE), ("load", LOAD), ("pv", PV)):
                out[f"extra_{name}_mse"] = float(((pred[:, sl] - truth[:, sl]) ** 2).mean())
        return out

    def report(self, run_dir: Path, results: pd.DataFrame, summary: pd.DataFrame, models: dict,
               splits: dict) -> None:
        """The case-study tables (physical units, paired per-day CIs) and plots."""
        from tbro_domains.power_grid.report import write_case_study

        write_case_study(self, run_dir, results, models, splits)


__all__ = ["PowerGridConfig", "PowerGridDomain", "SET_KINDS", "LOAD", "PV"]
