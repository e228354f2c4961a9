"""PJM storage data: daily feature matrix, price targets, splits and leakage-free standardisation.

One sample per UTC day d (the file is in UTC, DST is not applied to the timestamps):

* x_d (101 values), in this column order:
  ``logp_prev_00..23``  natural log of day d-1's 24 day-ahead prices,
  ``load_00..23``       day d's 24 day-ahead load forecasts (MW),
  ``temp_prev_00..23``  day d-1's 24 temperatures (°F),
  ``temp_00..23``       day d's 24 temperatures (°F),
  ``weekend``, ``holiday`` (US federal holiday), ``dst`` (US Eastern DST in force at noon),
  ``doy_cos``, ``doy_sin`` (cos/sin of 2π·day-of-year/365.25);
* y_d (24 values): day d's 24 hourly day-ahead prices in $/MWh.

The first day of the file only provides the lags, so the data set has one day fewer than the file.

Missing values: only ``temp_dca`` has gaps in the shipped file (40 hours, at most 10 in a row). They
are filled by linear interpolation in time over the hourly series (a gap at either end takes the
nearest observed value); the number of filled hours is reported in ``StorageData.n_temp_filled``.
Missing prices or load forecasts are not imputed: they raise ``ValueError`` naming the column,
because any fill would invent targets. Non-positive prices also raise, because the features use
log-prices.

Standardisation statistics come from the training split only (``Standardizer.fit`` on the training
rows); calibration, validation and test rows are transformed with those statistics.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import datetime, time
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
from pandas.tseries.holiday import USFederalHolidayCalendar

from tbro.data import Standardizer

T = 24
N_FEATURES = 4 * T + 5
COLUMNS = ("datetime", "da_price", "load_forecast", "temp_dca")
ENV_VAR = "TBRO_PJM_DATA"
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_RELATIVE = Path("..") / "shared" / "data" / "pjm" / "storage_data.csv"


def feature_names() -> tuple[str, ...]:
    """Names of the 101 feature columns, in matrix order."""
    hours = [f"{h:02d}" for h in range(T)]
    names = [f"logp_prev_{h}" for h in hours] + [f"load_{h}" for h in hours]
    names += [f"temp_prev_{h}" for h in hours] + [f"temp_{h}" for h in hours]
    return tuple(names + ["weekend", "holiday", "dst", "doy_cos", "doy_sin"])


def default_data_path() -> Path:
    """``$TBRO_PJM_DATA`` if set, else ``<repo root>/../shared/data/pjm/storage_data.csv``."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    return (REPO_ROOT / DEFAULT_RELATIVE).resolve()


def resolve_data_path(data_path: str | os.PathLike[str] | None) -> Path:
    """Path to the CSV: the given one (relative: from the repo root), else the default.

    Raises FileNotFoundError naming ``data_path`` and the environment variable when it is absent.
    """
    if data_path is None or str(data_path) == "":
        path = default_data_path()
    else:
        path = Path(data_path)
        if not path.is_absolute() and not path.exists():
            path = (REPO_ROOT / path).resolve()
    if not path.is_file():
        raise FileNotFoundError(
            f"data_path: PJM storage data not found at {path}. Pass data_path / --data-path, "
            f"or set "
            f"${ENV_VAR}; the file is storage_data.csv of Donti et al. 2017 (see "
            f"shared/data/pjm/README.md)."
        )
    return path


@dataclass(frozen=True)
class StorageData:
    """Raw (unstandardised) daily features and prices."""

    X: np.ndarray  # (D, 101) float64
    Y: np.ndarray  # (D, 24) float64, $/MWh
    dates: np.ndarray  # (D,) datetime64[D], the target day
    feature_names: tuple[str, ...]
    n_temp_filled: int

    @property
    def n_days(self) -> int:
        return int(self.X.shape[0])


def _us_eastern_dst(days: pd.DatetimeIndex) -> np.ndarray:
    tz = ZoneInfo("America/New_York")
    out = [
        bool(datetime.combine(d.date(), time(12), tzinfo=tz).dst()) for d in days
    ]
    return np.asarray(out, dtype=np.float64)


def build_features(frame: pd.DataFrame) -> StorageData:
    """Daily features/targets from an hourly frame with the columns of ``storage_data.csv``."""
    missing = [c for c in COLUMNS if c not in frame.columns]
    if missing:
        raise ValueError(f"frame: missing column(s) {missing}; expected {list(COLUMNS)}")
    df = frame.loc[:, list(COLUMNS)].copy()
    df["datetime"] = pd.to_datetime(df["datetime"])
    df = df.sort_values("datetime").reset_index(drop=True)
    for col in ("da_price", "load_forecast"):
        n_bad = int(df[col].isna().sum())
        if n_bad:
            raise ValueError(f"{col}: {n_bad} missing value(s); prices and loads are not imputed")
    if (df["da_price"] <= 0).any():
        raise ValueError("da_price: non-positive prices found; the features use log-prices")
    n_filled = int(df["temp_dca"].isna().sum())
    df["temp_dca"] = df["temp_dca"].interpolate(method="linear", limit_direction="both")
    if df["temp_dca"].isna().any():
        raise ValueError("temp_dca: no observed temperature to interpolate from")

    day = df["datetime"].dt.floor("D")
    counts = day.value_counts()
    incomplete = counts[counts != T]
    if len(incomplete):
        raise ValueError(
            f"datetime: {len(incomplete)} day(s) without exactly {T} hourly rows, "
            f"first {incomplete.index.min().date()}"
        )
    days = pd.DatetimeIndex(np.sort(day.unique()))
    if len(days) < 2:
        raise ValueError("frame: need at least two whole days (one for the lags)")
    gaps = np.diff(days.values).astype("timedelta64[D]").astype(int)
    if (gaps != 1).any():
        raise ValueError("datetime: days are not consecutive; lag features would be wrong")
    hour = df["datetime"].dt.hour.to_numpy()
    order = np.lexsort((hour, day.to_numpy()))
    price = df["da_price"].to_numpy()[order].reshape(-1, T)
    load = df["load_forecast"].to_numpy()[order].reshape(-1, T)
    temp = df["temp_dca"].to_numpy()[order].reshape(-1, T)

    target_days = days[1:]
    weekend = (target_days.day_of_week >= 5).astype(np.float64)
    hol = USFederalHolidayCalendar().holidays(start=days.min(), end=days.max())
    holiday = target_days.isin(hol).astype(np.float64)
    dst = _us_eastern_dst(target_days)
    angle = 2.0 * np.pi * target_days.day_of_year.to_numpy() / 365.25
    X = np.concatenate(
        [
            np.log(price[:-1]),
            load[1:],
            temp[:-1],
            temp[1:],
            np.stack([weekend, holiday, dst, np.cos(angle), np.sin(angle)], axis=1),
        ],
        axis=1,
    )
    return StorageData(
        X=X.astype(np.float64),
        Y=price[1:].astype(np.float64),
        dates=target_days.values.astype("datetime64[D]"),
        feature_names=feature_names(),
        n_temp_filled=n_filled,
    )


def load_storage_data(data_path: str | os.PathLike[str] | None = None) -> StorageData:
    """Read ``storage_data.csv`` (see ``resolve_data_path``) and build the daily data set."""
    return build_features(pd.read_csv(resolve_data_path(data_path)))


@dataclass(frozen=True)
class SplitIndices:
    """Day indices (into ``StorageData``) of the four splits."""

    train: np.ndarray
    val: np.ndarray
    cal: np.ndarray
    test: np.ndarray


def split_indices(
    n_days: int,
    seed: int,
    n_train: int = 1400,
    n_cal: int = 351,
    n_val: int = 210,
    test_frac: float = 0.2,
    shuffle: bool = False,
    shuffle_seed: int | None = 100,
) -> SplitIndices:
    """The storage protocol's splits.

    Test: the last ``n_days - floor((1 - test_frac) n_days)`` days chronologically (438 of 2189), or
    of a permutation drawn with ``shuffle_seed`` when ``shuffle`` is set (no distribution shift):
    the same test days for every ``seed`` by default; ``shuffle_seed=None`` draws them with
    ``seed``, so the seed varies the test days too.
    The other days are permuted with ``seed`` and the first ``n_train`` become the training split,
    the next ``n_cal`` the calibration split. The validation split (early stopping) is carved out of
    the training split: its last ``n_val`` days after the permutation, so the model is fitted on
    ``n_train - n_val`` days and calibration is never used for model selection.
    """
    if not 0.0 < test_frac < 1.0:
        raise ValueError(f"test_frac: must be in (0, 1), got {test_frac}")
    for name, v in (("n_train", n_train), ("n_cal", n_cal)):
        if v < 1:
            raise ValueError(f"{name}: must be >= 1, got {v}")
    if not 0 <= n_val < n_train - 1:
        raise ValueError(f"n_val: must be in [0, n_train - 1), got {n_val} with n_train={n_train}")
    order = np.arange(n_days)
    if shuffle:
        test_seed = seed if shuffle_seed is None else shuffle_seed
        order = np.random.default_rng(test_seed).permutation(n_days)
    n_rest = int(np.floor((1.0 - test_frac) * n_days))
    rest, test = order[:n_rest], order[n_rest:]
    if n_train + n_cal > n_rest:
        raise ValueError(
            f"n_train + n_cal: {n_train} + {n_cal} exceeds the {n_rest} non-test days"
        )
    perm = rest[np.random.default_rng(seed).permutation(n_rest)]
    fit_end = n_train - n_val
    return SplitIndices(
        train=np.sort(perm[:fit_end]),
        val=np.sort(perm[fit_end:n_train]),
        cal=np.sort(perm[n_train : n_train + n_cal]),
        test=np.sort(test),
    )


@dataclass(frozen=True)
class StandardizedSplits:
    """Standardised (X, Y) arrays per split plus the train-only scalers that produced them."""

    train: tuple[np.ndarray, np.ndarray]
    val: tuple[np.ndarray, np.ndarray]
    cal: tuple[np.ndarray, np.ndarray]
    test: tuple[np.ndarray, np.ndarray]
    x_scaler: Standardizer
    y_scaler: Standardizer
    indices: SplitIndices


def standardize_splits(data: StorageData, idx: SplitIndices) -> StandardizedSplits:
    """Fit feature and price scalers on the training rows only and apply them to every split."""
    xs = Standardizer.fit(data.X[idx.train])
    ys = Standardizer.fit(data.Y[idx.train])

    def tr(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return xs.transform(data.X[rows]), ys.transform(data.Y[rows])

    return StandardizedSplits(
        train=tr(idx.train),
        val=tr(idx.val),
        cal=tr(idx.cal),
        test=tr(idx.test),
        x_scaler=xs,
        y_scaler=ys,
        indices=idx,
    )
