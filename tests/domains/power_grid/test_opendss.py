"""OpenDSS model of the IEEE-13 network: published voltages, LinDistFlow error bound, the case-study scan."""

import numpy as np
import pytest

pytest.importorskip("opendssdirect", reason="the OpenDSS checks need opendssdirect.py (tbro[power_grid])")

from tbro_domains.power_grid.network import ieee13, lindistflow  # noqa: E402
from tbro_domains.power_grid.opendss import OpenDSSFeeder, PowerFlowError, dss_script, voltage_scan  # noqa: E402

#: LinDistFlow - OpenDSS (v_lin - v_dss) over the study box: load_scale 0.4..1.3, pv_fraction 0..1, each
#: battery -p_max..p_max. Measured on the 1350-hour grid load {0.4, 0.5, ..., 1.3} x PV {0, .25, .5, .75, 1}
#: x battery {-1, 0, 1}^3 (and on 2000 random hours, which stay inside it): max +0.0233 (675 c at load 1.3,
#: no PV, all batteries charging), min -0.0054. Sign pattern: LinDistFlow is OPTIMISTIC (too high) where
#: voltages are low -- it ignores losses, so its error grows with loading: max +0.0031 at load 0.4,
#: +0.0145 at 1.0, +0.0233 at 1.3; at every bus-phase below 0.97 p.u. the error is +0.0028..+0.0233.
#: Where voltages are above 1.06 it is -0.0036..+0.0017 (slightly pessimistic against over-voltage).
LIN_ABOVE_BOUND = 0.024  # max(v_lin - v_dss), measured 0.0233
LIN_BELOW_BOUND = 0.006  # max(v_dss - v_lin), measured 0.0054
LOAD_RANGE, PV_RANGE = (0.4, 1.3), (0.0, 1.0)


@pytest.fixture(scope="module")
def net():
    return ieee13()


@pytest.fixture(scope="module")
def feeder(net):
    return OpenDSSFeeder(net)


def _pmax(net):
    return np.array([b.p_max for b in net.batteries])


def test_script_uses_published_models(net):
    text = "\n".join(dss_script(net))
    assert "New Load.ld_671_ab bus1=671.1.2 phases=1 conn=delta model=1" in text
    assert "New Load.ld_646_bc bus1=646.2.3 phases=1 conn=delta model=2" in text
    assert "New Load.ld_692_ca bus1=692.3.1 phases=1 conn=delta model=5" in text
    assert "New Load.ld_652_a bus1=652.1 phases=1 conn=wye model=2" in text
    assert "Taps=[1.0 1.06875]" in text and "RegControl" not in text


def test_base_case_matches_published_voltages(net, feeder):
    """OpenDSS (this model) vs Kersting's published profile: measured max |error| = 0.0013 p.u. (675 c,
    692 c), so the tolerance is 0.0015. (OpenDSS's own IEEE13Nodeckt.dss reaches a few 1e-3.)"""
    base = feeder.solve_base()
    assert set(base) == set(net.rows)
    pub = net.published_vector()
    err = [base[r] - pub[i] for i, r in enumerate(net.rows) if not np.isnan(pub[i])]
    assert len(err) == 32 and np.max(np.abs(err)) <= 0.0015
    # Kersting's published total input is about 3577 kW with about 111 kW of losses
    v, losses, sub = feeder.solve(1.0)
    assert sub == pytest.approx(3577, abs=5) and losses == pytest.approx(111, abs=2)


def test_lindistflow_vs_opendss_within_stated_bound(net, feeder):
    """|sqrt(w_lin) - |V|_dss| on 24 random study hours plus the 8 corners (load 0.4/1.3, PV 0/1, all
    batteries +-p_max); bounds and sign pattern are in the module header (LIN_ABOVE_BOUND = 0.024,
    measured 0.0233; LIN_BELOW_BOUND = 0.006, measured 0.0054)."""
    rng = np.random.default_rng(7)
    corners = np.array([(lo, f, s) for lo in LOAD_RANGE for f in PV_RANGE for s in (-1.0, 1.0)])
    t = 24 + len(corners)
    ls = np.r_[rng.uniform(*LOAD_RANGE, 24), corners[:, 0]]
    pv = np.r_[rng.uniform(*PV_RANGE, 24), corners[:, 1]]
    nb = len(net.batteries)
    sign = np.r_[rng.uniform(-1, 1, (24, nb)), np.repeat(corners[:, 2:3], nb, axis=1)]
    bp = sign * _pmax(net)
    day = feeder.solve_day(ls, pv, bp)
    assert day.converged.all()
    p0, q0 = net.nominal_loads()
    p_inj = -ls[:, None] * p0 + pv[:, None] * net.pv_rows() + bp @ net.battery_matrix().T
    q_inj = -ls[:, None] * q0 + net.capacitor_q()
    err = np.sqrt(lindistflow(net).voltages_sq(p_inj, q_inj)) - day.v
    assert err.max() <= LIN_ABOVE_BOUND and -err.min() <= LIN_BELOW_BOUND
    assert err.max() > 0.023  # the worst corner reaches the bound: it is measured, not loose
    # optimistic where it matters for under-voltage: at each hour's lowest bus-phase, lin >= dss
    low = day.v.argmin(1)
    assert np.all(err[np.arange(t), low] > -0.001)


def test_scan_has_violations_that_batteries_reduce(net, feeder):
    """Without batteries: no PV keeps loads 0.4-1.1 within [v_min, v_max]; full PV at light load and the
    heaviest evening peaks violate; all batteries at full charge (PV hours) / discharge (peak) reduce
    the worst violation. Numbers (PV at 5.7 MW, feeders/README.md): at load 0.8 and full PV the
    maximum is 1.0774 -> 1.0711 charging; min 0.9314 at (1.3, PV 0) -> 0.9544 discharging."""
    ls = np.round(np.arange(0.4, 1.31, 0.1), 2)
    pv = np.array([0.0, 0.5, 1.0])
    s0 = voltage_scan(feeder, ls, pv)
    ok = ls <= 1.1
    assert np.all(s0.v_min[ok, 0] >= net.v_min) and np.all(s0.v_max[:, 0] <= net.v_max)
    over = s0.v_max[:, 2].max() - net.v_max
    under = net.v_min - s0.v_min[:, 0].min()
    assert 0.01 < over < 0.08 and 0.01 < under < 0.05
    charge = voltage_scan(feeder, ls, pv[2:], -_pmax(net))
    discharge = voltage_scan(feeder, ls, pv[:1], _pmax(net))
    i_over, i_under = s0.v_max[:, 2].argmax(), s0.v_min[:, 0].argmin()
    assert s0.v_max[i_over, 2] - charge.v_max[i_over, 0] > 0.008
    k = int(np.nonzero(ls == 0.8)[0][0])  # a typical midday load factor on the PJM data
    assert s0.v_max[k, 2] - charge.v_max[k, 0] > 0.5 * (s0.v_max[k, 2] - net.v_max)
    assert discharge.v_min[i_under, 0] - s0.v_min[i_under, 0] > 0.5 * under


def test_solve_day_shapes_and_errors(net, feeder):
    t, n, nb = 5, len(net.rows), len(net.batteries)
    day = feeder.solve_day(np.linspace(0.5, 1.2, t), np.linspace(0, 1, t), np.zeros((t, nb)),
                           p_extra=np.zeros((t, n)), q_extra=np.full((t, n), 0.001))
    assert day.v.shape == (t, n) and day.losses_kw.shape == day.substation_kw.shape == (t,)
    assert day.converged.dtype == bool and day.converged.all() and np.all(day.losses_kw > 0)
    with pytest.raises(ValueError, match="battery_p"):
        feeder.solve_day(np.ones(t), np.zeros(t), np.zeros((t, nb + 1)))
    with pytest.raises(ValueError, match="pv_fraction"):
        feeder.solve_day(np.ones(t), np.zeros(t + 1), np.zeros((t, nb)))
    with pytest.raises(ValueError, match="load_scale"):
        feeder.solve_day(np.ones((t, 1)), np.zeros(t), np.zeros((t, nb)))
    with pytest.raises(ValueError, match="q_extra"):
        feeder.solve_day(np.ones(t), np.zeros(t), np.zeros((t, nb)), q_extra=np.zeros((t, n - 1)))


def test_battery_injection_raises_voltage_and_cuts_import(net, feeder):
    nb = len(net.batteries)
    idle = feeder.solve_day(np.ones(1), np.zeros(1), np.zeros((1, nb)))
    dis = feeder.solve_day(np.ones(1), np.zeros(1), _pmax(net)[None])
    assert np.all(dis.v[0] >= idle.v[0] - 1e-6)
    injected_kw = 1000 * net.battery_matrix().sum(0) @ _pmax(net)
    assert idle.substation_kw[0] - dis.substation_kw[0] == pytest.approx(injected_kw, rel=0.05)


def test_divergence_raises_and_recovers(net, feeder):
    nb = len(net.batteries)
    with pytest.raises(PowerFlowError, match="did not converge at hour 1"):
        feeder.solve_day(np.array([1.0, 10.0]), np.zeros(2), np.zeros((2, nb)))
    soft = feeder.solve_day(np.array([1.0, 10.0, 1.0]), np.zeros(3), np.zeros((3, nb)), raise_on_fail=False)
    assert list(soft.converged) == [True, False, True] and np.isnan(soft.v[1]).all()
    np.testing.assert_allclose(soft.v[2], soft.v[0], atol=1e-7)
    base = feeder.solve_base()
    assert base[("675", 1)] == pytest.approx(1.0558, abs=1e-4)
