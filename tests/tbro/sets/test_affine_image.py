"""Affine images of sets: ``image_params`` describes exactly ``{shift + scale ⊙ u : u ∈ Ω}``."""

import numpy as np
import pytest
import torch

import tbro

N = 5
SHIFT = torch.tensor([30.0, 40.0, 25.0, 60.0, 45.0], dtype=torch.float64)
SCALE = torch.tensor([8.0, 9.5, 3.0, 12.0, 0.5], dtype=torch.float64)


def _picnn_params(rng):
    torch.manual_seed(0)
    net = tbro.PICNN(3, N, hidden=6, n_layers=2, eps=0.05, y_in_output=False).double()
    x = torch.tensor(rng.normal(size=(1, 3)))
    q = net(x, torch.zeros(1, N, dtype=torch.float64)) + 1.0
    lift = net.lift(x, q.detach())
    return lift.A.detach()[0], lift.b.detach()[0]


@pytest.mark.parametrize("kind", ["box", "ellipsoid", "picnn"])
def test_support_of_image_equals_mapped_support(kind, rng):
    """max over the image of zᵀy = zᵀshift + max over Ω of (scale ⊙ z)ᵀu, for random z."""
    if kind == "box":
        s = tbro.BoxSet(N)
        params = (torch.tensor(rng.normal(size=N)), torch.tensor(rng.uniform(0.1, 1.0, N)))
    elif kind == "ellipsoid":
        s = tbro.EllipsoidSet(N)
        params = (torch.tensor(rng.normal(size=N)),
                  torch.tensor(np.tril(rng.normal(0, 0.3, (N, N))) + np.eye(N)))
    else:
        s = tbro.PICNNSet(N, *_shape(_picnn_params(rng)), compact=True)
        params = _picnn_params(rng)
    img = s.image(SHIFT.numpy(), SCALE.numpy())
    mapped = s.image_params(params, SHIFT, SCALE)
    for _ in range(3):
        z = rng.normal(size=N)
        lhs, y = img.primal_max(z, *(p.numpy() for p in mapped))
        rhs, u = s.primal_max(SCALE.numpy() * z, *(p.numpy() for p in params))
        assert lhs == pytest.approx(float(z @ SHIFT.numpy()) + rhs, rel=1e-5, abs=1e-5)
        assert img.contains(SHIFT.numpy() + SCALE.numpy() * u, *(p.numpy() for p in mapped),
                            tol=1e-4)


def _shape(params):
    A, b = params
    return A.shape[0], A.shape[1] - N


def test_picnn_bounds_map_and_intersect():
    s = tbro.PICNNSet(N, 4, 2, lower=-1.0, upper=2.0)
    img = s.image(SHIFT.numpy(), SCALE.numpy())
    assert np.allclose(img.lower, SHIFT.numpy() - SCALE.numpy())
    assert np.allclose(img.upper, SHIFT.numpy() + 2 * SCALE.numpy())
    both = img.with_bounds(0.0, 50.0)
    assert np.allclose(both.lower, np.maximum(img.lower, 0.0))
    assert np.allclose(both.upper, np.minimum(img.upper, 50.0))
    assert both.signature() != img.signature()
    assert tbro.BoxSet(N).with_bounds(0.0, 1.0).signature() == ("BoxSet", N)
    with pytest.raises(ValueError, match="simplex"):
        tbro.PICNNSet(N, 4, 0, simplex=True).image(SHIFT.numpy(), SCALE.numpy())


def test_affine_map_checks_its_arguments():
    with pytest.raises(ValueError, match="scale must be positive"):
        tbro.AffineMap(torch.zeros(3), torch.tensor([1.0, 0.0, 2.0]))
    with pytest.raises(ValueError, match="shift and scale"):
        tbro.AffineMap(torch.zeros(3), torch.ones(2))
    m = tbro.AffineMap(SHIFT, SCALE)
    u = torch.randn(4, N, dtype=torch.float64)
    assert torch.equal(m(u), SHIFT + SCALE * u)
