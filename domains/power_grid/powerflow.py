"""Nonlinear 3-phase backward/forward sweep power flow, used to validate the LinDistFlow voltages.

Wye-connected constant-power loads, a balanced stiff source at node 0 (phasors V0 * [1, a, a^2]),
full 3x3 line impedances with mutual coupling, losses included. Independent of the linear model:
it only shares the feeder data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbro_domains.power_grid.feeder import PHASE_VECTOR, Feeder


@dataclass(frozen=True)
class PowerFlowResult:
    """Complex per-phase voltages (n, 3), substation injection (3,), and iterations used."""

    voltages: np.ndarray
    substation_power: np.ndarray
    iterations: int

    @property
    def magnitudes(self) -> np.ndarray:
        """Voltage magnitudes |V| (n, 3), p.u."""
        return np.abs(self.voltages)


def backward_forward_sweep(
    feeder: Feeder,
    p_inj: np.ndarray,
    q_inj: np.ndarray,
    tol: float = 1e-10,
    max_iter: int = 100,
) -> PowerFlowResult:
    """Solve the power flow for per-phase injections (n, 3) (row 0, the substation, is ignored).

    Backward sweep: branch currents are the load currents conj(-s/V) summed over each subtree;
    forward sweep: V_child = V_parent - Z I. Stops when the largest voltage change is below ``tol``.
    """
    n = feeder.n_nodes
    p_inj = np.asarray(p_inj, float)
    q_inj = np.asarray(q_inj, float)
    if p_inj.shape != (n, 3) or q_inj.shape != (n, 3):
        raise ValueError(f"p_inj/q_inj must have shape ({n}, 3), got {p_inj.shape}, {q_inj.shape}")
    s = p_inj + 1j * q_inj
    order = feeder.order()
    parent = feeder.parent_of()
    z = {c: feeder.z_pu(c) for c in range(1, n)}
    v = np.tile(feeder.v0 * PHASE_VECTOR, (n, 1)).astype(complex)
    it, delta = 0, np.inf
    while it < max_iter:
        it += 1
        # injected current I = conj(s / V) leaves the network as -I at loads
        i_inj = np.conj(s / v)
        i_branch = np.zeros((n, 3), complex)  # current on the edge parent(j) -> j, indexed by j
        for j in reversed(order):
            i_branch[j] += -i_inj[j]
            if parent[j] != 0:
                i_branch[parent[j]] += i_branch[j]
        v_new = v.copy()
        for j in order:
            v_new[j] = v_new[parent[j]] - z[j] @ i_branch[j]
        delta = np.max(np.abs(v_new - v))
        v = v_new
        if delta < tol:
            break
    if delta >= tol:
        raise RuntimeError(f"backward/forward sweep did not converge in {max_iter} iterations")
    root_current = sum(i_branch[c] for c in range(1, n) if parent[c] == 0)
    s0 = v[0] * np.conj(root_current)
    return PowerFlowResult(voltages=v, substation_power=s0, iterations=it)
