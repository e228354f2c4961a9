"""IEEE-13 network data (JSON), validation, and the general 3-phase LinDistFlow."""

import copy
import json

import numpy as np
import pytest

from tbro_domains.power_grid.feeder import LinDistFlow, default_feeder
from tbro_domains.power_grid.network import Network, ieee13, lindistflow


@pytest.fixture(scope="module")
def net():
    return ieee13()


@pytest.fixture()
def raw():
    return copy.deepcopy(ieee13().to_dict())


def test_ieee13_rows_and_vectors(net):
    assert len(net.rows) == 35 and len(set(net.rows)) == 35
    assert net.source_bus == "650" and ("650", 0) not in net.rows
    assert net.bus_phases("645") == (1, 2) and net.bus_phases("684") == (0, 2)
    assert net.bus_phases("611") == (2,) and net.bus_phases("652") == (0,)
    p, q = net.nominal_loads()
    # published totals 3466 kW / 2102 kvar (the delta -> wye split keeps the complex power)
    assert p.sum() == pytest.approx(3.466) and q.sum() == pytest.approx(2.102)
    assert net.capacitor_q().sum() == pytest.approx(0.7)
    assert net.pv_rows().sum() == pytest.approx(5.7)
    bm = net.battery_matrix()
    assert bm.shape == (35, 3) and list(bm.sum(0)) == [3.0, 3.0, 1.0]
    assert 0 < net.v_min < 1 < net.v_max and net.s_base_mva == 1.0
    for b in net.batteries:
        assert b.e_min == pytest.approx(0.1 / 0.9 * b.e_max) and b.e0 == pytest.approx(0.5 / 0.9 * b.e_max)


def test_json_round_trip(net, tmp_path):
    path = tmp_path / "net.json"
    net.to_json(path)
    back = Network.from_json(path)
    assert back == net and back.rows == net.rows
    np.testing.assert_array_equal(back.nominal_loads()[0], net.nominal_loads()[0])


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda d: d["lines"][0].update(to_bus="999"), "to_bus"),
        (lambda d: d["lines"][1].update(length_ft=-5.0), "length_ft"),
        (lambda d: d["loads"][3].update(kw=[0.0, 128.0, 0.0]), "loads[3].kw"),  # 652 has phase a only
        (lambda d: d["batteries"][2].update(phases="ab"), "batteries[2].phases"),  # 611 has phase c only
        (lambda d: d["pv"][0].update(bus="nowhere"), "pv[0].bus"),
        (lambda d: d["lines"][0].update(config="699"), "config"),
        (lambda d: d.update(v_min=1.1), "v_min"),
        (lambda d: d["loads"][0].update(model="ZIP"), "loads[0].model"),
        (lambda d: d["line_configs"]["601"].update(r=[[1, 2], [2, 1]]), "line_configs['601'].r"),
        (lambda d: d["lines"].append(dict(d["lines"][1])), "fed by two branches"),
        (lambda d: d["batteries"][0].update(e0=5.0), "batteries[0]"),
    ],
)
def test_bad_input_names_the_field(raw, tmp_path, edit, field):
    edit(raw)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        Network.from_json(path)


def test_lindistflow_reduces_to_the_7_node_feeder():
    """The general builder on feeder.py's 7-node case gives feeder.LinDistFlow's R and X."""
    f = default_feeder()
    code = f.line_codes["601"]
    d = {
        "name": "seven", "source_bus": "n0", "v_min": 0.95, "v_max": 1.05, "s_base_mva": 1.0,
        "bus_kv_ll": {f"n{j}": 4.16 for j in range(f.n_nodes)},
        "line_configs": {"601": {"phases": "abc", "r": code["r"], "x": code["x"]}},
        "lines": [
            {"name": f"l{ln.child}", "from_bus": f"n{ln.parent}", "to_bus": f"n{ln.child}", "config": "601",
             "length_ft": ln.length_ft}
            for ln in sorted(f.lines, key=lambda ln: ln.child)
        ],
    }
    net = Network.from_dict(d)
    lf = lindistflow(net)
    ref = LinDistFlow.from_feeder(f)
    order = [3 * (int(b[1:]) - 1) + p for b, p in net.rows]
    np.testing.assert_allclose(lf.R, ref.R[np.ix_(order, order)], atol=1e-12)
    np.testing.assert_allclose(lf.X, ref.X[np.ix_(order, order)], atol=1e-12)
    np.testing.assert_allclose(lf.w_src, 1.0)


def test_lindistflow_structure(net):
    lf = lindistflow(net)
    n = len(net.rows)
    assert lf.R.shape == lf.X.shape == (n, n) and lf.rows == net.rows
    taps = np.array(net.regulators[0].taps)
    np.testing.assert_allclose(lf.w_src, taps[[p for _, p in net.rows]] ** 2)
    idx = net.row_index()
    # zero impedance regulator: injections do not move RG60
    assert np.all(lf.R[[idx[("rg60", p)] for p in range(3)]] == 0)
    # loads (negative injections) lower their own voltage
    below = [i for i, (b, _) in enumerate(net.rows) if b != "rg60"]
    assert np.all(np.diag(lf.R)[below] > 0) and np.all(np.diag(lf.X)[below] > 0)
    w = lf.voltages_sq(np.zeros((4, 2, n)), np.zeros((4, 2, n)))
    assert w.shape == (4, 2, n)
    with pytest.raises(ValueError, match="p_inj"):
        lf.voltages_sq(np.zeros(n - 1), np.zeros(n - 1))


def test_lindistflow_base_case_vs_published(net):
    """Lossless LinDistFlow with the published loads (constant power, delta as wye, capacitors at 1 p.u.).

    Measured max |sqrt(w) - V_published| = 0.0078 p.u. (phase c of 692, LinDistFlow high: no losses);
    the tolerance is 0.008. (tap_coupling=True measures 0.0084.)
    """
    p, q = net.nominal_loads()
    v = np.sqrt(lindistflow(net).voltages_sq(-p, -q + net.capacitor_q()))
    pub = net.published_vector()
    have = ~np.isnan(pub)
    assert have.sum() == 32  # all rows but 670 a/b/c
    err = v[have] - pub[have]
    assert np.abs(err).max() <= 0.008
    assert np.abs(err).max() > 0.006  # the lossless model is not exact: the bound is measured, not loose
