"""Feeder data, LinDistFlow and the nonlinear sweep power flow."""

import numpy as np
import pytest

from tbro_domains.power_grid.feeder import (
    GAMMA,
    Battery,
    Feeder,
    LinDistFlow,
    Line,
    default_feeder,
    m_p,
    m_q,
)
from tbro_domains.power_grid.powerflow import backward_forward_sweep


def _nominal_injections(feeder, hour):
    p, q = feeder.loads(hour)
    return -p[0], -q[0]


@pytest.mark.parametrize("hour", [3, 12, 19])
def test_lindistflow_matches_nonlinear_power_flow(hour):
    f = default_feeder()
    lin = LinDistFlow.from_feeder(f)
    p, q = _nominal_injections(f, hour)
    v_lin = np.sqrt(lin.voltages_sq(p[1:], q[1:]))
    pf = backward_forward_sweep(f, p, q)
    err = np.abs(v_lin - pf.magnitudes[1:])
    assert err.max() < 0.01
    # the loaded feeder really sags (otherwise the comparison would be vacuous)
    assert pf.magnitudes[1:].min() < 0.99
    # lossless substation import underestimates the true import by the (small, positive) losses
    losses = pf.substation_power.real.sum() - (-p.sum())
    assert 0 < losses < 0.05 * (-p.sum())


def test_lindistflow_with_battery_injection_matches_power_flow():
    f = default_feeder()
    lin = LinDistFlow.from_feeder(f)
    p, q = _nominal_injections(f, 19)
    for b in f.batteries:
        p[b.node] += b.p_max  # all batteries discharging at full power
    pf = backward_forward_sweep(f, p, q)
    v_lin = np.sqrt(lin.voltages_sq(p[1:], q[1:]))
    assert np.abs(v_lin - pf.magnitudes[1:]).max() < 0.01


def test_phase_coupling_matters():
    """Without the 120-degree coupling (gamma = I) the error is much larger: gamma is needed."""
    f = default_feeder()
    p, q = _nominal_injections(f, 19)
    pf = backward_forward_sweep(f, p, q)
    lin = LinDistFlow.from_feeder(f)
    good = np.abs(np.sqrt(lin.voltages_sq(p[1:], q[1:])) - pf.magnitudes[1:]).max()
    # decoupled model: only the diagonal blocks' self terms
    n = f.n_nodes - 1
    R = np.zeros_like(lin.R)
    X = np.zeros_like(lin.X)
    for j in range(1, f.n_nodes):
        for k in range(1, f.n_nodes):
            for e in set(f.path(j)) & set(f.path(k)):
                z = f.z_pu(e)
                R[3 * (j - 1) : 3 * j, 3 * (k - 1) : 3 * k] += 2 * np.diag(np.diag(z.real))
                X[3 * (j - 1) : 3 * j, 3 * (k - 1) : 3 * k] += 2 * np.diag(np.diag(z.imag))
    w = lin.w0 + R @ p[1:].reshape(-1) + X @ q[1:].reshape(-1)
    bad = np.abs(np.sqrt(w.reshape(n, 3)) - pf.magnitudes[1:]).max()
    assert bad > 3 * good


def test_mp_mq_element_formulas():
    z = default_feeder().z_pu(1)
    r, x = z.real, z.imag
    s3 = np.sqrt(3.0)
    mp, mq = m_p(z), m_q(z)
    assert np.isclose(mp[0, 0], 2 * r[0, 0])
    assert np.isclose(mp[0, 1], -r[0, 1] + s3 * x[0, 1])
    assert np.isclose(mp[1, 0], -r[0, 1] - s3 * x[0, 1])
    assert np.isclose(mq[0, 1], -x[0, 1] - s3 * r[0, 1])
    assert np.isclose(mq[1, 0], -x[0, 1] + s3 * r[0, 1])
    assert np.allclose(np.diag(GAMMA), 1)


def test_lindistflow_is_exact_for_matrix_kvl():
    """diag(S z^H + z S^H) with S = gamma diag(lambda) equals M_P P + M_Q Q (identity check)."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3)) + 1j * rng.normal(size=(3, 3))
    z = a + a.T
    lam = rng.normal(size=3) + 1j * rng.normal(size=3)
    S = GAMMA @ np.diag(lam)
    lhs = np.real(np.diag(S @ z.conj().T + z @ S.conj().T))
    assert np.allclose(lhs, m_p(z) @ lam.real + m_q(z) @ lam.imag)


def test_impedance_per_unit_matches_reference():
    f = default_feeder()
    # config 601, 1000 ft at 4.16 kV on 1 MVA per phase: R_aa = 0.01138 p.u. (reference section 1.5)
    z = f.z_pu(1) * 1000.0 / f.lines[0].length_ft
    assert np.isclose(z.real[0, 0], 0.01138, atol=2e-5)
    assert np.isclose(z.imag[0, 1], 0.01647, atol=2e-5)


def test_feeder_json_roundtrip(tmp_path):
    f = default_feeder()
    path = tmp_path / "feeder.json"
    f.to_json(path)
    g = Feeder.from_json(path)
    assert g.lines == f.lines and g.batteries == f.batteries
    assert np.allclose(LinDistFlow.from_feeder(g).R, LinDistFlow.from_feeder(f).R)


def test_feeder_rejects_bad_input():
    f = default_feeder()
    kw = dict(
        n_nodes=f.n_nodes,
        lines=f.lines,
        p_load=f.p_load,
        q_load=f.q_load,
        batteries=f.batteries,
        load_profile=f.load_profile,
    )
    with pytest.raises(ValueError, match="lines"):
        Feeder(**{**kw, "lines": f.lines[:-1]})
    with pytest.raises(ValueError, match="cycle"):
        Feeder(**{**kw, "lines": (*f.lines[:-2], Line(6, 5, 10.0), Line(5, 6, 10.0))})
    with pytest.raises(ValueError, match="p_load"):
        Feeder(**{**kw, "p_load": f.p_load[:-1]})
    with pytest.raises(ValueError, match="batteries"):
        Feeder(**{**kw, "batteries": (Battery(node=3, p_max=0.1, e_max=1.0, e_min=0.5, e0=0.2),)})
    with pytest.raises(ValueError, match="v_min"):
        Feeder(**{**kw, "v_min": 1.1})
    with pytest.raises(ValueError, match="length_ft"):
        Feeder(**{**kw, "lines": (*f.lines[:-1], Line(2, 6, -1.0))})


def test_sweep_rejects_wrong_shape():
    f = default_feeder()
    with pytest.raises(ValueError, match="p_inj"):
        backward_forward_sweep(f, np.zeros((3, 3)), np.zeros((3, 3)))
