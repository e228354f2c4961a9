"""Storage loader: feature layout, missing values, splits and leakage-free standardisation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tbro_domains.storage.data import (
    N_FEATURES,
    Standardizer,
    build_features,
    load_storage_data,
    split_indices,
    standardize_splits,
)

REPO = Path(__file__).resolve().parents[3]
DATA = REPO / ".." / "shared" / "data" / "pjm" / "storage_data.csv"


def _frame(n_days: int = 4, start: str = "2016-07-01") -> pd.DataFrame:
    rng = np.random.default_rng(0)
    t = pd.date_range(start, periods=24 * n_days, freq="h")
    return pd.DataFrame(
        {
            "datetime": t.strftime("%Y-%m-%d %H:%M:%S"),
            "da_price": rng.uniform(10, 60, len(t)),
            "load_forecast": rng.uniform(7e4, 1e5, len(t)),
            "temp_dca": rng.uniform(40, 90, len(t)),
        }
    )


@pytest.fixture(scope="module")
def data():
    if not DATA.is_file():
        pytest.skip(f"PJM data not found at {DATA.resolve()} (shared/data/pjm/storage_data.csv)")
    return load_storage_data(DATA)


def test_synthetic_layout_and_lags() -> None:
    f = _frame()
    d = build_features(f)
    assert d.X.shape == (3, N_FEATURES) and d.Y.shape == (3, 24)
    price = f["da_price"].to_numpy().reshape(4, 24)
    np.testing.assert_allclose(d.X[:, :24], np.log(price[:-1]))
    np.testing.assert_allclose(d.Y, price[1:])
    np.testing.assert_allclose(d.X[:, 24:48], f["load_forecast"].to_numpy().reshape(4, 24)[1:])
    temp = f["temp_dca"].to_numpy().reshape(4, 24)
    np.testing.assert_allclose(d.X[:, 48:72], temp[:-1])
    np.testing.assert_allclose(d.X[:, 72:96], temp[1:])
    # 2016-07-02 is a Saturday, 07-04 Independence Day (Monday); DST in force in July.
    np.testing.assert_array_equal(d.X[:, 96], [1, 1, 0])
    np.testing.assert_array_equal(d.X[:, 97], [0, 0, 1])
    np.testing.assert_array_equal(d.X[:, 98], [1, 1, 1])
    np.testing.assert_allclose(d.X[:, 99] ** 2 + d.X[:, 100] ** 2, 1.0)


def test_missing_temperature_is_interpolated_and_counted() -> None:
    f = _frame()
    f.loc[30:32, "temp_dca"] = np.nan  # three hours on day 2
    lo, hi = f.loc[29, "temp_dca"], f.loc[33, "temp_dca"]
    d = build_features(f)
    assert d.n_temp_filled == 3
    assert np.isfinite(d.X).all()
    np.testing.assert_allclose(d.X[0, 72 + 6 : 72 + 9], lo + (hi - lo) * np.array([1, 2, 3]) / 4)


def test_bad_input_names_the_column() -> None:
    f = _frame()
    f.loc[5, "da_price"] = np.nan
    with pytest.raises(ValueError, match="da_price"):
        build_features(f)
    g = _frame().drop(columns="load_forecast")
    with pytest.raises(ValueError, match="load_forecast"):
        build_features(g)
    h = _frame()
    h.loc[7, "da_price"] = -3.0
    with pytest.raises(ValueError, match="da_price"):
        build_features(h)


def test_missing_file_error_names_argument(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="data_path"):
        load_storage_data(tmp_path / "nope.csv")


def test_splits_protocol() -> None:
    idx = split_indices(2189, seed=3)
    sizes = [len(idx.train), len(idx.val), len(idx.cal), len(idx.test)]
    assert sizes == [1190, 210, 351, 438]
    np.testing.assert_array_equal(idx.test, np.arange(1751, 2189))
    allidx = np.concatenate([idx.train, idx.val, idx.cal, idx.test])
    assert len(np.unique(allidx)) == 2189
    again = split_indices(2189, seed=3)
    np.testing.assert_array_equal(again.cal, idx.cal)
    other = split_indices(2189, seed=4)
    assert not np.array_equal(other.cal, idx.cal)
    np.testing.assert_array_equal(other.test, idx.test)
    sh3, sh4 = split_indices(2189, 3, shuffle=True), split_indices(2189, 4, shuffle=True)
    np.testing.assert_array_equal(sh3.test, sh4.test)
    assert len(sh3.test) == 438 and sh3.test.max() > 1751 and sh3.test.min() < 1000
    # the default draw is the documented fixed one; None lets the run's seed draw the test days
    np.testing.assert_array_equal(split_indices(2189, 3, shuffle=True, shuffle_seed=100).test,
                                  sh3.test)
    own3 = split_indices(2189, 3, shuffle=True, shuffle_seed=None)
    own4 = split_indices(2189, 4, shuffle=True, shuffle_seed=None)
    assert not np.array_equal(own3.test, own4.test) and not np.array_equal(own3.test, sh3.test)
    np.testing.assert_array_equal(own3.test, split_indices(2189, 3, shuffle=True,
                                                           shuffle_seed=3).test)
    for own in (own3, own4):
        parts = np.concatenate([own.train, own.val, own.cal, own.test])
        assert len(np.unique(parts)) == 2189 and len(own.test) == 438
    with pytest.raises(ValueError, match="n_train"):
        split_indices(2189, 0, n_train=1700, n_cal=351)
    with pytest.raises(ValueError, match="test_frac"):
        split_indices(2189, 0, test_frac=1.0)


def test_standardisation_uses_training_rows_only() -> None:
    d = build_features(_frame(n_days=60, start="2015-01-01"))
    idx = split_indices(d.n_days, 0, n_train=30, n_cal=10, n_val=6)
    s = standardize_splits(d, idx)
    np.testing.assert_allclose(s.x_scaler.mean, d.X[idx.train].mean(0))
    np.testing.assert_allclose(s.y_scaler.std, d.Y[idx.train].std(0))
    np.testing.assert_allclose(s.train[1].mean(0), 0.0, atol=1e-12)
    # Corrupting every non-training row changes nothing fitted on the training split.
    X, Y = d.X.copy(), d.Y.copy()
    other = np.concatenate([idx.val, idx.cal, idx.test])
    X[other] *= 1000.0
    Y[other] += 500.0
    s2 = standardize_splits(type(d)(X, Y, d.dates, d.feature_names, 0), idx)
    np.testing.assert_array_equal(s2.x_scaler.mean, s.x_scaler.mean)
    np.testing.assert_array_equal(s2.y_scaler.std, s.y_scaler.std)
    np.testing.assert_array_equal(s2.train[0], s.train[0])
    np.testing.assert_allclose(s.y_scaler.inverse(s.test[1]), d.Y[idx.test])


def test_standardizer_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="NaN"):
        Standardizer.fit(np.array([[1.0], [np.nan]]))
    const = Standardizer.fit(np.ones((5, 2)))
    np.testing.assert_array_equal(const.std, 1.0)


def test_real_file_shape_and_shift(data) -> None:
    assert data.X.shape == (2189, 101) and data.Y.shape == (2189, 24)
    assert str(data.dates[0]) == "2011-01-04" and str(data.dates[-1]) == "2016-12-31"
    assert data.n_temp_filled == 40
    assert np.isfinite(data.X).all()
    idx = split_indices(data.n_days, 0)
    assert str(data.dates[idx.test[0]]) == "2015-10-21"
    # The documented distribution shift: test prices are much lower on average.
    assert data.Y[idx.test].mean() < 0.8 * data.Y[np.r_[idx.train, idx.val, idx.cal]].mean()
