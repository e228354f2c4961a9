"""The same network in OpenDSS (``opendssdirect.py``): the nonlinear power flow that checks LinDistFlow.

The DSS circuit is generated from the :class:`~tbro_domains.power_grid.network.Network` (one source of truth):

* a stiff 3-phase source at the source bus (``pu = v_source_pu``, MVAsc3 = 2e7: the published IEEE-13
  case starts at 1.0 p.u. at 650, which IEEE13Nodeckt.dss obtains by stiffening its source);
* regulators as single-phase low-impedance transformers (XHL = 0.01 %, %LoadLoss = 0.01, as
  IEEE13Nodeckt.dss) with the taps fixed and no RegControl;
* one LineCode per configuration (R, X in ohm/mile, C in nF/mile from the susceptance), lines over the
  configuration's phases; switches as a 1-ohm-per-unit-length line of length ``r_ohm``;
* XFM-1 as a grounded-wye 2-winding transformer (%R split half per winding, XHL = X %);
* loads with their published models (PQ -> model 1, Z -> 2, I -> 5), wye per phase or delta per branch,
  each with Vminpu = 0.80 / Vmaxpu = 1.20 so that the model does not switch to constant impedance in the
  study range; capacitors as wye capacitor banks;
* one "injection" load per row (model 1, constant P and Q, initially 0 kW): PV (unity power factor),
  battery and any extra per-row p/q enter it as negative consumption. Each hour sets every load's
  kW/kvar by element (published loads times ``load_scale``; injections as they are) on the one compiled
  circuit and solves from the previous hour's solution (results do not depend on the hour order:
  reversing 2000 hours changes |V| by < 3e-8). About 0.3-0.4 ms per hour on this machine.

Voltages are read with ``Circuit.AllBusMagPu`` (p.u. of each bus's base, 634 on 0.48 kV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbro_domains.power_grid.network import PHASE_LETTERS, Network

try:  # pragma: no cover - import guard
    import opendssdirect as dss
except ImportError:  # pragma: no cover
    dss = None

_MODEL = {"PQ": 1, "Z": 2, "I": 5}
_VMIN_PU, _VMAX_PU = 0.80, 1.20


class PowerFlowError(RuntimeError):
    """OpenDSS did not converge (or the circuit failed to build)."""


@dataclass(frozen=True)
class DayFlow:
    """Results of :meth:`OpenDSSFeeder.solve_day` for T hours."""

    v: np.ndarray  # (T, n_rows) voltage magnitudes, p.u.
    losses_kw: np.ndarray  # (T,)
    substation_kw: np.ndarray  # (T,) power drawn from the source (all phases), kW
    converged: np.ndarray  # (T,) bool


def _nodes(phases) -> str:
    return "".join(f".{p + 1}" for p in phases)


def _lower_tri(m: np.ndarray) -> str:
    return " | ".join(" ".join(f"{m[i, j]:.10g}" for j in range(i + 1)) for i in range(m.shape[0]))


def dss_script(net: Network) -> list[str]:
    """The DSS commands that build ``net`` (no Solve)."""
    sb = net.source_bus
    kv_src = net.bus_kv_ll[sb]
    cmds = [
        "Clear",
        f"Set DefaultBaseFrequency={net.frequency_hz:g}",
        f"New Circuit.{net.name} basekv={kv_src:g} pu={net.v_source_pu:.10g} phases=3 bus1={sb} angle=0 "
        "MVAsc3=20000000 MVAsc1=21000000",
    ]
    for r in net.regulators:
        kv = net.bus_kv_ll[r.from_bus] / np.sqrt(3.0)
        for p in r.phases:
            nm = f"{r.name}_{PHASE_LETTERS[p]}"
            cmds.append(
                f"New Transformer.{nm} phases=1 windings=2 XHL=0.01 kVAs=[1666 1666] %LoadLoss=0.01 "
                f"Buses=[{r.from_bus}.{p + 1} {r.to_bus}.{p + 1}] kVs=[{kv:.6g} {kv:.6g}] "
                f"Taps=[1.0 {r.taps[p]:.10g}]"
            )
    w = 2 * np.pi * net.frequency_hz
    for name, c in net.line_configs.items():
        ph = list(c.phases)
        r = np.asarray(c.r)[np.ix_(ph, ph)]
        x = np.asarray(c.x)[np.ix_(ph, ph)]
        cn = np.asarray(c.b_us)[np.ix_(ph, ph)] / w * 1e3  # microS/mile -> nF/mile
        cmds.append(
            f"New LineCode.lc{name} nphases={len(ph)} BaseFreq={net.frequency_hz:g} units=mi "
            f"rmatrix=({_lower_tri(r)}) xmatrix=({_lower_tri(x)}) cmatrix=({_lower_tri(cn)})"
        )
    for ln in net.lines:
        ph = net.line_configs[ln.config].phases
        cmds.append(
            f"New Line.l{ln.name} phases={len(ph)} bus1={ln.from_bus}{_nodes(ph)} "
            f"bus2={ln.to_bus}{_nodes(ph)} "
            f"LineCode=lc{ln.config} length={ln.length_ft:.10g} units=ft"
        )
    for s in net.switches:
        cmds.append(
            f"New Line.s{s.name} phases={len(s.phases)} bus1={s.from_bus}{_nodes(s.phases)} "
            f"bus2={s.to_bus}{_nodes(s.phases)} switch=y r1={s.r_ohm:.10g} r0={s.r_ohm:.10g} x1=0 x0=0 "
            "c1=0 c0=0 length=1 units=none"
        )
    for t in net.transformers:
        ph = _nodes(t.phases)
        cmds.append(
            f"New Transformer.{t.name} phases={len(t.phases)} windings=2 XHL={t.x_pct:.10g} "
            f"wdg=1 bus={t.from_bus}{ph} conn=wye kv={t.kv_from:.10g} kva={t.kva:.10g} %r={t.r_pct / 2:.10g} "
            f"wdg=2 bus={t.to_bus}{ph} conn=wye kv={t.kv_to:.10g} kva={t.kva:.10g} %r={t.r_pct / 2:.10g}"
        )
    for ld in net.loads:
        kv_ll = net.bus_kv_ll[ld.bus]
        for k in range(3):
            if ld.kw[k] == 0 and ld.kvar[k] == 0:
                continue
            if ld.conn == "wye":
                bus, conn, kv = f"{ld.bus}.{k + 1}", "wye", kv_ll / np.sqrt(3.0)
                tag = PHASE_LETTERS[k]
            else:
                k2 = (k + 1) % 3
                bus, conn, kv = f"{ld.bus}.{k + 1}.{k2 + 1}", "delta", kv_ll
                tag = PHASE_LETTERS[k] + PHASE_LETTERS[k2]
            cmds.append(
                f"New Load.ld_{ld.name}_{tag} bus1={bus} phases=1 conn={conn} model={_MODEL[ld.model]} "
                f"kV={kv:.8g} kW={ld.kw[k]:.10g} kvar={ld.kvar[k]:.10g} Vminpu={_VMIN_PU} Vmaxpu={_VMAX_PU}"
            )
    for c in net.capacitors:
        kv = net.bus_kv_ll[c.bus] / np.sqrt(3.0)
        for k in range(3):
            if c.kvar[k]:
                cmds.append(
                    f"New Capacitor.{c.name}_{PHASE_LETTERS[k]} bus1={c.bus}.{k + 1} phases=1 "
                    f"kvar={c.kvar[k]:.10g} kV={kv:.8g}"
                )
    for bus, p in net.rows:
        kv = net.bus_kv_ll[bus] / np.sqrt(3.0)
        cmds.append(
            f"New Load.inj_{bus}_{PHASE_LETTERS[p]} bus1={bus}.{p + 1} phases=1 conn=wye model=1 kV={kv:.8g} "
            f"kW=0 kvar=0 Vminpu={_VMIN_PU} Vmaxpu={_VMAX_PU}"
        )
    bases = sorted({float(v) for v in net.bus_kv_ll.values()}, reverse=True)
    cmds += [
        f"Set VoltageBases=[{' '.join(f'{b:g}' for b in bases)}]",
        "CalcVoltageBases",
        "Set ControlMode=OFF",
        "Set MaxIterations=100",
        "Set Tolerance=0.0000001",
    ]
    return cmds


class OpenDSSFeeder:
    """One compiled OpenDSS circuit of ``net``; per hour only the load and injection kW/kvar change.

    OpenDSS keeps one active circuit per process: constructing a second ``OpenDSSFeeder`` recompiles
    (each method re-compiles first if another instance compiled since).
    """

    _active: int | None = None

    def __init__(self, net: Network):
        if dss is None:  # pragma: no cover
            raise ImportError("OpenDSSFeeder needs opendssdirect.py (pip install 'tbro[power_grid]')")
        self.net = net
        self._script = dss_script(net)
        n = len(net.rows)
        self._inj_names = [f"inj_{b}_{PHASE_LETTERS[p]}".lower() for b, p in net.rows]
        self._compile()
        self._base_kw = self._base_kvar = None
        names = [s.lower() for s in dss.Loads.AllNames()]
        self._load_names = [s for s in names if s.startswith("ld_")]
        kw, kvar = [], []
        for nm in self._load_names:
            dss.Loads.Name(nm)
            kw.append(dss.Loads.kW())
            kvar.append(dss.Loads.kvar())
        self._base_kw, self._base_kvar = np.array(kw), np.array(kvar)
        self._n = n

    def _compile(self) -> None:
        for c in self._script:
            dss.Text.Command(c)
            err = dss.Error.Description() if hasattr(dss, "Error") else ""
            if err:  # pragma: no cover - a bad generated command
                raise PowerFlowError(f"OpenDSS rejected {c!r}: {err}")
        node_names = [s.lower() for s in dss.Circuit.AllNodeNames()]
        pos = {s: i for i, s in enumerate(node_names)}
        try:
            self._vidx = np.array([pos[f"{b}.{p + 1}".lower()] for b, p in self.net.rows])
        except KeyError as e:  # pragma: no cover
            raise PowerFlowError(f"OpenDSS has no node {e}") from None
        OpenDSSFeeder._active = id(self)

    def _ensure(self) -> None:
        if OpenDSSFeeder._active != id(self):
            self._compile()

    # ------------------------------------------------------------------------------- one hour
    def _set(self, load_scale: float, p_inj_kw: np.ndarray, q_inj_kvar: np.ndarray) -> None:
        for nm, kw, kvar in zip(self._load_names, self._base_kw, self._base_kvar, strict=True):
            dss.Loads.Name(nm)
            dss.Loads.kW(kw * load_scale)
            dss.Loads.kvar(kvar * load_scale)
        for nm, kw, kvar in zip(self._inj_names, p_inj_kw, q_inj_kvar, strict=True):
            dss.Loads.Name(nm)
            dss.Loads.kW(-float(kw))
            dss.Loads.kvar(-float(kvar))

    def solve_base(self) -> dict[tuple[str, int], float]:
        """|V| (p.u.) per (bus, phase) of the published case (nominal loads, no PV, no battery)."""
        v, _, _ = self.solve(1.0)
        return {r: float(x) for r, x in zip(self.net.rows, v, strict=True)}

    def solve(self, load_scale: float, pv_fraction: float = 0.0, battery_p=None, p_extra=None, q_extra=None):
        """One hour: returns (v (n_rows,), losses_kw, substation_kw). See :meth:`solve_day`."""
        nb = len(self.net.batteries)
        bp = np.zeros((1, nb)) if battery_p is None else np.asarray(battery_p, float).reshape(1, nb)
        pe = None if p_extra is None else np.asarray(p_extra, float).reshape(1, self._n)
        qe = None if q_extra is None else np.asarray(q_extra, float).reshape(1, self._n)
        day = self.solve_day(np.array([load_scale]), np.array([pv_fraction]), bp, pe, qe)
        return day.v[0], float(day.losses_kw[0]), float(day.substation_kw[0])

    # ------------------------------------------------------------------------------- many hours
    def solve_day(
        self,
        load_scale: np.ndarray,
        pv_fraction: np.ndarray,
        battery_p: np.ndarray,
        p_extra: np.ndarray | None = None,
        q_extra: np.ndarray | None = None,
        *,
        raise_on_fail: bool = True,
    ) -> DayFlow:
        """Solve T hours.

        ``load_scale`` (T,) multiplies every published load (P and Q); ``pv_fraction`` (T,) times each
        PV peak; ``battery_p`` (T, n_batteries) per-phase p.u. injection (positive = discharge);
        optional ``p_extra``/``q_extra`` (T, n_rows) extra p.u. injections. Raises
        :class:`PowerFlowError` on the first hour that does not converge unless ``raise_on_fail=False``
        (then that hour's ``converged`` is False and its results are NaN).
        """
        self._ensure()
        ls = np.asarray(load_scale, dtype=float)
        if ls.ndim != 1:
            raise ValueError(f"load_scale must be 1-D (T,), got shape {ls.shape}")
        t_len, n, nb = ls.shape[0], self._n, len(self.net.batteries)
        pv = np.asarray(pv_fraction, dtype=float)
        if pv.shape != (t_len,):
            raise ValueError(f"pv_fraction must have shape ({t_len},), got {pv.shape}")
        bp = np.asarray(battery_p, dtype=float)
        if bp.shape != (t_len, nb):
            raise ValueError(f"battery_p must have shape ({t_len}, {nb}), got {bp.shape}")
        extra = []
        for name, a in (("p_extra", p_extra), ("q_extra", q_extra)):
            a = np.zeros((t_len, n)) if a is None else np.asarray(a, dtype=float)
            if a.shape != (t_len, n):
                raise ValueError(f"{name} must have shape ({t_len}, {n}), got {a.shape}")
            extra.append(a)
        for name, a in (("load_scale", ls), ("pv_fraction", pv), ("battery_p", bp)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite")
        kw_per_pu = 1000.0 * self.net.s_base_mva
        p_inj = pv[:, None] * self.net.pv_rows()[None] + bp @ self.net.battery_matrix().T + extra[0]
        p_inj = p_inj * kw_per_pu
        q_inj = extra[1] * kw_per_pu
        v = np.full((t_len, n), np.nan)
        losses = np.full(t_len, np.nan)
        sub = np.full(t_len, np.nan)
        ok = np.zeros(t_len, dtype=bool)
        for t in range(t_len):
            self._set(ls[t], p_inj[t], q_inj[t])
            dss.Solution.Solve()
            if not dss.Solution.Converged():
                self._compile()  # a diverged solution is a bad starting point for the next hour
                if raise_on_fail:
                    raise PowerFlowError(
                        f"OpenDSS did not converge at hour {t} "
                        f"(load_scale={ls[t]:.3g}, pv_fraction={pv[t]:.3g})"
                    )
                continue
            ok[t] = True
            v[t] = np.asarray(dss.Circuit.AllBusMagPu())[self._vidx]
            losses[t] = dss.Circuit.Losses()[0] / 1000.0
            sub[t] = -dss.Circuit.TotalPower()[0]
        return DayFlow(v=v, losses_kw=losses, substation_kw=sub, converged=ok)


@dataclass(frozen=True)
class VoltageScan:
    """Worst voltages over a (load_scale x pv_fraction) grid at one fixed battery setting."""

    load_scales: np.ndarray  # (L,)
    pv_fractions: np.ndarray  # (F,)
    v_min: np.ndarray  # (L, F) lowest |V| over rows
    v_max: np.ndarray  # (L, F) highest |V| over rows
    row_min: list  # (L, F) nested lists of the (bus, phase) at v_min
    row_max: list


def voltage_scan(
    feeder: OpenDSSFeeder, load_scales, pv_fractions, battery_p: np.ndarray | None = None
) -> VoltageScan:
    """Solve every (load_scale, pv_fraction) pair with the batteries at ``battery_p`` (per-phase p.u.)."""
    ls = np.asarray(load_scales, dtype=float)
    pv = np.asarray(pv_fractions, dtype=float)
    nb = len(feeder.net.batteries)
    bp = np.zeros(nb) if battery_p is None else np.asarray(battery_p, dtype=float).reshape(nb)
    grid_l, grid_f = np.meshgrid(ls, pv, indexing="ij")
    day = feeder.solve_day(grid_l.ravel(), grid_f.ravel(), np.tile(bp, (grid_l.size, 1)))
    v = day.v.reshape(ls.size, pv.size, -1)
    rows = feeder.net.rows
    amin, amax = v.argmin(-1), v.argmax(-1)
    return VoltageScan(
        load_scales=ls,
        pv_fractions=pv,
        v_min=v.min(-1),
        v_max=v.max(-1),
        row_min=[[rows[k] for k in r] for r in amin],
        row_max=[[rows[k] for k in r] for r in amax],
    )
