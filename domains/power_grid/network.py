"""A general radial 3-phase network read from JSON (the IEEE 13-node test feeder ships) and its LinDistFlow.

The data file ``feeders/ieee13.json`` holds W. H. Kersting's published IEEE 13 Node Test Feeder (IEEE PES
DSA subcommittee, "Radial Distribution Test Feeders", 2001): line configurations 601-607 (phase impedance
in ohm/mile and shunt susceptance in microS/mile), segment lengths, the spot loads with their models
(Y-PQ, D-Z, Y-Z, D-PQ, D-I, Y-I), the distributed load 632-671 lumped at bus 670 one third along
(632-670 667 ft, 670-671 1333 ft), the capacitors at 675 (200 kvar/phase) and 611 (100 kvar, phase c),
the switch 671-692 (1e-4 ohm), the regulator 650-RG60 with the published taps fixed
(1.0625 / 1.0500 / 1.06875), XFM-1 633-634 (500 kVA, 4.16/0.48 kV, R = 1.1 %, X = 2 %), the source held at
1.0 p.u. at bus 650, and the published voltage profile.

Case-study devices (stored in the same JSON; the scan that chose them is in ``feeders/README.md``):

* voltage limits ``v_min = 0.95`` (ANSI C84.1 Range A, lower) and ``v_max = 1.07`` p.u.: with the
  published taps fixed the regulator output itself sits at 1.0625 / 1.05 / 1.06875, which no device
  downstream can change, so v_max must be at least 1.06875; 1.07 is the smallest round value above it;
* rooftop PV at unity power factor (kW peak per phase): 675 abc 300, 680 abc 300, 692 abc 150,
  646 bc 100, 611 c 150, 652 a 100, 634 abc 50 (2.85 MW against 3.47 MW of nominal load);
* batteries with equal per-phase power over their phases and one state of charge per unit
  (eta_c = eta_d = 0.95, SOC window 10-90 %, start = end 50 %): 675 abc 450 kW (0.15 p.u./phase) /
  1.8 MWh, 680 abc 450 kW / 1.8 MWh, 611 c 100 kW (0.1 p.u.) / 0.4 MWh.

Over load scaling 0.4-1.3 and PV 0-1 (OpenDSS), without batteries: no PV keeps loads 0.4-1.1 within the
limits; full PV at loads <= 0.6 lifts 611 c / 675 b above 1.07 (1.090 at load 0.4) and evening peaks of
1.2-1.3 pull 611 c to 0.946 / 0.931; the batteries at full charge / discharge move the worst voltage by
0.014 / 0.023 p.u.

Conventions (``reference/power_grid.md`` sections 1-2): edges are oriented parent -> child, injections
are positive into the network, powers are per unit of ``s_base_mva`` per phase (1 MVA), voltages are per
unit of each bus's line-to-neutral base (634 on 0.48 kV), and ``w = |V|^2``.

LinDistFlow (:func:`lindistflow`): ``w_j = w_i - M_P(z_ij) P_ij - M_Q(z_ij) Q_ij`` with the lossless flows
``P_ij = -sum_{k in T_j} p_inj_k``. Missing phases drop out (rows exist only for existing bus-phases;
the impedance rows/columns of absent phases are zero). The regulator is an ideal transformer: it has
zero impedance, multiplies the squared voltage by ``ratio^2`` (``w_RG60 = ratio^2 w_650``, so ``w_src``
carries ``ratio^2`` to every bus downstream), and the drops downstream are NOT rescaled by ratio^2
(they are already in per unit of the downstream voltage), and gamma stays the balanced 120-degree
coupling. ``tap_coupling=True`` instead uses the unequal tap magnitudes in gamma downstream of the
regulator, ``gamma_phi,psi * a_phi / a_psi`` (``M_P -> D M_P D^-1``, ``D = diag(a)``); against OpenDSS it
is slightly worse on IEEE-13 (max error over the study box +0.0244 / -0.0063 vs +0.0233 / -0.0054 p.u.;
vs the published case 0.0084 vs 0.0078), so it is off by default. XFM-1 is a
series impedance ``(R + jX) * S_base,phase / (kVA / 3)`` on its phases with per-unit voltages on each
side; the switch is its 1e-4 ohm. Line shunt susceptance is left out of LinDistFlow (B V^2 is at most
~55 var per phase per segment here, the 500 ft cable 606) but is in the OpenDSS model.

Accuracy (measured, see ``tests/domains/power_grid/test_opendss.py`` and ``feeders/README.md``): against
the published voltages 0.0078 p.u.; against OpenDSS over the study box (load 0.4-1.3, PV 0-1, batteries
+-p_max) v_lin - v_dss lies in [-0.0054, +0.0233], optimistic (too high) at low voltages, growing with load.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tbro_domains.power_grid.feeder import FEET_PER_MILE, m_p, m_q

PHASE_LETTERS = "abc"
LOAD_MODELS = ("PQ", "Z", "I")
LOAD_CONNS = ("wye", "delta")
#: wye share of a delta branch load S_ij (branch k joins phases k and k+1) at balanced nominal voltages:
#: S_i = S_ij / sqrt3 * e^{-j30deg}, S_j = S_ij / sqrt3 * e^{+j30deg} (exact when |V| = 1 and balanced).
_DELTA_SPLIT = (np.exp(-1j * np.pi / 6) / np.sqrt(3.0), np.exp(1j * np.pi / 6) / np.sqrt(3.0))


def _phases(value: Any, where: str) -> tuple[int, ...]:
    """Phases from "abc"-style letters or a list of 0/1/2; sorted, unique, non-empty."""
    if isinstance(value, str):
        if not value or any(c not in PHASE_LETTERS for c in value):
            raise ValueError(f"{where}: phases must be letters from 'abc', got {value!r}")
        out = [PHASE_LETTERS.index(c) for c in value]
    else:
        try:
            out = [int(v) for v in value]
        except (TypeError, ValueError):
            raise ValueError(f"{where}: phases must be a string like 'abc' or a list of 0/1/2") from None
        if not out or any(v not in (0, 1, 2) for v in out):
            raise ValueError(f"{where}: phases must be 0, 1 or 2, got {value!r}")
    if len(set(out)) != len(out):
        raise ValueError(f"{where}: repeated phase in {value!r}")
    return tuple(sorted(out))


def _letters(phases: tuple[int, ...]) -> str:
    return "".join(PHASE_LETTERS[p] for p in phases)


def _finite(value: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: must be a number, got {value!r}") from None
    if not np.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    if positive and v <= 0:
        raise ValueError(f"{where}: must be > 0, got {v}")
    if nonneg and v < 0:
        raise ValueError(f"{where}: must be >= 0, got {v}")
    return v


def _matrix3(value: Any, where: str) -> tuple[tuple[float, ...], ...]:
    arr = np.asarray(value, dtype=float) if value is not None else np.zeros(0)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: must be a finite 3x3 matrix (phases a, b, c), got shape {arr.shape}")
    if not np.allclose(arr, arr.T):
        raise ValueError(f"{where}: must be symmetric")
    return tuple(tuple(float(v) for v in row) for row in arr)


def _vec3(value: Any, where: str, *, nonneg: bool = False) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: must be 3 finite numbers (a, b, c), got {value!r}")
    if nonneg and np.any(arr < 0):
        raise ValueError(f"{where}: must be >= 0, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


# ------------------------------------------------------------------------------------------ elements
@dataclass(frozen=True)
class LineConfig:
    """Kron-reduced phase impedance (ohm/mile) and shunt susceptance (microS/mile), 3x3 over a, b, c."""

    phases: tuple[int, ...]
    r: tuple[tuple[float, ...], ...]
    x: tuple[tuple[float, ...], ...]
    b_us: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class Line:
    name: str
    from_bus: str
    to_bus: str
    config: str
    length_ft: float


@dataclass(frozen=True)
class Switch:
    name: str
    from_bus: str
    to_bus: str
    phases: tuple[int, ...]
    r_ohm: float


@dataclass(frozen=True)
class Regulator:
    """Ideal single-phase (wye) regulators with fixed taps: V_to = tap * V_from per phase."""

    name: str
    from_bus: str
    to_bus: str
    phases: tuple[int, ...]
    taps: tuple[float, float, float]


@dataclass(frozen=True)
class Transformer:
    """A 3-phase two-winding transformer (grounded wye - grounded wye), impedance on its own kVA base."""

    name: str
    from_bus: str
    to_bus: str
    phases: tuple[int, ...]
    kva: float
    kv_from: float
    kv_to: float
    r_pct: float
    x_pct: float


@dataclass(frozen=True)
class Load:
    """A spot load: per phase (wye, index a/b/c) or per branch (delta, index ab/bc/ca), kW and kvar."""

    name: str
    bus: str
    conn: str
    model: str
    kw: tuple[float, float, float]
    kvar: tuple[float, float, float]


@dataclass(frozen=True)
class Capacitor:
    name: str
    bus: str
    kvar: tuple[float, float, float]


@dataclass(frozen=True)
class BatterySpec:
    """A battery with equal per-phase power over ``phases`` and one state of charge for the unit.

    ``p_max`` is per unit per phase; ``e_max``, ``e_min`` and ``e0`` are p.u.-hours of the whole unit
    (MWh on the 1 MVA base); ``e0`` is the initial and the final energy.
    """

    bus: str
    phases: tuple[int, ...]
    p_max: float
    e_max: float
    e_min: float
    e0: float
    eta_c: float = 0.95
    eta_d: float = 0.95


@dataclass(frozen=True)
class PVSpec:
    """Rooftop PV at unity power factor; ``kw_peak_per_phase`` on each of ``phases``."""

    bus: str
    phases: tuple[int, ...]
    kw_peak_per_phase: float


# ------------------------------------------------------------------------------------------ network
@dataclass(frozen=True)
class Network:
    """A radial 3-phase distribution network (see the module docstring for the conventions).

    ``rows`` (derived, not an input) lists every non-source (bus, phase) that exists, in breadth-first
    order from the source (children in the order of the branch lists), phases ascending; vectors over
    rows (loads, PV, voltages) use this order.
    """

    name: str
    source_bus: str
    v_min: float
    v_max: float
    s_base_mva: float
    batteries: tuple[BatterySpec, ...]
    pv: tuple[PVSpec, ...]
    bus_kv_ll: dict[str, float]
    line_configs: dict[str, LineConfig]
    lines: tuple[Line, ...]
    switches: tuple[Switch, ...] = ()
    regulators: tuple[Regulator, ...] = ()
    transformers: tuple[Transformer, ...] = ()
    loads: tuple[Load, ...] = ()
    capacitors: tuple[Capacitor, ...] = ()
    v_source_pu: float = 1.0
    frequency_hz: float = 60.0
    published_voltages: dict[str, tuple[float | None, ...]] = field(default_factory=dict)
    published_source: str = ""
    source: str = ""
    notes: str = ""
    rows: tuple[tuple[str, int], ...] = field(init=False)

    def __post_init__(self) -> None:
        if not 0 < self.v_min < self.v_max:
            raise ValueError(f"v_min/v_max: need 0 < v_min < v_max, got {self.v_min}, {self.v_max}")
        _finite(self.s_base_mva, "s_base_mva", positive=True)
        _finite(self.v_source_pu, "v_source_pu", positive=True)
        if self.source_bus not in self.bus_kv_ll:
            raise ValueError(f"source_bus: {self.source_bus!r} is not in bus_kv_ll")
        for bus, kv in self.bus_kv_ll.items():
            _finite(kv, f"bus_kv_ll[{bus!r}]", positive=True)
        bus_phases: dict[str, tuple[int, ...]] = {self.source_bus: (0, 1, 2)}
        parent: dict[str, str] = {}
        for kind, ph, br in self._branches():
            where = f"{kind}[{br.name!r}]"
            for end in ("from_bus", "to_bus"):
                b = getattr(br, end)
                if b not in self.bus_kv_ll:
                    raise ValueError(f"{where}.{end}: unknown bus {b!r} (not in bus_kv_ll)")
            if br.to_bus == self.source_bus:
                raise ValueError(f"{where}.to_bus: the source bus {self.source_bus!r} cannot be a child")
            if br.to_bus in parent:
                raise ValueError(f"{where}.to_bus: bus {br.to_bus!r} is fed by two branches (not radial)")
            parent[br.to_bus] = br.from_bus
            bus_phases[br.to_bus] = ph
        for kind, ph, br in self._branches():
            have = bus_phases.get(br.from_bus)
            if have is None:
                raise ValueError(
                    f"{kind}[{br.name!r}].from_bus: bus {br.from_bus!r} is not connected to the source"
                )
            if not set(ph) <= set(have):
                raise ValueError(
                    f"{kind}[{br.name!r}]: phases {_letters(ph)} not all present on bus {br.from_bus!r} "
                    f"({_letters(have)})"
                )
        for b in self.bus_kv_ll:
            if b != self.source_bus and b not in parent:
                raise ValueError(f"bus_kv_ll: bus {b!r} is not fed by any branch")
        for b in parent:  # every bus reaches the source without a cycle
            seen, k = set(), b
            while k != self.source_bus:
                if k in seen:
                    raise ValueError(f"lines: cycle through bus {b!r}; the network must be a tree")
                seen.add(k)
                if k not in parent:
                    raise ValueError(f"lines: bus {b!r} does not reach the source bus")
                k = parent[k]
        for i, ld in enumerate(self.loads):
            self._check_on_bus(f"loads[{i}] ({ld.name!r})", ld.bus, bus_phases)
            if ld.conn not in LOAD_CONNS:
                raise ValueError(f"loads[{i}].conn: must be one of {LOAD_CONNS}, got {ld.conn!r}")
            if ld.model not in LOAD_MODELS:
                raise ValueError(f"loads[{i}].model: must be one of {LOAD_MODELS}, got {ld.model!r}")
            for k in range(3):
                if ld.kw[k] == 0 and ld.kvar[k] == 0:
                    continue
                need = (k,) if ld.conn == "wye" else (k, (k + 1) % 3)
                missing = [p for p in need if p not in bus_phases[ld.bus]]
                if missing:
                    raise ValueError(
                        f"loads[{i}].kw: phase {_letters(tuple(missing))} not present on bus {ld.bus!r} "
                        f"({_letters(bus_phases[ld.bus])})"
                    )
        for i, c in enumerate(self.capacitors):
            self._check_on_bus(f"capacitors[{i}]", c.bus, bus_phases)
            for k in range(3):
                if c.kvar[k] != 0 and k not in bus_phases[c.bus]:
                    raise ValueError(
                        f"capacitors[{i}].kvar: phase {PHASE_LETTERS[k]} not present on bus {c.bus!r}"
                    )
        for i, b in enumerate(self.batteries):
            where = f"batteries[{i}]"
            self._check_on_bus(where, b.bus, bus_phases, b.phases)
            if b.p_max < 0 or not 0 <= b.e_min <= b.e0 <= b.e_max:
                raise ValueError(f"{where}: need p_max >= 0 and 0 <= e_min <= e0 <= e_max (bus {b.bus!r})")
            if not (0 < b.eta_c <= 1 and 0 < b.eta_d <= 1):
                raise ValueError(f"{where}.eta_c/eta_d: efficiencies must lie in (0, 1] (bus {b.bus!r})")
        for i, p in enumerate(self.pv):
            self._check_on_bus(f"pv[{i}]", p.bus, bus_phases, p.phases)
            _finite(p.kw_peak_per_phase, f"pv[{i}].kw_peak_per_phase", nonneg=True)
        for bus, vals in self.published_voltages.items():
            if bus not in bus_phases:
                raise ValueError(f"published_voltages: unknown bus {bus!r}")
            for k, v in enumerate(vals):
                if v is not None and k not in bus_phases[bus]:
                    raise ValueError(f"published_voltages[{bus!r}]: phase {PHASE_LETTERS[k]} not on the bus")
        rows = []
        for bus in self._bfs():
            if bus != self.source_bus:
                rows.extend((bus, p) for p in bus_phases[bus])
        object.__setattr__(self, "rows", tuple(rows))
        object.__setattr__(self, "_bus_phases", bus_phases)
        object.__setattr__(self, "_parent", parent)

    # ----------------------------------------------------------------------------------- helpers
    def _check_on_bus(self, where, bus, bus_phases, phases=None) -> None:
        if bus not in bus_phases:
            raise ValueError(f"{where}.bus: unknown bus {bus!r}")
        if phases is not None:
            missing = [p for p in phases if p not in bus_phases[bus]]
            if missing:
                raise ValueError(
                    f"{where}.phases: phase {_letters(tuple(missing))} not present on bus {bus!r} "
                    f"({_letters(bus_phases[bus])})"
                )

    def _branches(self):
        """(kind, phases, element) for every series element."""
        for r in self.regulators:
            yield "regulators", r.phases, r
        for ln in self.lines:
            if ln.config not in self.line_configs:
                raise ValueError(f"lines[{ln.name!r}].config: unknown line configuration {ln.config!r}")
            if ln.length_ft <= 0 or not np.isfinite(ln.length_ft):
                raise ValueError(f"lines[{ln.name!r}].length_ft: must be > 0, got {ln.length_ft}")
            yield "lines", self.line_configs[ln.config].phases, ln
        for s in self.switches:
            yield "switches", s.phases, s
        for t in self.transformers:
            yield "transformers", t.phases, t

    def _bfs(self) -> list[str]:
        kids: dict[str, list[str]] = {}
        for _, _, br in self._branches():
            kids.setdefault(br.from_bus, []).append(br.to_bus)
        out, frontier = [self.source_bus], [self.source_bus]
        while frontier:
            nxt = []
            for b in frontier:
                for c in kids.get(b, []):
                    out.append(c)
                    nxt.append(c)
            frontier = nxt
        return out

    def bus_phases(self, bus: str) -> tuple[int, ...]:
        """Phases present on ``bus``."""
        return self._bus_phases[bus]  # type: ignore[attr-defined]

    def parent_of(self, bus: str) -> str:
        return self._parent[bus]  # type: ignore[attr-defined]

    def row_index(self) -> dict[tuple[str, int], int]:
        return {r: i for i, r in enumerate(self.rows)}

    def z_base(self, bus: str) -> float:
        """Impedance base (ohm) at ``bus``: V_LN^2 / S_base,phase."""
        return (self.bus_kv_ll[bus] / np.sqrt(3.0)) ** 2 / self.s_base_mva

    def branch_impedance_pu(self, kind: str, br) -> np.ndarray:
        """3x3 complex series impedance (p.u., phases a, b, c; zero for absent phases) of a branch."""
        z = np.zeros((3, 3), dtype=complex)
        if kind == "lines":
            cfg = self.line_configs[br.config]
            z_mile = np.asarray(cfg.r) + 1j * np.asarray(cfg.x)
            z = z_mile * (br.length_ft / FEET_PER_MILE) / self.z_base(br.from_bus)
        elif kind == "switches":
            for p in br.phases:
                z[p, p] = br.r_ohm / self.z_base(br.from_bus)
        elif kind == "transformers":
            z_own = (br.r_pct + 1j * br.x_pct) / 100.0
            scale = self.s_base_mva * 1000.0 / (br.kva / 3.0)
            for p in br.phases:
                z[p, p] = z_own * scale
        return z

    # ----------------------------------------------------------------------------------- vectors over rows
    def nominal_loads(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-row (p, q) consumption in p.u. at nominal: constant-power equivalent at 1 p.u. voltage.

        Delta loads become wye equivalents exactly at balanced nominal voltages: a branch load S_ij
        (branch k joins phases k and k+1) gives S_ij/sqrt3 * e^{-j30deg} to phase k and
        S_ij/sqrt3 * e^{+j30deg} to phase k+1 (a balanced 3-phase delta load gives S_ij per phase).
        Capacitors are not included (see :meth:`capacitor_q`).
        """
        idx = self.row_index()
        s = np.zeros(len(self.rows), dtype=complex)
        for ld in self.loads:
            for k in range(3):
                sk = (ld.kw[k] + 1j * ld.kvar[k]) / (1000.0 * self.s_base_mva)
                if sk == 0:
                    continue
                if ld.conn == "wye":
                    s[idx[(ld.bus, k)]] += sk
                else:
                    s[idx[(ld.bus, k)]] += sk * _DELTA_SPLIT[0]
                    s[idx[(ld.bus, (k + 1) % 3)]] += sk * _DELTA_SPLIT[1]
        return s.real.copy(), s.imag.copy()

    def capacitor_q(self) -> np.ndarray:
        """Per-row capacitor reactive injection (p.u., positive into the network) at 1 p.u. voltage."""
        idx = self.row_index()
        q = np.zeros(len(self.rows))
        for c in self.capacitors:
            for k in range(3):
                if c.kvar[k]:
                    q[idx[(c.bus, k)]] += c.kvar[k] / (1000.0 * self.s_base_mva)
        return q

    def pv_rows(self) -> np.ndarray:
        """Per-row PV peak output (p.u.)."""
        idx = self.row_index()
        out = np.zeros(len(self.rows))
        for p in self.pv:
            for k in p.phases:
                out[idx[(p.bus, k)]] += p.kw_peak_per_phase / (1000.0 * self.s_base_mva)
        return out

    def battery_matrix(self) -> np.ndarray:
        """(n_rows, n_batteries): 1 where battery b injects its per-phase power."""
        idx = self.row_index()
        out = np.zeros((len(self.rows), len(self.batteries)))
        for j, b in enumerate(self.batteries):
            for k in b.phases:
                out[idx[(b.bus, k)], j] = 1.0
        return out

    def published_vector(self) -> np.ndarray:
        """Per-row published voltage magnitude (NaN where none is published, e.g. bus 670)."""
        idx = self.row_index()
        out = np.full(len(self.rows), np.nan)
        for bus, vals in self.published_voltages.items():
            for k, v in enumerate(vals):
                if v is not None and bus != self.source_bus:
                    out[idx[(bus, k)]] = v
        return out

    # ----------------------------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        def m(a):
            return [list(r) for r in a]

        return {
            "name": self.name,
            "source": self.source,
            "source_bus": self.source_bus,
            "v_source_pu": self.v_source_pu,
            "s_base_mva": self.s_base_mva,
            "frequency_hz": self.frequency_hz,
            "bus_kv_ll": dict(self.bus_kv_ll),
            "line_configs": {
                k: {"phases": _letters(c.phases), "r": m(c.r), "x": m(c.x), "b_us": m(c.b_us)}
                for k, c in self.line_configs.items()
            },
            "regulators": [
                {"name": r.name, "from_bus": r.from_bus, "to_bus": r.to_bus, "phases": _letters(r.phases),
                 "taps": list(r.taps)}
                for r in self.regulators
            ],
            "lines": [
                {"name": ln.name, "from_bus": ln.from_bus, "to_bus": ln.to_bus, "config": ln.config,
                 "length_ft": ln.length_ft}
                for ln in self.lines
            ],
            "switches": [
                {"name": s.name, "from_bus": s.from_bus, "to_bus": s.to_bus, "phases": _letters(s.phases),
                 "r_ohm": s.r_ohm}
                for s in self.switches
            ],
            "transformers": [
                {"name": t.name, "from_bus": t.from_bus, "to_bus": t.to_bus, "phases": _letters(t.phases),
                 "kva": t.kva, "kv_from": t.kv_from, "kv_to": t.kv_to, "r_pct": t.r_pct, "x_pct": t.x_pct}
                for t in self.transformers
            ],
            "loads": [
                {"name": ld.name, "bus": ld.bus, "conn": ld.conn, "model": ld.model, "kw": list(ld.kw),
                 "kvar": list(ld.kvar)}
                for ld in self.loads
            ],
            "capacitors": [{"name": c.name, "bus": c.bus, "kvar": list(c.kvar)} for c in self.capacitors],
            "published_voltages": {
                "source": self.published_source,
                "values": {k: list(v) for k, v in self.published_voltages.items()},
            },
            "v_min": self.v_min,
            "v_max": self.v_max,
            "batteries": [
                {"bus": b.bus, "phases": _letters(b.phases), "p_max": b.p_max, "e_max": b.e_max,
                 "e_min": b.e_min, "e0": b.e0, "eta_c": b.eta_c, "eta_d": b.eta_d}
                for b in self.batteries
            ],
            "pv": [
                {"bus": p.bus, "phases": _letters(p.phases), "kw_peak_per_phase": p.kw_peak_per_phase}
                for p in self.pv
            ],
            "notes": self.notes,
        }

    def to_json(self, path: str | Path) -> None:
        """Write the network as JSON (readable by :meth:`from_json`)."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def from_json(cls, path: str | Path) -> Network:
        """Read a network from JSON (layout of ``feeders/ieee13.json``)."""
        try:
            d = json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(d)

    @classmethod
    def from_dict(cls, d: dict) -> Network:
        """Build and validate a network from the JSON layout; errors name the offending field."""
        if not isinstance(d, dict):
            raise ValueError("network: the JSON top level must be an object")

        def req(obj, key, where):
            if key not in obj:
                raise ValueError(f"{where}: missing field {key!r}")
            return obj[key]

        def items(key):
            v = d.get(key, [])
            if not isinstance(v, list):
                raise ValueError(f"{key}: must be a list")
            return v

        configs = {}
        for k, c in req(d, "line_configs", "network").items():
            w = f"line_configs[{k!r}]"
            configs[str(k)] = LineConfig(
                phases=_phases(req(c, "phases", w), f"{w}.phases"),
                r=_matrix3(req(c, "r", w), f"{w}.r"),
                x=_matrix3(req(c, "x", w), f"{w}.x"),
                b_us=_matrix3(c.get("b_us", np.zeros((3, 3))), f"{w}.b_us"),
            )
            absent = [p for p in range(3) if p not in configs[str(k)].phases]
            for name in ("r", "x", "b_us"):
                a = np.asarray(getattr(configs[str(k)], name))
                if np.any(a[absent, :] != 0) or np.any(a[:, absent] != 0):
                    raise ValueError(f"{w}.{name}: entries of absent phases must be 0")
        lines = []
        for i, ln in enumerate(items("lines")):
            w = f"lines[{i}]"
            lines.append(Line(
                name=str(req(ln, "name", w)), from_bus=str(req(ln, "from_bus", w)),
                to_bus=str(req(ln, "to_bus", w)), config=str(req(ln, "config", w)),
                length_ft=_finite(req(ln, "length_ft", w), f"{w}.length_ft", positive=True),
            ))
        switches = []
        for i, s in enumerate(items("switches")):
            w = f"switches[{i}]"
            switches.append(Switch(
                name=str(req(s, "name", w)), from_bus=str(req(s, "from_bus", w)),
                to_bus=str(req(s, "to_bus", w)),
                phases=_phases(req(s, "phases", w), f"{w}.phases"),
                r_ohm=_finite(s.get("r_ohm", 1e-4), f"{w}.r_ohm", positive=True),
            ))
        regulators = []
        for i, r in enumerate(items("regulators")):
            w = f"regulators[{i}]"
            taps = _vec3(req(r, "taps", w), f"{w}.taps")
            if any(t <= 0 for t in taps):
                raise ValueError(f"{w}.taps: must be > 0, got {taps}")
            regulators.append(Regulator(
                name=str(req(r, "name", w)), from_bus=str(req(r, "from_bus", w)),
                to_bus=str(req(r, "to_bus", w)),
                phases=_phases(req(r, "phases", w), f"{w}.phases"), taps=taps,
            ))
        transformers = []
        for i, t in enumerate(items("transformers")):
            w = f"transformers[{i}]"
            transformers.append(Transformer(
                name=str(req(t, "name", w)), from_bus=str(req(t, "from_bus", w)),
                to_bus=str(req(t, "to_bus", w)),
                phases=_phases(req(t, "phases", w), f"{w}.phases"),
                kva=_finite(req(t, "kva", w), f"{w}.kva", positive=True),
                kv_from=_finite(req(t, "kv_from", w), f"{w}.kv_from", positive=True),
                kv_to=_finite(req(t, "kv_to", w), f"{w}.kv_to", positive=True),
                r_pct=_finite(req(t, "r_pct", w), f"{w}.r_pct", nonneg=True),
                x_pct=_finite(req(t, "x_pct", w), f"{w}.x_pct", nonneg=True),
            ))
        loads = []
        for i, ld in enumerate(items("loads")):
            w = f"loads[{i}]"
            loads.append(Load(
                name=str(req(ld, "name", w)), bus=str(req(ld, "bus", w)), conn=str(req(ld, "conn", w)),
                model=str(req(ld, "model", w)), kw=_vec3(req(ld, "kw", w), f"{w}.kw"),
                kvar=_vec3(req(ld, "kvar", w), f"{w}.kvar"),
            ))
        caps = []
        for i, c in enumerate(items("capacitors")):
            w = f"capacitors[{i}]"
            caps.append(Capacitor(name=str(req(c, "name", w)), bus=str(req(c, "bus", w)),
                                  kvar=_vec3(req(c, "kvar", w), f"{w}.kvar", nonneg=True)))
        batteries = []
        for i, b in enumerate(items("batteries")):
            w = f"batteries[{i}]"
            batteries.append(BatterySpec(
                bus=str(req(b, "bus", w)), phases=_phases(req(b, "phases", w), f"{w}.phases"),
                p_max=_finite(req(b, "p_max", w), f"{w}.p_max", nonneg=True),
                e_max=_finite(req(b, "e_max", w), f"{w}.e_max", nonneg=True),
                e_min=_finite(req(b, "e_min", w), f"{w}.e_min", nonneg=True),
                e0=_finite(req(b, "e0", w), f"{w}.e0", nonneg=True),
                eta_c=_finite(b.get("eta_c", 0.95), f"{w}.eta_c"),
                eta_d=_finite(b.get("eta_d", 0.95), f"{w}.eta_d"),
            ))
        pv = []
        for i, p in enumerate(items("pv")):
            w = f"pv[{i}]"
            kw = _finite(req(p, "kw_peak_per_phase", w), f"{w}.kw_peak_per_phase", nonneg=True)
            pv.append(PVSpec(bus=str(req(p, "bus", w)), phases=_phases(req(p, "phases", w), f"{w}.phases"),
                             kw_peak_per_phase=kw))
        pub = d.get("published_voltages", {}) or {}
        pub_vals = {}
        for bus, vals in (pub.get("values", {}) or {}).items():
            if not isinstance(vals, list) or len(vals) != 3:
                raise ValueError(f"published_voltages[{bus!r}]: must be 3 values (a, b, c; null if absent)")
            pub_vals[str(bus)] = tuple(None if v is None else _finite(v, f"published_voltages[{bus!r}]")
                                       for v in vals)
        return cls(
            name=str(req(d, "name", "network")),
            source_bus=str(req(d, "source_bus", "network")),
            v_min=_finite(req(d, "v_min", "network"), "v_min", positive=True),
            v_max=_finite(req(d, "v_max", "network"), "v_max", positive=True),
            s_base_mva=_finite(d.get("s_base_mva", 1.0), "s_base_mva", positive=True),
            batteries=tuple(batteries),
            pv=tuple(pv),
            bus_kv_ll={str(k): _finite(v, f"bus_kv_ll[{k!r}]", positive=True)
                       for k, v in req(d, "bus_kv_ll", "network").items()},
            line_configs=configs,
            lines=tuple(lines),
            switches=tuple(switches),
            regulators=tuple(regulators),
            transformers=tuple(transformers),
            loads=tuple(loads),
            capacitors=tuple(caps),
            v_source_pu=_finite(d.get("v_source_pu", 1.0), "v_source_pu", positive=True),
            frequency_hz=_finite(d.get("frequency_hz", 60.0), "frequency_hz", positive=True),
            published_voltages=pub_vals,
            published_source=str(pub.get("source", "")),
            source=str(d.get("source", "")),
            notes=str(d.get("notes", "")),
        )


def ieee13() -> Network:
    """The packaged IEEE 13-node test feeder with the case-study PV, batteries and limits."""
    return Network.from_json(Path(__file__).parent / "feeders" / "ieee13.json")


# ------------------------------------------------------------------------------------------ LinDistFlow
@dataclass(frozen=True)
class LinearFlow:
    """w = w_src + R @ p_inj + X @ q_inj per row (injections p.u., positive into the network)."""

    rows: tuple[tuple[str, int], ...]
    w_src: np.ndarray
    R: np.ndarray
    X: np.ndarray

    def voltages_sq(self, p_inj: np.ndarray, q_inj: np.ndarray) -> np.ndarray:
        """Squared voltage magnitudes (..., n_rows) for injections (..., n_rows)."""
        p = np.asarray(p_inj, dtype=float)
        q = np.asarray(q_inj, dtype=float)
        n = len(self.rows)
        if p.shape[-1:] != (n,) or q.shape[-1:] != (n,):
            raise ValueError(f"p_inj/q_inj: last axis must have {n} rows, got {p.shape} and {q.shape}")
        return self.w_src + p @ self.R.T + q @ self.X.T


def lindistflow(net: Network, *, tap_coupling: bool = False) -> LinearFlow:
    """The lossless 3-phase LinDistFlow of ``net`` (see the module docstring for the regulator)."""
    idx = net.row_index()
    n = len(net.rows)
    tap = {net.source_bus: np.full(3, net.v_source_pu)}
    edge_mp: dict[str, np.ndarray] = {}
    edge_mq: dict[str, np.ndarray] = {}
    for bus in net._bfs()[1:]:
        par = net.parent_of(bus)
        kind, br = next((k, b) for k, _, b in net._branches() if b.to_bus == bus)
        a = tap[par].copy()
        if kind == "regulators":
            for p in br.phases:
                a[p] = a[p] * br.taps[p]
        tap[bus] = a
        z = net.branch_impedance_pu(kind, br)
        mp, mq = m_p(z), m_q(z)
        if tap_coupling:
            d = tap[par] / net.v_source_pu
            mp = mp * d[:, None] / d[None, :]
            mq = mq * d[:, None] / d[None, :]
        edge_mp[bus], edge_mq[bus] = mp, mq
    path: dict[str, list[str]] = {}
    for bus in net._bfs()[1:]:
        par = net.parent_of(bus)
        path[bus] = (path.get(par, []) if par != net.source_bus else []) + [bus]
    R = np.zeros((n, n))
    X = np.zeros((n, n))
    for (bj, pj), i in idx.items():
        pj_set = set(path[bj])
        for (bk, pk), k in idx.items():
            for e in path[bk]:
                if e in pj_set:
                    R[i, k] += edge_mp[e][pj, pk]
                    X[i, k] += edge_mq[e][pj, pk]
    w_src = np.array([tap[b][p] ** 2 for b, p in net.rows])
    return LinearFlow(rows=net.rows, w_src=w_src, R=R, X=X)
