"""The search planner's path library: self-avoiding walks on an egocentric planning grid.

Planning grid (DESIGN 4.1): ``E × E`` cells in the agent's heading-up frame plus one "outside"
cell, ``V = E² + 1``. Cell ``(r, c)`` has index ``r·E + c``; row 0 is the farthest row ahead, the
agent stands at ``(E // 2, E // 2)`` (the exact centre for odd E), the outside cell is ``E²``.
A path ``P = (p_0 = centre, p_1, …, p_τ)`` moves ahead / back / left / right between adjacent
cells or stays. Under same-cell detection a revisit detects nothing new and moving later never
detects earlier, so the library holds every self-avoiding walk of ℓ ≤ τ moves, each followed by
staying put ("early stop") — ``K`` paths in all.

Detection: target cell ``v`` is detected at step ``s`` when ``dist(v, p_s) ≤ radius`` (Manhattan,
in planning cells; ``radius = 0`` is same-cell detection); the outside cell never is. With
``u_t(P)_v = Π_{s≤t} d_v(p_s)`` (1 while ``v`` is undetected) the weight of a path is
``w(P) = Σ_{t=1..τ} γ^t u_t(P)``, so ``w(P)ᵀm`` is the discounted expected number of steps a
target with location distribution ``m`` stays undetected — linear in ``m``. Detection at
``s = 0`` (the agent's own surroundings) counts: those cells have weight 0 on every path.
Since ``w(P) = Γ1 − D(P)`` with ``Γ = Σ_t γ^t`` and ``D`` sparse (non-zero only on the cells a
path detects), the library stores ``D`` sparse; :attr:`W` is the dense ``K × V`` matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

#: first-move labels of a path; index into :attr:`PathLibrary.first_move`
STAY, AHEAD, BACK, LEFT, RIGHT = range(5)
MOVE_NAMES = ("stay", "ahead", "back", "left", "right")
_STEPS = {AHEAD: (-1, 0), BACK: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}


def _check_int(name: str, value: int, low: int) -> int:
    if int(value) != value or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


@dataclass
class PathLibrary:
    """All self-avoiding walks of at most ``tau`` moves from the centre of an ``E × E`` grid.

    Attributes (``K`` paths): ``cells`` (K, τ+1) cell index at each step (padded by the last
    cell: an early stop stays), ``length`` (K,) number of moves ℓ(P), ``first_move`` (K,) one of
    :data:`STAY`, :data:`AHEAD`, :data:`BACK`, :data:`LEFT`, :data:`RIGHT`; ``D`` (K, V) sparse
    with ``W = Γ·1 − D``; ``visits`` (K, V) sparse 0/1 incidence of the cells a path enters
    (used to price paths through blocked cells).
    """

    E: int
    tau: int
    gamma: float = 0.99
    radius: int = 0
    cells: np.ndarray = field(init=False, repr=False)
    length: np.ndarray = field(init=False, repr=False)
    first_move: np.ndarray = field(init=False, repr=False)
    D: sp.csr_matrix = field(init=False, repr=False)
    visits: sp.csr_matrix = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.E = _check_int("E", self.E, 1)
        self.tau = _check_int("tau", self.tau, 1)
        self.radius = _check_int("radius", self.radius, 0)
        if not (0.0 < self.gamma <= 1.0):
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma!r}")
        self._enumerate()
        self._weights()

    # -- geometry ------------------------------------------------------------------------------
    @property
    def V(self) -> int:
        """Number of cells, the outside cell included."""
        return self.E * self.E + 1

    @property
    def K(self) -> int:
        """Number of paths."""
        return len(self.length)

    @property
    def centre(self) -> int:
        return (self.E // 2) * self.E + self.E // 2

    @property
    def outside(self) -> int:
        return self.E * self.E

    @property
    def Gamma(self) -> float:
        """``Σ_{t=1..τ} γ^t``: the weight of a cell no path step detects."""
        return float(sum(self.gamma ** t for t in range(1, self.tau + 1)))

    def rc(self, v: int) -> tuple[int, int]:
        return divmod(int(v), self.E)

    def within(self, radius: int) -> np.ndarray:
        """Boolean (V,) mask of the grid cells within Manhattan ``radius`` of the agent."""
        r0, c0 = self.rc(self.centre)
        r, c = np.divmod(np.arange(self.E * self.E), self.E)
        return np.append(np.abs(r - r0) + np.abs(c - c0) <= radius, False)

    # -- construction --------------------------------------------------------------------------
    def _enumerate(self) -> None:
        E, tau = self.E, self.tau
        start = divmod(self.centre, E)
        cells: list[list[int]] = []
        first: list[int] = []

        def walk(path: list[tuple[int, int]], seen: set[tuple[int, int]], move0: int) -> None:
            cells.append([r * E + c for r, c in path])
            first.append(move0)
            if len(path) - 1 == tau:
                return
            r, c = path[-1]
            for move, (dr, dc) in _STEPS.items():
                nxt = (r + dr, c + dc)
                if 0 <= nxt[0] < E and 0 <= nxt[1] < E and nxt not in seen:
                    seen.add(nxt)
                    path.append(nxt)
                    walk(path, seen, move if move0 == STAY else move0)
                    path.pop()
                    seen.discard(nxt)

        walk([start], {start}, STAY)
        self.length = np.array([len(p) - 1 for p in cells], dtype=np.int64)
        self.cells = np.array([p + [p[-1]] * (tau + 1 - len(p)) for p in cells], dtype=np.int64)
        self.first_move = np.array(first, dtype=np.int64)

    def _weights(self) -> None:
        E, tau, K, V = self.E, self.tau, self.K, self.V
        r = np.arange(E * E) // E
        c = np.arange(E * E) % E
        disc = self.gamma ** np.arange(tau + 1, dtype=float)
        # tail[s] = Σ_{t = max(1, s)..τ} γ^t: the weight removed when a cell is detected at step s
        tail = np.array([disc[max(1, s):].sum() for s in range(tau + 1)])
        rows, cols, vals, vr, vc = [], [], [], [], []
        for k in range(K):
            first_seen = np.full(E * E, tau + 1)
            for s in range(tau + 1):
                p = self.cells[k, s]
                pr, pc = divmod(int(p), E)
                hit = np.abs(r - pr) + np.abs(c - pc) <= self.radius
                first_seen = np.where(hit & (first_seen > s), s, first_seen)
            det = np.flatnonzero(first_seen <= tau)
            rows.extend([k] * len(det))
            cols.extend(det.tolist())
            vals.extend(tail[first_seen[det]].tolist())
            on = np.unique(self.cells[k, 1 : self.length[k] + 1])
            vr.extend([k] * len(on))
            vc.extend(on.tolist())
        self.D = sp.csr_matrix((vals, (rows, cols)), shape=(K, V))
        self.visits = sp.csr_matrix((np.ones(len(vr)), (vr, vc)), shape=(K, V))

    # -- derived quantities --------------------------------------------------------------------
    @property
    def W(self) -> np.ndarray:
        """Dense (K, V) matrix of discounted non-detection weights ``w(P)``."""
        return self.Gamma - self.D.toarray()

    def path_costs(self, kappa: float = 0.0, blocked: np.ndarray | None = None,
                   block_penalty: float = 0.0) -> np.ndarray:
        """``c = κ·ℓ(P) + penalty · (number of blocked cells P enters)``, shape (K,) or (B, K).

        ``blocked`` is a (V,) or (B, V) 0/1 (or fractional) mask of cells the agent's map shows
        as blocked.
        """
        c = kappa * self.length.astype(float)
        if blocked is None or block_penalty == 0.0:
            return c if blocked is None or np.ndim(blocked) == 1 else np.broadcast_to(
                c, (np.shape(blocked)[0], self.K)).copy()
        blocked = np.asarray(blocked, dtype=float)
        if blocked.shape[-1] != self.V or blocked.ndim > 2:
            raise ValueError(f"blocked must have shape ({self.V},) or (B, {self.V}), got "
                             f"{blocked.shape}")
        return c + block_penalty * (self.visits @ blocked.T).T

    def move_matrix(self) -> np.ndarray:
        """(K, 5) one-hot of each path's first move (columns in :data:`MOVE_NAMES` order)."""
        out = np.zeros((self.K, 5))
        out[np.arange(self.K), self.first_move] = 1.0
        return out
