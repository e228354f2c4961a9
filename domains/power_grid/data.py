"""Seeded synthetic hourly weather and electricity prices, and forecasting windows built on them.

Weather (hourly): a persistent cloudiness process drives sunlight intensity (clear-sky diurnal and
seasonal shape times cloud attenuation), relative humidity and precipitation (wet spells when clouds
are thick). Prices ($/MWh) follow a demand curve (morning and evening peaks, seasonal heating and
cooling), are depressed by midday solar output, rise with humidity (cooling load) and rain, and
carry AR(1) noise plus occasional multi-hour spikes. Future cloudiness is persistent but random,
so the next day's prices are only partly predictable from the past (real uncertainty for the sets).

The observation record is irregular (random dropped hours and multi-hour outages), so each forecast
input is the last K *observed* hours with their time gaps dt, and the next T prices are the target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbro.data import Standardizer

#: per-step input features, in order
FEATURES = (
    "humidity",
    "sunlight",
    "precipitation",
    "price",
    "dt",
    "age",
    "hour_sin",
    "hour_cos",
    "season_sin",
    "season_cos",
)


@dataclass(frozen=True)
class WeatherPriceSeries:
    """Hourly series (length H) and the mask of hours that were observed."""

    hours: np.ndarray  # (H,) hours since the start
    humidity: np.ndarray  # (H,) percent
    sunlight: np.ndarray  # (H,) in [0, 1], fraction of peak clear-sky irradiance
    precipitation: np.ndarray  # (H,) mm/h
    price: np.ndarray  # (H,) $/MWh
    observed: np.ndarray  # (H,) bool

    def __len__(self) -> int:
        return int(self.hours.size)


def generate_series(
    n_days: int,
    seed: int,
    missing_rate: float = 0.1,
    outage_rate: float = 0.01,
    spike_rate: float = 0.004,
    start_day_of_year: int = 0,
) -> WeatherPriceSeries:
    """Generate ``n_days`` of hourly weather and prices; the same seed gives the same numbers."""
    if n_days < 1:
        raise ValueError(f"n_days must be >= 1, got {n_days}")
    for name, val in (
        ("missing_rate", missing_rate),
        ("outage_rate", outage_rate),
        ("spike_rate", spike_rate),
    ):
        if not 0 <= val < 1:
            raise ValueError(f"{name} must lie in [0, 1), got {val}")
    rng = np.random.default_rng(seed)
    H = 24 * n_days
    t = np.arange(H)
    hour = t % 24
    doy = (start_day_of_year + t / 24.0) % 365.0
    season = np.cos(2 * np.pi * (doy - 172) / 365.0)  # +1 midsummer, -1 midwinter

    # cloudiness: AR(1) on an hourly scale around a slowly varying daily level (persistent weather)
    daily = np.zeros(n_days)
    for d in range(1, n_days):
        daily[d] = 0.75 * daily[d - 1] + rng.normal(0.0, 0.9)
    latent = np.repeat(daily, 24)
    hourly = np.zeros(H)
    for k in range(1, H):
        hourly[k] = 0.9 * hourly[k - 1] + rng.normal(0.0, 0.35)
    cloud = 1.0 / (1.0 + np.exp(-(latent + hourly - 0.3 * season)))

    elevation = np.clip(np.sin(np.pi * (hour - 6.0) / 12.0), 0.0, None)
    clear = elevation * (0.75 + 0.25 * season)
    sunlight = clear * (1.0 - 0.8 * cloud**1.5)

    humidity = 55.0 + 30.0 * cloud - 12.0 * elevation + 5.0 * season + rng.normal(0, 3.0, H)
    humidity = np.clip(humidity, 5.0, 100.0)

    wet = cloud > 0.78
    precipitation = np.where(wet, rng.gamma(1.5, 1.0, H) * 12.0 * (cloud - 0.78), 0.0)

    demand = (
        1.0
        + 0.25 * np.exp(-0.5 * ((hour - 8.0) / 1.8) ** 2)
        + 0.45 * np.exp(-0.5 * ((hour - 19.0) / 2.2) ** 2)
        - 0.25 * (hour < 6)
        + 0.12 * np.abs(season)
    )
    noise = np.zeros(H)
    for k in range(1, H):
        noise[k] = 0.8 * noise[k - 1] + rng.normal(0.0, 4.5)
    price = (
        45.0 * demand
        - 30.0 * sunlight
        + 0.4 * (humidity - 60.0) * (season > 0)
        + 2.0 * precipitation
        + noise
    )
    spikes = np.zeros(H)
    for k in np.nonzero(rng.random(H) < spike_rate)[0]:
        length = int(rng.integers(1, 4))
        spikes[k : k + length] += rng.exponential(40.0)
    price = price + spikes
    price = np.where(price < 5.0, 5.0 * np.exp((price - 5.0) / 5.0), price)  # soft floor > 0

    observed = rng.random(H) >= missing_rate
    for k in np.nonzero(rng.random(H) < outage_rate)[0]:
        observed[k : k + int(rng.integers(2, 9))] = False
    return WeatherPriceSeries(
        hours=t.astype(float),
        humidity=humidity,
        sunlight=sunlight,
        precipitation=precipitation,
        price=price,
        observed=observed,
    )


def make_windows(
    series: WeatherPriceSeries,
    history: int,
    horizon: int = 24,
    stride: int = 24,
    first_origin: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forecast samples: inputs (N, K, F), the last ``history`` observed hours before each origin;
    targets (N, T) the next ``horizon`` true prices, and the origins (N,) (hour index).

    Origins are every ``stride`` hours (default: midnight, day-ahead dispatch). Features follow
    :data:`FEATURES`; dt is the gap to the previous observation, age the gap to the origin (hours).
    """
    if history < 1:
        raise ValueError(f"history must be >= 1, got {history}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    obs = np.nonzero(series.observed)[0]
    if obs.size <= history:
        raise ValueError(f"history: only {obs.size} observed hours, need more than {history}")
    H = len(series)
    start = (
        first_origin
        if first_origin is not None
        else int(np.ceil((obs[history] + 1) / stride) * stride)
    )
    xs, ys, origins = [], [], []
    for origin in range(start, H - horizon + 1, stride):
        k = np.searchsorted(obs, origin)  # observations strictly before the origin
        if k < history + 1:
            continue
        idx = obs[k - history : k]
        prev = obs[k - history - 1 : k - 1]
        hour = idx % 24
        doy = (idx / 24.0) % 365.0
        feats = np.stack(
            [
                series.humidity[idx],
                series.sunlight[idx],
                series.precipitation[idx],
                series.price[idx],
                (idx - prev).astype(float),
                (origin - idx).astype(float),
                np.sin(2 * np.pi * hour / 24),
                np.cos(2 * np.pi * hour / 24),
                np.sin(2 * np.pi * doy / 365),
                np.cos(2 * np.pi * doy / 365),
            ],
            axis=-1,
        )
        xs.append(feats)
        ys.append(series.price[origin : origin + horizon])
        origins.append(origin)
    if not xs:
        raise ValueError("no forecast windows: the series is too short for history + horizon")
    return np.stack(xs), np.stack(ys), np.asarray(origins)


def chronological_split(
    n: int, fractions: tuple[float, float, float, float]
) -> tuple[slice, slice, slice, slice]:
    """Consecutive train / calibration / validation / test index ranges (no shuffling)."""
    f = np.asarray(fractions, float)
    if f.shape != (4,) or np.any(f <= 0) or not np.isclose(f.sum(), 1.0):
        raise ValueError(f"fractions must be 4 positive numbers summing to 1, got {fractions}")
    cuts = np.round(np.cumsum(f) * n).astype(int)
    cuts[-1] = n
    bounds = [0, *cuts.tolist()]
    if min(b - a for a, b in zip(bounds[:-1], bounds[1:], strict=True)) < 1:
        raise ValueError(f"fractions: {n} samples are too few for a non-empty split {fractions}")
    return tuple(slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True))  # type: ignore


Standardiser = Standardizer  # the core's training-statistics scaler (tbro.data)
