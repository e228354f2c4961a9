"""Real PJM + pvlib data for the power-grid case study: alignment, no look-ahead, splits, statistics."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tbro_domains.power_grid import realdata as rd

REPO = Path(__file__).resolve().parents[3]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"
needs_pjm = pytest.mark.skipif(
    not DATA.is_file(), reason=f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)"
)


@pytest.fixture(scope="module")
def pjm() -> pd.DataFrame:
    if not DATA.is_file():
        pytest.skip(f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)")
    return rd.load_pjm(DATA)


@pytest.fixture(scope="module")
def pv() -> np.ndarray:
    pytest.importorskip("pvlib")
    return rd.pv_factor_by_hour_of_year()


@pytest.fixture(scope="module")
def daily(pjm, pv) -> rd.DailyData:
    return rd.build_daily(pjm, pv)


# ---------------------------------------------------------------- PJM loading and alignment


@needs_pjm
def test_load_pjm_local_days_and_hand_checked_row(pjm):
    assert list(pjm.columns) == ["price", "load_mw", "temp_f"]
    assert str(pjm.index.tz) == "UTC-05:00"
    assert len(pjm) % 24 == 0 and (pjm.index.hour.to_numpy().reshape(-1, 24) == np.arange(24)).all()
    assert not pjm.isna().to_numpy().any()
    assert pjm.attrs["n_temp_filled"] == 40 and pjm.attrs["n_hours_dropped"] == 24
    # first whole local day starts at 00:00 UTC-5 = 05:00 UTC
    # (CSV row "2011-01-03 05:00:00,36.30,74267.0,28.9")
    assert pjm.index[0] == pd.Timestamp("2011-01-03 00:00", tz="UTC-05:00")
    assert pjm.index[-1] == pd.Timestamp("2016-12-30 23:00", tz="UTC-05:00")
    assert pjm["price"].iloc[0] == 36.30 and pjm["load_mw"].iloc[0] == 74267.0
    # a mid-file row read straight from the CSV: 2014-07-15 17:00 UTC is 12:00 local
    with open(DATA, newline="") as f:
        row = next(r for r in csv.DictReader(f) if r["datetime"] == "2014-07-15 17:00:00")
    got = pjm.loc[pd.Timestamp("2014-07-15 12:00", tz="UTC-05:00")]
    assert got["price"] == float(row["da_price"]) == 51.40
    assert got["load_mw"] == float(row["load_forecast"])


def test_load_pjm_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.csv"):
        rd.load_pjm(tmp_path / "nowhere.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("datetime,price,load\n2011-01-03 00:00:00,1,2\n")
    with pytest.raises(ValueError, match=r"bad\.csv.*da_price.*found \['datetime', 'price', 'load'\]"):
        rd.load_pjm(bad)
    gap = tmp_path / "gap.csv"
    hours = pd.date_range("2011-01-01", periods=72, freq="h").delete(30)
    pd.DataFrame({"datetime": hours, "da_price": 30.0, "load_forecast": 9e4, "temp_dca": 40.0}).to_csv(
        gap, index=False
    )
    with pytest.raises(ValueError, match="consecutive hours"):
        rd.load_pjm(gap)


# ---------------------------------------------------------------- PV


def test_pv_factor_range_night_and_capacity_factor(pv):
    assert pv.shape == (8760,) and np.isfinite(pv).all()
    assert pv.min() >= 0.0 and pv.max() <= 1.0
    days = pv.reshape(365, 24)
    assert (days[:, list(range(0, 4)) + list(range(21, 24))] == 0).all()  # night, UTC-5 hour-starting
    assert 0.12 <= pv.mean() <= 0.25  # NC rooftop, AC capacity factor (measured 0.189)
    summer_noon = days[151:243, 10:15].max()  # June-August, 10:00-15:00
    assert 0.88 <= summer_noon <= 1.0
    # hour-starting: solar noon (~12:20 local standard time at -79.95 deg) -> the peak hour is 12:00-13:00
    assert int(np.argmax(days.mean(axis=0))) == 12
    assert rd.pv_factor_by_hour_of_year() is pv  # cached


def test_tmy_day_index_handles_feb_29():
    d = pd.to_datetime(["2012-01-01", "2012-02-28", "2012-02-29", "2012-03-01", "2012-12-31", "2011-12-31"])
    assert rd.tmy_day_index(d, rotate=False).tolist() == [0, 58, 58, 59, 364, 364]


def test_tmy_days_rotate_within_the_month_from_year_to_year():
    d = pd.to_datetime(["2011-03-05", "2012-03-05", "2013-03-30", "2014-02-25", "2012-02-29"])
    # 2011: as is; 2012: +7 days; 2013: +14 (mod 31: Mar 30 -> Mar 13); 2014: Feb 25 + 21 -> Feb 18;
    # 2012-02-29 -> Feb 28 + 7 -> Feb 7
    assert rd.tmy_day_index(d).tolist() == [63, 70, 71, 48, 37]
    days = pd.date_range("2011-01-01", "2016-12-31", freq="D")
    idx = rd.tmy_day_index(days)
    ref = rd.tmy_day_index(days, rotate=False)
    month = lambda i: pd.Timestamp("2021-01-01") + pd.Timedelta(days=int(i))  # noqa: E731
    assert all(month(a).month == month(b).month for a, b in zip(idx[::97], ref[::97], strict=True))
    same = pd.DataFrame({"date": days, "tmy": idx})
    year = same.date.dt.year
    assert (same[year == 2011].tmy.to_numpy() != same[year == 2012].tmy.to_numpy()[:365]).mean() > 0.9


# ---------------------------------------------------------------- daily data


@needs_pjm
def test_daily_shapes_alignment_and_no_nan(daily, pjm, pv):
    n = len(pjm) // 24 - rd.N_LAG_DAYS
    assert daily.n_days == n == 2187
    assert daily.Y.shape == (n, 72) and daily.X.shape == (n, len(daily.feature_names)) == (n, 202)
    assert len(daily.y_names) == 72 and daily.y_names[24] == "load_00"
    assert np.isfinite(daily.X).all() and np.isfinite(daily.Y).all()
    assert daily.dates[0] == np.datetime64("2011-01-05") and daily.dates[-1] == np.datetime64("2016-12-30")
    assert (np.diff(daily.dates).astype(int) == 1).all()
    # hour 0 of local day d is 00:00 UTC-5
    i = int(np.nonzero(daily.dates == np.datetime64("2014-07-15"))[0][0])
    day = pjm.loc["2014-07-15"]
    assert np.array_equal(daily.Y[i, rd.PRICE], day["price"].to_numpy())
    assert daily.Y[i, rd.PRICE][12] == 51.40
    assert np.allclose(daily.Y[i, rd.LOAD], day["load_mw"].to_numpy() / daily.load_reference_mw)
    # Jul 15 = day 196; in 2014 (k = 3) the July days rotate by 21: Jul 15 -> TMY Jul 5 (index 185)
    assert np.array_equal(daily.Y[i, rd.PV], pv.reshape(365, 24)[185])
    assert daily.day_of_year[i] == 196
    # lag and temperature features point at the right days
    names = list(daily.feature_names)
    assert np.array_equal(daily.X[i, names.index("price_lag1_00") :][:24], daily.Y[i - 1, rd.PRICE])
    assert np.array_equal(daily.X[i, names.index("pv_lag2_00") :][:24], daily.Y[i - 2, rd.PV])
    assert np.array_equal(daily.X[i, names.index("temp_00") :][:24], day["temp_f"].to_numpy())
    assert daily.X[i, names.index("dow_1")] == 1.0  # 2014-07-15 was a Tuesday
    j = int(np.nonzero(daily.dates == np.datetime64("2014-07-04"))[0][0])
    assert daily.X[j, names.index("holiday")] == 1.0 and daily.X[i, names.index("holiday")] == 0.0


@needs_pjm
def test_load_factor_range(daily):
    lf = daily.Y[:, rd.LOAD]
    assert daily.load_reference_mw == pytest.approx(113490.0)
    assert np.quantile(lf, 0.05) > 0.5 and np.quantile(lf, 0.95) < 1.1
    assert lf.min() == pytest.approx(0.453, abs=1e-3) and lf.max() == pytest.approx(1.399, abs=1e-3)
    other = rd.build_daily(
        rd.load_pjm(DATA).iloc[: 24 * 10], rd.pv_factor_by_hour_of_year(), load_reference_mw=1e5
    )
    assert other.load_reference_mw == 1e5


@needs_pjm
def test_features_use_only_the_past(pjm, pv, daily):
    d = 500
    rows = slice(24 * (d + rd.N_LAG_DAYS), 24 * (d + rd.N_LAG_DAYS + 1))  # target day d in the frame
    df2 = pjm.copy()
    df2.iloc[rows, df2.columns.get_loc("price")] += 100.0
    df2.iloc[rows, df2.columns.get_loc("load_mw")] *= 1.3
    pv2 = pv.copy()
    pv2.reshape(365, 24)[rd.tmy_day_index(daily.dates[d : d + 1])[0], 12] += 0.05
    b = rd.build_daily(df2, pv2, load_reference_mw=daily.load_reference_mw)
    assert not np.allclose(b.Y[d], daily.Y[d])
    # PV repeats by day of year, so the check stays within a year of d
    assert np.array_equal(b.X[d - 300 : d + 1], daily.X[d - 300 : d + 1])
    assert not np.allclose(b.X[d + 1], daily.X[d + 1]) and not np.allclose(b.X[d + 2], daily.X[d + 2])
    assert np.array_equal(b.X[d + 3 : d + 300], daily.X[d + 3 : d + 300])  # before the same day next year


@needs_pjm
def test_build_daily_errors(pjm, pv):
    with pytest.raises(ValueError, match="pv_by_hour"):
        rd.build_daily(pjm, pv[:100])
    with pytest.raises(ValueError, match="missing column"):
        rd.build_daily(pjm.drop(columns="temp_f"), pv)
    with pytest.raises(ValueError, match="whole days"):
        rd.build_daily(pjm.iloc[:-3], pv)
    with pytest.raises(ValueError, match="consecutive"):
        rd.build_daily(pjm.drop(pjm.index[24 * 5 : 24 * 6]), pv)
    with pytest.raises(ValueError, match="load_reference_mw"):
        rd.build_daily(pjm, pv, load_reference_mw=-1.0)


# ---------------------------------------------------------------- statistics


@needs_pjm
def test_price_statistics_reproduce_the_review():
    raw = pd.read_csv(DATA)
    utc = rd.price_statistics(raw["da_price"].to_numpy().reshape(-1, 24))  # 2190 UTC days
    assert utc["within_day_sd"] == pytest.approx(9.968, abs=0.01)  # review: 10.0
    assert utc["daily_mean_sd"] == pytest.approx(22.159, abs=0.01)  # review: 22.2
    assert utc["median_spread"] == pytest.approx(26.05, abs=0.01)  # review: 26


@needs_pjm
def test_price_statistics_on_local_days(pjm):
    loc = rd.price_statistics(pjm["price"].to_numpy().reshape(-1, 24))  # 2189 UTC-5 days
    assert loc["within_day_sd"] == pytest.approx(9.765, abs=0.01)
    assert loc["daily_mean_sd"] == pytest.approx(22.734, abs=0.01)
    assert loc["median_spread"] == pytest.approx(25.89, abs=0.01)
    with pytest.raises(ValueError, match="price_by_day"):
        rd.price_statistics(np.ones((3, 23)))


# ---------------------------------------------------------------- splits and standardisation


def test_windows_disjoint_chronological_and_seeded():
    w = rd.chronological_windows(2187, 730, data_seed=0)
    assert list(w) == ["train", "cal", "val", "test"]
    allidx = np.concatenate(list(w.values()))
    assert np.array_equal(allidx, np.arange(allidx[0], allidx[0] + 730))  # contiguous, ordered, disjoint
    assert [len(v) for v in w.values()] == [438, 110, 72, 110]
    assert w["train"][0] == 0
    starts = [rd.chronological_windows(2187, 730, data_seed=s)["train"][0] for s in range(5)]
    assert len(set(starts)) == 5 and max(starts) + 730 <= 2187 and max(starts) > 1000
    again = rd.chronological_windows(2187, 730, data_seed=3)
    for k, v in rd.chronological_windows(2187, 730, data_seed=3).items():
        assert np.array_equal(v, again[k])


def test_windows_bad_arguments():
    with pytest.raises(ValueError, match="window_days"):
        rd.chronological_windows(100, 200)
    with pytest.raises(ValueError, match="window_days"):
        rd.chronological_windows(100, 3)
    with pytest.raises(ValueError, match="data_seed"):
        rd.chronological_windows(100, 50, data_seed=-1)
    with pytest.raises(ValueError, match="data_seed"):
        rd.chronological_windows(100, 50, data_seed=1.5)
    with pytest.raises(ValueError, match="fractions"):
        rd.chronological_windows(100, 50, fractions=(0.5, 0.2, 0.2, 0.2))
    with pytest.raises(ValueError, match="fractions"):
        rd.chronological_windows(100, 10, fractions=(0.97, 0.01, 0.01, 0.01))
    with pytest.raises(ValueError, match="n_days_total"):
        rd.chronological_windows("100", 50)


def _toy_daily(rng: np.random.Generator, n: int = 40) -> rd.DailyData:
    X = rng.normal(size=(n, 5))
    X[:, 2] = 7.0  # constant feature
    Y = np.concatenate([rng.normal(40, 10, (n, 24)), rng.uniform(0.5, 1.1, (n, 24)),
                        rng.uniform(0, 1, (n, 24))], axis=1)
    return rd.DailyData(X=X, Y=Y, dates=np.arange(n).astype("datetime64[D]"), day_of_year=np.arange(n) + 1,
                        feature_names=tuple("abcde"), y_names=rd.y_names(), load_reference_mw=1.0,
                        n_temp_filled=0)


def test_standardiser_uses_training_days_only():
    data = _toy_daily(np.random.default_rng(0))
    w = rd.chronological_windows(data.n_days, 40)
    s = rd.fit_standardiser(data, w["train"])
    assert s.y_shift.shape == s.y_scale.shape == (72,) and (s.y_scale > 0).all()
    for sl in (rd.PRICE, rd.LOAD, rd.PV):  # one scalar per block, from the training rows
        assert np.ptp(s.y_shift[sl]) == 0 and np.ptp(s.y_scale[sl]) == 0
        assert s.y_shift[sl][0] == pytest.approx(data.Y[w["train"]][:, sl].mean())
    assert s.x.std[2] == 1.0 and np.allclose(s.x_std(data.X)[:, 2], 0.0)
    assert np.allclose(s.u_to_y(s.y_to_u(data.Y)), data.Y)
    Y2, X2 = data.Y.copy(), data.X.copy()
    Y2[w["test"][0]] += 1e3
    X2[w["cal"][0]] -= 1e3
    s2 = rd.fit_standardiser(dataclasses.replace(data, Y=Y2, X=X2), w["train"])
    assert np.array_equal(s.y_shift, s2.y_shift) and np.array_equal(s.y_scale, s2.y_scale)
    assert np.array_equal(s.x.mean, s2.x.mean) and np.array_equal(s.x.std, s2.x.std)
    tm = s.target_map()
    assert np.allclose(tm.shift.numpy(), s.y_shift) and np.allclose(tm.scale.numpy(), s.y_scale)
    with pytest.raises(ValueError, match="train_idx"):
        rd.fit_standardiser(data, np.array([0]))
    with pytest.raises(ValueError, match="train_idx"):
        rd.fit_standardiser(data, np.array([0, 99]))


@needs_pjm
def test_standardiser_on_real_windows(daily):
    for seed in range(3):
        w = rd.chronological_windows(daily.n_days, 730, data_seed=seed)
        s = rd.fit_standardiser(daily, w["train"])
        u = s.y_to_u(daily.Y[w["train"]])
        assert abs(u.mean()) < 1e-9 and (s.y_scale > 0).all()
        assert np.isfinite(s.x_std(daily.X[w["test"]])).all()
