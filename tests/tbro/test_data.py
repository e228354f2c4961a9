"""The shared Standardizer: training statistics, constant features, round trip, bad input."""

import numpy as np
import pytest

from tbro.data import Standardizer


def test_fit_transform_inverse_and_constant_columns():
    rng = np.random.default_rng(0)
    a = rng.normal(3.0, 2.0, size=(50, 4, 3))
    a[..., 2] = 7.0
    st = Standardizer.fit(a)
    z = st(a).reshape(-1, 3)
    assert np.allclose(z[:, :2].mean(0), 0) and np.allclose(z[:, :2].std(0), 1)
    assert np.allclose(z[:, 2], 0) and st.std[2] == 1.0
    assert np.allclose(st.inverse(st.transform(a)), a)


def test_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        Standardizer.fit(np.array([[1.0], [np.nan]]))
    with pytest.raises(ValueError, match="2 rows"):
        Standardizer.fit(np.ones((1, 3)))
    with pytest.raises(ValueError, match="features"):
        Standardizer.fit(np.ones(3))
