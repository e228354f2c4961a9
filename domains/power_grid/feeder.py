"""Radial 3-phase feeder description and its LinDistFlow (linearised, lossless) voltage model.

The feeder is plain data: a frozen dataclass that round-trips through JSON, so users can swap in
their own network without touching code. Conventions (``reference/power_grid.md`` section 1):
edges are oriented parent -> child, injections are positive into the network, powers are per unit
on ``s_base_mva`` per phase, voltages are per unit of the line-to-neutral base, and the voltage
limits apply to squared magnitudes ``w = |V|^2``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

ALPHA = np.exp(-2j * np.pi / 3)
PHASE_VECTOR = np.array([1.0, ALPHA, ALPHA**2])
#: gamma = a a^H: the 120-degree coupling of balanced phase voltages.
GAMMA = np.outer(PHASE_VECTOR, PHASE_VECTOR.conj())

#: IEEE-13 line configuration 601 phase impedance matrix (Kron-reduced), ohm per mile.
CONFIG_601_R = (
    (0.3465, 0.1560, 0.1580),
    (0.1560, 0.3375, 0.1535),
    (0.1580, 0.1535, 0.3414),
)
CONFIG_601_X = (
    (1.0179, 0.5017, 0.4236),
    (0.5017, 1.0478, 0.3849),
    (0.4236, 0.3849, 1.0348),
)

FEET_PER_MILE = 5280.0


@dataclass(frozen=True)
class Line:
    """One line segment parent -> child; impedance = line code matrix (ohm/mile) times length."""

    parent: int
    child: int
    length_ft: float
    code: str = "601"


@dataclass(frozen=True)
class Battery:
    """A 3-phase battery with equal per-phase power and one state of charge for the unit.

    Powers are per unit per phase (p.u. of ``s_base_mva``); energies are in p.u.-hours of the
    3-phase unit (so with a 1 MVA base, MWh). ``e0`` is the initial and final energy.
    """

    node: int
    p_max: float
    e_max: float
    e_min: float
    e0: float
    eta_c: float = 0.95
    eta_d: float = 0.95


@dataclass(frozen=True)
class Feeder:
    """A radial 3-phase feeder: topology, line codes, per-phase loads, batteries and limits.

    ``p_load``/``q_load`` are nominal per-phase loads (p.u.), one row ``[a, b, c]`` per node
    (node 0, the substation, has no load); ``load_profile`` scales them hour by hour (wraps).
    """

    n_nodes: int
    lines: tuple[Line, ...]
    p_load: tuple[tuple[float, float, float], ...]
    q_load: tuple[tuple[float, float, float], ...]
    batteries: tuple[Battery, ...]
    load_profile: tuple[float, ...]
    line_codes: dict[str, dict[str, tuple[tuple[float, ...], ...]]] = field(
        default_factory=lambda: {"601": {"r": CONFIG_601_R, "x": CONFIG_601_X}}
    )
    v_ln_kv: float = 4.16 / np.sqrt(3.0)
    s_base_mva: float = 1.0
    v0: float = 1.0
    v_min: float = 0.95
    v_max: float = 1.05
    dt_h: float = 1.0

    def __post_init__(self) -> None:
        n = self.n_nodes
        if n < 2:
            raise ValueError(f"n_nodes must be >= 2, got {n}")
        if len(self.lines) != n - 1:
            raise ValueError(
                f"lines: a radial feeder with {n} nodes needs {n - 1} lines, got {len(self.lines)}"
            )
        children = sorted(ln.child for ln in self.lines)
        if children != list(range(1, n)):
            raise ValueError("lines: every node 1..n_nodes-1 must be the child of exactly one line")
        for ln in self.lines:
            if not 0 <= ln.parent < n:
                raise ValueError(f"lines: parent {ln.parent} out of range")
            if ln.length_ft <= 0:
                raise ValueError(f"lines: length_ft must be > 0 (line {ln.parent}->{ln.child})")
            if ln.code not in self.line_codes:
                raise ValueError(f"lines: unknown line code {ln.code!r}")
        self._check_tree()
        for name in ("p_load", "q_load"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be a finite ({n}, 3) table, got shape {arr.shape}")
        prof = np.asarray(self.load_profile, dtype=float)
        if prof.ndim != 1 or prof.size == 0 or np.any(prof < 0) or not np.all(np.isfinite(prof)):
            raise ValueError(
                "load_profile must be a non-empty 1-D sequence of finite nonneg factors"
            )
        if not 0 < self.v_min < self.v_max:
            raise ValueError(
                f"v_min/v_max must satisfy 0 < v_min < v_max, got {self.v_min}, {self.v_max}"
            )
        if self.dt_h <= 0:
            raise ValueError(f"dt_h must be > 0, got {self.dt_h}")
        for b in self.batteries:
            if not 1 <= b.node < n:
                raise ValueError(f"batteries: node {b.node} must be a non-substation node")
            if b.p_max < 0 or not (0 <= b.e_min <= b.e0 <= b.e_max):
                raise ValueError(
                    f"batteries: need p_max >= 0 and 0 <= e_min <= e0 <= e_max (node {b.node})"
                )
            if not (0 < b.eta_c <= 1 and 0 < b.eta_d <= 1):
                raise ValueError(f"batteries: efficiencies must lie in (0, 1] (node {b.node})")

    def _check_tree(self) -> None:
        parent = self.parent_of()
        for j in range(1, self.n_nodes):
            seen, k = set(), j
            while k != 0:
                if k in seen:
                    raise ValueError(
                        f"lines: cycle through node {j}; the feeder must be a tree rooted at 0"
                    )
                seen.add(k)
                k = parent[k]

    # ----------------------------------------------------------------------------------- topology
    def parent_of(self) -> dict[int, int]:
        """Map child node -> parent node."""
        return {ln.child: ln.parent for ln in self.lines}

    def path(self, j: int) -> list[int]:
        """Children of the edges on the path root -> j (each edge is named by its child node)."""
        parent, out = self.parent_of(), []
        while j != 0:
            out.append(j)
            j = parent[j]
        return out[::-1]

    def order(self) -> list[int]:
        """Non-root nodes in breadth-first order (every parent before its children)."""
        kids: dict[int, list[int]] = {}
        for ln in self.lines:
            kids.setdefault(ln.parent, []).append(ln.child)
        out, frontier = [], [0]
        while frontier:
            nxt = []
            for i in frontier:
                for c in sorted(kids.get(i, [])):
                    out.append(c)
                    nxt.append(c)
            frontier = nxt
        return out

    # ----------------------------------------------------------------------------------- impedances
    @property
    def z_base(self) -> float:
        """Impedance base in ohm: V_LN^2 / S_base,1phase."""
        return self.v_ln_kv**2 / self.s_base_mva

    def z_pu(self, child: int) -> np.ndarray:
        """3x3 complex per-unit impedance of the line feeding ``child``."""
        ln = next(ln for ln in self.lines if ln.child == child)
        code = self.line_codes[ln.code]
        z_ohm_mile = np.asarray(code["r"], float) + 1j * np.asarray(code["x"], float)
        return z_ohm_mile * (ln.length_ft / FEET_PER_MILE) / self.z_base

    def loads(self, hours: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Per-phase loads (p, q), each (H, n, 3), at the given hours (``load_profile`` wraps)."""
        h = np.atleast_1d(np.asarray(hours, dtype=int)) % len(self.load_profile)
        f = np.asarray(self.load_profile, float)[h][:, None, None]
        return f * np.asarray(self.p_load, float)[None], f * np.asarray(self.q_load, float)[None]

    # ----------------------------------------------------------------------------------- JSON
    def to_json(self, path: str | Path) -> None:
        """Write the feeder as JSON (readable by :meth:`from_json`)."""
        Path(path).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def from_json(cls, path: str | Path) -> Feeder:
        """Read a feeder written by :meth:`to_json` (or by hand in the same layout)."""
        d = json.loads(Path(path).read_text())
        return cls.from_dict(d)

    @classmethod
    def from_dict(cls, d: dict) -> Feeder:
        """Build a feeder from plain lists/dicts (JSON layout)."""
        d = dict(d)
        d["lines"] = tuple(Line(**ln) for ln in d["lines"])
        d["batteries"] = tuple(Battery(**b) for b in d["batteries"])
        d["p_load"] = tuple(tuple(map(float, r)) for r in d["p_load"])
        d["q_load"] = tuple(tuple(map(float, r)) for r in d["q_load"])
        d["load_profile"] = tuple(map(float, d["load_profile"]))
        if "line_codes" in d:
            d["line_codes"] = {
                k: {m: tuple(tuple(map(float, r)) for r in v[m]) for m in ("r", "x")}
                for k, v in d["line_codes"].items()
            }
        return cls(**d)


def default_feeder() -> Feeder:
    """The paper's 7-node binary tree (0 -> 1, 2; 1 -> 3, 4; 2 -> 5, 6) with config-601 lines.

    Unbalanced residential-style loads (about 3.1 MW at the evening peak) and four 300 kW / 1.2 MWh
    batteries at the leaves (SOC window 10-100 %, start and end at 50 %).
    """
    lines = (
        Line(0, 1, 3000.0),
        Line(0, 2, 3800.0),
        Line(1, 3, 2200.0),
        Line(1, 4, 1800.0),
        Line(2, 5, 2700.0),
        Line(2, 6, 1500.0),
    )
    p_load = (
        (0.0, 0.0, 0.0),
        (0.120, 0.090, 0.150),
        (0.100, 0.140, 0.080),
        (0.220, 0.160, 0.190),
        (0.140, 0.200, 0.120),
        (0.170, 0.130, 0.230),
        (0.190, 0.220, 0.140),
    )
    q_load = tuple(tuple(round(0.45 * p, 4) for p in row) for row in p_load)
    # Residential daily shape: night trough, morning shoulder, evening peak (1 = nominal).
    profile = (
        0.55,
        0.50,
        0.48,
        0.47,
        0.48,
        0.55,
        0.68,
        0.80,
        0.85,
        0.82,
        0.80,
        0.78,
        0.76,
        0.75,
        0.77,
        0.82,
        0.90,
        1.00,
        1.08,
        1.10,
        1.05,
        0.95,
        0.80,
        0.65,
    )
    batteries = tuple(
        Battery(node=j, p_max=0.1, e_max=1.2, e_min=0.12, e0=0.6) for j in (3, 4, 5, 6)
    )
    return Feeder(
        n_nodes=7,
        lines=lines,
        p_load=p_load,
        q_load=q_load,
        batteries=batteries,
        load_profile=profile,
    )


@dataclass(frozen=True)
class LinDistFlow:
    """Linear map from per-phase injections to squared voltages, w = w0 + R p_inj + X q_inj.

    Rows/columns are (node, phase) for the non-root nodes 1..n-1: row ``3*(j-1)+phi``.
    Built from w_j = w_i - M_P(z_ij) P_ij - M_Q(z_ij) Q_ij with P_ij = -sum_{k in T_j} p_inj_k, so
    R[j, k] = sum over edges on both root paths of j and k of M_P(edge) (same for X with M_Q).
    """

    w0: float
    R: np.ndarray
    X: np.ndarray

    @classmethod
    def from_feeder(cls, feeder: Feeder) -> LinDistFlow:
        n = feeder.n_nodes - 1
        R = np.zeros((3 * n, 3 * n))
        X = np.zeros((3 * n, 3 * n))
        mp = {c: m_p(feeder.z_pu(c)) for c in range(1, feeder.n_nodes)}
        mq = {c: m_q(feeder.z_pu(c)) for c in range(1, feeder.n_nodes)}
        paths = {j: set(feeder.path(j)) for j in range(1, feeder.n_nodes)}
        for j in range(1, feeder.n_nodes):
            for k in range(1, feeder.n_nodes):
                for e in paths[j] & paths[k]:
                    R[3 * (j - 1) : 3 * j, 3 * (k - 1) : 3 * k] += mp[e]
                    X[3 * (j - 1) : 3 * j, 3 * (k - 1) : 3 * k] += mq[e]
        return cls(w0=feeder.v0**2, R=R, X=X)

    def voltages_sq(self, p_inj: np.ndarray, q_inj: np.ndarray) -> np.ndarray:
        """Squared voltage magnitudes (..., n-1, 3) for injections (..., n-1, 3) at nodes 1..n-1."""
        shp = p_inj.shape
        p = p_inj.reshape(*shp[:-2], -1)
        q = q_inj.reshape(*shp[:-2], -1)
        w = self.w0 + p @ self.R.T + q @ self.X.T
        return w.reshape(shp)


def m_p(z: np.ndarray) -> np.ndarray:
    """M_P(z) = 2 Re(gamma o conj(z)): sensitivity of the squared-voltage drop to real flow."""
    return 2.0 * np.real(GAMMA * np.conj(z))


def m_q(z: np.ndarray) -> np.ndarray:
    """M_Q(z) = -2 Im(gamma o conj(z)): sensitivity of the squared-voltage drop to reactive flow."""
    return -2.0 * np.imag(GAMMA * np.conj(z))


if __name__ == "__main__":  # write the default feeder as a JSON template to edit
    import sys

    target = sys.argv[1] if len(sys.argv) > 1 else "feeder.json"
    default_feeder().to_json(target)
    print(f"wrote the default 7-node feeder to {target}")
