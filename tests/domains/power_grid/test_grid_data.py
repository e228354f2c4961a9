"""Synthetic weather/price generator, forecasting windows and chronological splits."""

import numpy as np
import pytest

from tbro_domains.power_grid.data import (
    FEATURES,
    Standardiser,
    chronological_split,
    generate_series,
    make_windows,
)


def test_generator_is_deterministic_per_seed():
    a = generate_series(60, seed=3)
    b = generate_series(60, seed=3)
    c = generate_series(60, seed=4)
    for name in ("humidity", "sunlight", "precipitation", "price", "observed"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert not np.allclose(a.price, c.price)


def test_series_has_the_modelled_structure():
    s = generate_series(365, seed=0)
    hour = np.arange(len(s)) % 24
    assert np.all((s.sunlight >= 0) & (s.sunlight <= 1))
    assert np.all(s.sunlight[(hour < 6) | (hour > 18)] == 0)  # no sun at night
    assert np.all((s.humidity >= 0) & (s.humidity <= 100))
    assert np.all(s.precipitation >= 0) and 0.02 < np.mean(s.precipitation > 0) < 0.5
    assert np.all(s.price > 0)
    by_hour = np.array([s.price[hour == h].mean() for h in range(24)])
    assert by_hour[19] > by_hour[13] + 10  # evening demand peak above the solar-depressed midday
    # sunlight depresses midday prices: negative correlation at noon across days
    noon = hour == 12
    assert np.corrcoef(s.sunlight[noon], s.price[noon])[0, 1] < -0.3
    assert s.price.max() > np.percentile(s.price, 99) + 20  # occasional spikes
    assert 0.75 < s.observed.mean() < 0.95  # irregular sampling


def test_windows_use_only_observed_past_with_gaps():
    s = generate_series(60, seed=1)
    K = 24
    X, Y, origins = make_windows(s, history=K, horizon=24, stride=24)
    assert X.shape[1:] == (K, len(FEATURES)) and Y.shape[1] == 24
    dt, age, price = (FEATURES.index(n) for n in ("dt", "age", "price"))
    obs = np.nonzero(s.observed)[0]
    for i in (0, len(X) // 2, len(X) - 1):
        o = origins[i]
        past = obs[obs < o][-K:]
        assert np.allclose(X[i, :, price], s.price[past])
        assert np.allclose(X[i, :, age], o - past)
        assert np.all(X[i, :, age] >= 1)  # strictly before the origin: no leakage of y
        assert np.allclose(Y[i], s.price[o : o + 24])
    assert X[:, :, dt].max() > 1  # gaps really occur
    assert np.all(X[:, :, dt] >= 1)


def test_chronological_split_is_ordered_and_complete():
    parts = chronological_split(100, (0.6, 0.15, 0.1, 0.15))
    assert [p.start for p in parts] == [0, 60, 75, 85] and parts[-1].stop == 100
    with pytest.raises(ValueError, match="fractions"):
        chronological_split(100, (0.5, 0.5, 0.1, 0.1))
    with pytest.raises(ValueError, match="fractions"):
        chronological_split(3, (0.7, 0.1, 0.1, 0.1))


def test_standardiser_uses_given_statistics():
    x = np.arange(12.0).reshape(2, 3, 2)
    st = Standardiser.fit(x)
    z = st(x)
    assert np.allclose(z.reshape(-1, 2).mean(0), 0) and np.allclose(z.reshape(-1, 2).std(0), 1)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"n_days": 0}, "n_days"), ({"n_days": 5, "missing_rate": 1.0}, "missing_rate"),
     ({"n_days": 5, "spike_rate": -0.1}, "spike_rate")],
)
def test_generator_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        generate_series(seed=0, **kwargs)


def test_windows_reject_bad_input():
    s = generate_series(10, seed=0)
    with pytest.raises(ValueError, match="history"):
        make_windows(s, history=0)
    with pytest.raises(ValueError, match="horizon"):
        make_windows(s, history=4, horizon=0)
    with pytest.raises(ValueError, match="history"):
        make_windows(s, history=10_000)
