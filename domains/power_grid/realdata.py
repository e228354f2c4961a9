"""Real data for the power-grid case study: PJM prices and load by local day, PV from pvlib's TMY3.

The battery dispatch on the IEEE-13 feeder runs one local day (24 hours) at a time. The uncertain
data of day d are three hourly profiles, stacked into ``Y[d]`` (72 values, blocks in this order):

* ``price_00..23``  PJM day-ahead system energy price y_t ($/MWh);
* ``load_00..23``   feeder load factor l_t = PJM RTO load / ``load_reference_mw`` (feeder load =
  l_t x nominal feeder load);
* ``pv_00..23``     PV factor pi_t in [0, 1] (PV output = pi_t x PV AC nameplate).

Time base: local standard time UTC-5 all year (no DST). The PJM file is in UTC and the TMY3 file is in
local standard time, so both sit on the same hour grid, and a feeder day starts at 00:00 UTC-5.
Hour h of a day is the interval [h:00, h+1:00) (hour-starting labels, like the price hours).

Sources, and what is real about them:

* ``storage_data.csv`` (Donti et al. 2017; see ``/work/shared/data/pjm/README.md``), never copied into
  the project: code takes a path, default ``$TBRO_PJM_DATA`` or ``<repo>/../shared/data/pjm/
  storage_data.csv`` (the convention of ``domains.storage.data``). The "load" is PJM's RTO day-ahead
  load *forecast* column, used here as the realised system load shape scaled down to the feeder; it is
  the uncertain quantity, so the target day's value is never a feature. The ~40 missing DCA
  temperatures are interpolated in time (count in ``df.attrs["n_temp_filled"]``). Prices are not
  cleaned: the outliers above $500/MWh (Jan 2014 cold snap) and the lower price regime from
  2015-10-21 are real and stay.
* PV: the TMY3 of Greensboro NC (``723170TYA.CSV``, shipped in pvlib's package data) run through
  pvlib's models (see ``pv_factor_by_hour_of_year``). A TMY is a "typical" year stitched from months
  of 1980-2003, so it has no real year and no weather correlation with the PJM days: PV is aligned by
  calendar day of year only (Feb 29 reuses Feb 28). It gives the right diurnal/seasonal shape and a
  realistic cloudiness day to day, not the PV that ran on those PJM dates.

Features ``X[d]`` are known before day d (day-ahead setting): the previous two days' 72-value
profiles (price, load factor, PV factor), the day's own 24 DCA temperatures -- used as a perfect
day-ahead weather forecast, the convention of Donti et al. -- and the previous day's, and the calendar
(day-of-week one-hot, US federal holiday flag, day-of-year cos/sin). The first two local days only
provide lags.

Measured on the shipped file (``price_statistics``; definitions: *within-day s.d.* = mean over days of
the population s.d. of the day's 24 prices; *s.d. of daily mean* = population s.d. over days of the
day's mean price; *median spread* = median over days of max - min):

* UTC days (2190 days, the reference review's day): 9.97, 22.16, 26.05 $/MWh -- the review's
  10.0, 22.2 and 26 are reproduced;
* local UTC-5 days (2189 whole days, what ``load_pjm`` keeps): 9.76, 22.73, 25.89 $/MWh.

Load factor with the default reference (90th percentile of the hourly RTO load over the whole file,
113.49 GW): min 0.45, median 0.78, max 1.40 (5th-95th percentile 0.58-1.08). PV factor (inverter AC
nameplate = 1): annual capacity factor 0.189, max 1.00 (clipping at DC/AC 1.2 in 0.06 % of hours),
June-August midday max 0.92, zero at night. ``build_daily`` on the full file: 2187 target days
(2189 whole local days less the 2 lag days), ~0.03 s; the PV array takes ~0.5 s once (cached).

Observed quirk (not corrected here): ``temp_dca`` behaves like *local clock* time, not UTC -- its
mean diurnal peak is at file hour 14-15 and its minimum at 5-6, while load and price follow UTC
(load minimum at file hour 7-8, i.e. 2-3 am EST). After the UTC-5 shift the "day's temperature"
features therefore run about 5 h early (roughly local 19:00 of d-1 to 19:00 of d). They remain
day-ahead information, so nothing leaks; a model just sees the weather shifted.
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass
from datetime import timedelta, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from pandas.tseries.holiday import USFederalHolidayCalendar

from tbro.data import Standardizer

if TYPE_CHECKING:
    from tbro.data import AffineMap

T = 24
"""Hours per day."""
N_Y = 3 * T
"""Values per day in ``Y``: price, load factor and PV factor, 24 each."""
PRICE = slice(0, T)
LOAD = slice(T, 2 * T)
PV = slice(2 * T, 3 * T)
BLOCKS = {"price": PRICE, "load": LOAD, "pv": PV}
N_LAG_DAYS = 2
"""Previous days whose full profiles enter the features."""

LOCAL_TZ = timezone(timedelta(hours=-5), "UTC-05:00")
"""Local standard time of the feeder, of PJM's Eastern zone in winter and of the Greensboro TMY3."""
CSV_COLUMNS = ("datetime", "da_price", "load_forecast", "temp_dca")
ENV_VAR = "TBRO_PJM_DATA"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_RELATIVE = Path("..") / "shared" / "data" / "pjm" / "storage_data.csv"

LOAD_REFERENCE_QUANTILE = 0.9
"""Default load reference: this quantile of the whole series' hourly load (l = 1 is a high-load hour)."""

# PV system (fixed-tilt rooftop at Greensboro NC)
TMY_FILE = "723170TYA.CSV"
PV_TILT_DEG = 25.0
PV_AZIMUTH_DEG = 180.0
PV_SKY_MODEL = "perez"
PV_ALBEDO = 0.2  # the TMY3's albedo column is all zero
PV_TEMP_MODEL = "open_rack_glass_polymer"  # SAPM cell temperature, tilted rack on the roof
PV_GAMMA_PDC = -0.0037  # 1/degC
PV_DC_AC_RATIO = 1.2  # inverter loading ratio (PVWatts default)
PV_ETA_INV_NOM = 0.96
PV_LOSSES_PCT = 14.08  # pvlib.pvsystem.pvwatts_losses() defaults (soiling, wiring, availability, ...)


def default_data_path() -> Path:
    """``$TBRO_PJM_DATA`` if set, else ``<repo root>/../shared/data/pjm/storage_data.csv``."""
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else (REPO_ROOT / DEFAULT_RELATIVE).resolve()


def load_pjm(path: str | os.PathLike[str] | None = None) -> pd.DataFrame:
    """Hourly PJM frame indexed in local standard time (UTC-5), whole local days only.

    Columns: ``price`` ($/MWh), ``load_mw`` (RTO day-ahead load forecast), ``temp_f`` (DCA, degF;
    gaps interpolated in time). ``attrs``: ``path``, ``n_temp_filled``, ``n_hours_dropped`` (hours of
    the partial local days at the ends). ``path`` None: ``default_data_path()``.
    Raises FileNotFoundError / ValueError naming the path and the offending columns.
    """
    p = Path(path) if path is not None and str(path) != "" else default_data_path()
    if not p.is_file():
        raise FileNotFoundError(
            f"path: PJM data not found at {p}; pass the path of storage_data.csv (Donti et al. 2017, see "
            f"shared/data/pjm/README.md) or set ${ENV_VAR}"
        )
    raw = pd.read_csv(p)
    missing = [c for c in CSV_COLUMNS if c not in raw.columns]
    if missing:
        raise ValueError(f"{p}: missing column(s) {missing}; expected {list(CSV_COLUMNS)}, "
                         f"found {list(raw.columns)}")
    for col in ("da_price", "load_forecast"):
        n_bad = int(raw[col].isna().sum())
        if n_bad:
            raise ValueError(f"{p}: column {col} has {n_bad} missing value(s); "
                             f"prices and loads are not imputed")
    utc = pd.DatetimeIndex(pd.to_datetime(raw["datetime"])).tz_localize("UTC")
    df = pd.DataFrame(
        {"price": raw["da_price"].to_numpy(float), "load_mw": raw["load_forecast"].to_numpy(float),
         "temp_f": raw["temp_dca"].to_numpy(float)},
        index=utc.tz_convert(LOCAL_TZ),
    ).sort_index()
    df.index.name = "time_local"
    if len(df) < 2 or ((df.index[1:] - df.index[:-1]) != pd.Timedelta(hours=1)).any():
        raise ValueError(f"{p}: column datetime must be consecutive hours (no gaps or duplicates)")
    n_filled = int(df["temp_f"].isna().sum())
    df["temp_f"] = df["temp_f"].interpolate(method="time", limit_direction="both")
    if df["temp_f"].isna().any():
        raise ValueError(f"{p}: column temp_dca has no observed value to interpolate from")
    day = df.index.floor("D")
    counts = pd.Series(1, index=day).groupby(level=0).size()
    whole = counts.index[counts == T]
    keep = day.isin(whole)
    n_dropped = int((~keep).sum())
    df = df.loc[keep]
    if len(df) == 0:
        raise ValueError(f"{p}: no whole local (UTC-5) day in the file")
    df.attrs.update(path=str(p), n_temp_filled=n_filled, n_hours_dropped=n_dropped)
    return df


@functools.lru_cache(maxsize=1)
def pv_factor_by_hour_of_year() -> np.ndarray:
    """(8760,) PV AC output per unit of inverter AC nameplate, hour-starting local standard time.

    Fixed-tilt rooftop array at Greensboro NC (TMY3 ``723170TYA.CSV`` from pvlib's data), pvlib models:
    solar position at mid-hour (NREL SPA), POA irradiance by ``get_total_irradiance`` (tilt 25 deg,
    azimuth 180 deg, Perez sky model, albedo 0.2) with the physical IAM on the beam, SAPM cell
    temperature (glass/polymer module on a tilted, ventilated roof rack), ``pvwatts_dc`` (gamma_pdc
    -0.0037/degC) times 1 - 14.08 % system losses (``pvwatts_losses`` defaults), ``inverter.pvwatts``
    (nominal efficiency 0.96) with a DC/AC loading ratio of 1.2. 1.0 = inverter AC nameplate, so the
    factor is in [0, 1] (AC output per kW of DC peak = factor / 1.2).
    The TMY3 labels are hour-ending (01:00 ... 24:00 = the hour that just ended): each value is moved
    to its start (label - 1 h), so index 0 is Jan 1 00:00-01:00, matching the price hours. Cached.
    """
    import pvlib

    data = Path(pvlib.__file__).parent / "data" / TMY_FILE
    tmy, meta = pvlib.iotools.read_tmy3(data, coerce_year=2021)
    if len(tmy) != 8760:
        raise ValueError(f"{data}: expected 8760 hourly rows, got {len(tmy)}")
    mid = tmy.index - pd.Timedelta(minutes=30)  # centre of the hour each row integrates
    with warnings.catch_warnings():  # pvlib 0.16.1 calls pandas' deprecated .dayofyear
        warnings.filterwarnings("ignore", message=".*dayofyear is deprecated")
        sp = pvlib.solarposition.get_solarposition(mid, meta["latitude"], meta["longitude"],
                                                   altitude=meta["altitude"])
        dni_extra = pvlib.irradiance.get_extra_radiation(mid)
    airmass = pvlib.atmosphere.get_relative_airmass(sp["apparent_zenith"])
    poa = pvlib.irradiance.get_total_irradiance(
        PV_TILT_DEG, PV_AZIMUTH_DEG, sp["apparent_zenith"], sp["azimuth"],
        tmy["dni"].to_numpy(), tmy["ghi"].to_numpy(), tmy["dhi"].to_numpy(),
        dni_extra=dni_extra, airmass=airmass, albedo=PV_ALBEDO, model=PV_SKY_MODEL,
    )
    aoi = pvlib.irradiance.aoi(PV_TILT_DEG, PV_AZIMUTH_DEG, sp["apparent_zenith"], sp["azimuth"])
    poa_global = poa["poa_global"].fillna(0.0).clip(lower=0.0)
    effective = (poa["poa_direct"].fillna(0.0) * pvlib.iam.physical(aoi)
                 + poa["poa_diffuse"].fillna(0.0)).clip(lower=0.0)
    tp = pvlib.temperature.TEMPERATURE_MODEL_PARAMETERS["sapm"][PV_TEMP_MODEL]
    t_cell = pvlib.temperature.sapm_cell(poa_global.to_numpy(), tmy["temp_air"].to_numpy(),
                                         tmy["wind_speed"].to_numpy(), **tp)
    pdc0 = 1.0  # kW DC
    pdc = pvlib.pvsystem.pvwatts_dc(effective.to_numpy(), t_cell, pdc0, PV_GAMMA_PDC)
    pdc = np.asarray(pdc, float) * (1.0 - PV_LOSSES_PCT / 100.0)
    pac0 = pdc0 / PV_DC_AC_RATIO
    pac = pvlib.inverter.pvwatts(pdc, pac0 / PV_ETA_INV_NOM, eta_inv_nom=PV_ETA_INV_NOM)
    out = np.clip(np.nan_to_num(np.asarray(pac, float) / pac0), 0.0, 1.0)
    out.setflags(write=False)
    return out


#: the first year of the PJM file; year k after it rotates the TMY days of each month by 7k
TMY_ROTATION_BASE_YEAR = 2011


def tmy_day_index(dates: pd.DatetimeIndex | np.ndarray, rotate: bool = True) -> np.ndarray:
    """0-based day of a 365-day (TMY) year for each calendar date; Feb 29 maps to Feb 28.

    The TMY is one typical year, so without care every year of the PJM file would see the same PV
    on the same calendar day, and a test day's PV would be a training day's PV exactly one year
    before. ``rotate``: in year ``2011 + k`` the days of each month are rotated by ``7k`` (mod the
    month's length) — the same month (season) and the same day-to-day persistence within it, but
    a different typical day on each date of each year.
    """
    d = pd.DatetimeIndex(dates)
    month, dom = d.month.to_numpy(), d.day.to_numpy()
    dom = np.where((month == 2) & (dom == 29), 28, dom)
    if rotate:
        length = pd.to_datetime({"year": np.full(len(d), 2021), "month": month,
                                 "day": np.ones(len(d), int)}).dt.days_in_month.to_numpy()
        shift = 7 * (d.year.to_numpy() - TMY_ROTATION_BASE_YEAR)
        dom = (dom - 1 + shift) % length + 1
    ref = pd.to_datetime({"year": np.full(len(d), 2021), "month": month, "day": dom})
    return ref.dt.day_of_year.to_numpy() - 1


@dataclass(frozen=True)
class DailyData:
    """Per target day: features ``X`` (n_days, n_features) and uncertain data ``Y`` (n_days, 72).

    ``Y`` blocks: ``PRICE`` ($/MWh), ``LOAD`` (load factor), ``PV`` (PV factor). ``dates`` are the
    local (UTC-5) target days, ``day_of_year`` their calendar day of year (1..366).
    """

    X: np.ndarray
    Y: np.ndarray
    dates: np.ndarray  # datetime64[D]
    day_of_year: np.ndarray
    feature_names: tuple[str, ...]
    y_names: tuple[str, ...]
    load_reference_mw: float
    n_temp_filled: int

    @property
    def n_days(self) -> int:
        return int(self.Y.shape[0])


def daily_feature_names() -> tuple[str, ...]:
    """Names of the feature columns of ``build_daily``, in matrix order."""
    hrs = [f"{h:02d}" for h in range(T)]
    names: list[str] = []
    for lag in range(1, N_LAG_DAYS + 1):
        for block in BLOCKS:
            names += [f"{block}_lag{lag}_{h}" for h in hrs]
    names += [f"temp_{h}" for h in hrs] + [f"temp_lag1_{h}" for h in hrs]
    names += [f"dow_{i}" for i in range(7)] + ["holiday", "doy_cos", "doy_sin"]
    return tuple(names)


def y_names() -> tuple[str, ...]:
    """Names of the 72 ``Y`` columns."""
    return tuple(f"{b}_{h:02d}" for b in BLOCKS for h in range(T))


def build_daily(
    df: pd.DataFrame, pv_by_hour: np.ndarray, load_reference_mw: float | None = None
) -> DailyData:
    """Daily ``Y`` (price, load factor, PV factor) and day-ahead features ``X`` from ``load_pjm``'s frame.

    ``pv_by_hour``: (8760,) hour-starting factors (``pv_factor_by_hour_of_year()``), aligned to each
    date by ``tmy_day_index``. ``load_reference_mw`` None: the ``LOAD_REFERENCE_QUANTILE`` quantile of
    ``df.load_mw`` (the whole series -- a fixed unit, not a fitted statistic).
    """
    missing = [c for c in ("price", "load_mw", "temp_f") if c not in df.columns]
    if missing:
        raise ValueError(f"df: missing column(s) {missing}; expected price, load_mw, temp_f (see load_pjm)")
    pv = np.asarray(pv_by_hour, dtype=float)
    if pv.shape != (365 * T,) or not np.isfinite(pv).all():
        raise ValueError(f"pv_by_hour: need 8760 finite values, got shape {pv.shape}")
    if len(df) % T or len(df) < T * (N_LAG_DAYS + 1):
        raise ValueError(f"df: need whole days and at least {N_LAG_DAYS + 1} of them, got {len(df)} rows")
    idx = pd.DatetimeIndex(df.index)
    if (idx.hour.to_numpy().reshape(-1, T) != np.arange(T)).any():
        raise ValueError("df: index must be whole local days of hours 0..23 in order (use load_pjm)")
    days = idx[::T].normalize()
    if (np.diff(days.tz_localize(None).values).astype("timedelta64[D]").astype(int) != 1).any():
        raise ValueError("df: days must be consecutive (the lag features would be wrong)")
    if df[["price", "load_mw", "temp_f"]].isna().to_numpy().any():
        raise ValueError("df: NaN in price, load_mw or temp_f")
    if load_reference_mw is None:
        load_reference_mw = float(np.quantile(df["load_mw"].to_numpy(), LOAD_REFERENCE_QUANTILE))
    if not np.isfinite(load_reference_mw) or load_reference_mw <= 0:
        raise ValueError(f"load_reference_mw: must be a positive number, got {load_reference_mw}")

    price = df["price"].to_numpy(float).reshape(-1, T)
    load = df["load_mw"].to_numpy(float).reshape(-1, T) / load_reference_mw
    temp = df["temp_f"].to_numpy(float).reshape(-1, T)
    pv_days = pv.reshape(365, T)[tmy_day_index(days)]
    full = np.concatenate([price, load, pv_days], axis=1)  # (all days, 72)

    n = full.shape[0] - N_LAG_DAYS
    tgt = slice(N_LAG_DAYS, None)
    target_days = days[tgt]
    lags = [full[N_LAG_DAYS - lag : N_LAG_DAYS - lag + n] for lag in range(1, N_LAG_DAYS + 1)]
    dow = np.eye(7)[target_days.day_of_week.to_numpy()]
    naive = target_days.tz_localize(None)
    hol = USFederalHolidayCalendar().holidays(start=naive.min(), end=naive.max())
    holiday = naive.isin(hol).astype(float)[:, None]
    doy = target_days.day_of_year.to_numpy()
    angle = 2.0 * np.pi * doy / 365.25
    X = np.concatenate(
        [*lags, temp[tgt], temp[N_LAG_DAYS - 1 : N_LAG_DAYS - 1 + n], dow, holiday,
         np.cos(angle)[:, None], np.sin(angle)[:, None]],
        axis=1,
    )
    return DailyData(
        X=X, Y=full[tgt].copy(), dates=naive.values.astype("datetime64[D]"), day_of_year=doy,
        feature_names=daily_feature_names(), y_names=y_names(),
        load_reference_mw=float(load_reference_mw), n_temp_filled=int(df.attrs.get("n_temp_filled", 0)),
    )


def load_daily(
    path: str | os.PathLike[str] | None = None, load_reference_mw: float | None = None
) -> DailyData:
    """``build_daily(load_pjm(path), pv_factor_by_hour_of_year(), load_reference_mw)``."""
    return build_daily(load_pjm(path), pv_factor_by_hour_of_year(), load_reference_mw)


_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def chronological_windows(
    n_days_total: int,
    window_days: int,
    fractions: tuple[float, float, float, float] = (0.6, 0.15, 0.1, 0.15),
    data_seed: int = 0,
) -> dict[str, np.ndarray]:
    """Day indices of ``train``, ``cal``, ``val``, ``test``: one contiguous window, split in time order.

    Data seed s starts the window at ``round(frac(s * 0.618...) * (n_days_total - window_days))`` (a
    golden-ratio sequence: seed 0 starts at day 0, and any number of seeds spreads evenly over the
    years), so seeds vary the season and price regime of every split. Split sizes are
    ``round(cumsum(fractions) * window_days)`` differences; each must hold at least one day.
    """
    for name, v in (("n_days_total", n_days_total), ("window_days", window_days), ("data_seed", data_seed)):
        if not isinstance(v, int | np.integer) or isinstance(v, bool):
            raise ValueError(f"{name}: must be an integer, got {v!r}")
    if data_seed < 0:
        raise ValueError(f"data_seed: must be >= 0, got {data_seed}")
    if window_days < 4:
        raise ValueError(f"window_days: must be >= 4 (one day per split), got {window_days}")
    if window_days > n_days_total:
        raise ValueError(f"window_days: {window_days} does not fit in n_days_total={n_days_total}")
    fr = np.asarray(fractions, dtype=float)
    if fr.shape != (4,) or not np.isfinite(fr).all() or (fr <= 0).any() or abs(fr.sum() - 1.0) > 1e-9:
        raise ValueError(f"fractions: need 4 positive numbers summing to 1 (train, cal, val, test), "
                         f"got {fractions}")
    start = int(round(((data_seed * _GOLDEN) % 1.0) * (n_days_total - window_days)))
    edges = np.concatenate([[0], np.round(np.cumsum(fr) * window_days).astype(int)])
    edges[-1] = window_days
    if (np.diff(edges) < 1).any():
        raise ValueError(f"fractions: {fractions} leave an empty split in a window of {window_days} days")
    names = ("train", "cal", "val", "test")
    return {k: np.arange(start + edges[i], start + edges[i + 1]) for i, k in enumerate(names)}


@dataclass(frozen=True)
class Standardiser:
    """Training-day statistics: ``y = y_shift + y_scale * u`` (per-block scalars) and X per feature."""

    y_shift: np.ndarray  # (72,)
    y_scale: np.ndarray  # (72,), > 0
    x: Standardizer

    def y_to_u(self, y: np.ndarray) -> np.ndarray:
        return (np.asarray(y, float) - self.y_shift) / self.y_scale

    def u_to_y(self, u: np.ndarray) -> np.ndarray:
        return self.y_shift + self.y_scale * np.asarray(u, float)

    def x_std(self, X: np.ndarray) -> np.ndarray:
        return self.x.transform(X)

    def target_map(self) -> AffineMap:
        """The same map as a torch :class:`tbro.data.AffineMap` (for ``DataSplits.target_map``)."""
        from tbro.data import AffineMap

        return AffineMap(self.y_shift.copy(), self.y_scale.copy())


def fit_standardiser(data: DailyData, train_idx: np.ndarray) -> Standardiser:
    """Per-block (price / load / pv) scalar mean and s.d. of ``Y`` and per-feature X statistics,
    from the training days ``train_idx`` only (a constant block or feature gets scale 1)."""
    tr = np.asarray(train_idx)
    if tr.ndim != 1 or tr.size < 2:
        raise ValueError(f"train_idx: need a 1-D array of at least 2 day indices, got shape {tr.shape}")
    if tr.min() < 0 or tr.max() >= data.n_days:
        raise ValueError(f"train_idx: indices must lie in [0, {data.n_days}), got [{tr.min()}, {tr.max()}]")
    Ytr = data.Y[tr]
    shift, scale = np.empty(N_Y), np.empty(N_Y)
    for sl in BLOCKS.values():
        block = Ytr[:, sl]
        sd = float(block.std())
        shift[sl], scale[sl] = float(block.mean()), (sd if sd > 1e-12 else 1.0)
    return Standardiser(y_shift=shift, y_scale=scale, x=Standardizer.fit(data.X[tr]))


def price_statistics(price_by_day: np.ndarray) -> dict[str, float]:
    """Within-day s.d. (mean over days of the population s.d. of 24 prices), s.d. of the daily mean
    (population, over days) and the median daily spread (max - min), all $/MWh."""
    p = np.asarray(price_by_day, dtype=float)
    if p.ndim != 2 or p.shape[1] != T:
        raise ValueError(f"price_by_day: need shape (n_days, {T}), got {p.shape}")
    return {
        "within_day_sd": float(p.std(axis=1).mean()),
        "daily_mean_sd": float(p.mean(axis=1).std()),
        "median_spread": float(np.median(p.max(axis=1) - p.min(axis=1))),
    }
