"""Static per-layout geometry: geodesic distance fields, view-cone tables and crop index tables.

Everything here depends only on the wall map (and on a few view parameters), so it is computed
once per layout and cached; the environment's per-step work reduces to flat-index gathers into
padded arrays. Coordinates follow minigrid: a cell is (x, y), x = column, y = row (down), and
headings are 0 = +x (east), 1 = +y (south), 2 = -x (west), 3 = -y (north).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from tbro_domains.navigation.layouts import Layout

# Forward and right unit vectors (dx, dy) for each heading; right = forward rotated clockwise.
FORWARD = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)], dtype=np.int64)
RIGHT = np.array([(0, 1), (-1, 0), (0, -1), (1, 0)], dtype=np.int64)


def bfs_distance_fields(walls: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Geodesic (4-connected, walls block) distances in cells from each source (x, y) to every
    cell: (n, H, W) float32, ``inf`` for walls and unreachable cells. All sources expand their
    frontiers together with array shifts, so a whole layout's fields cost one batched BFS."""
    walls = np.asarray(walls, dtype=bool)
    h, w = walls.shape
    src = np.asarray(sources, dtype=np.int64).reshape(-1, 2)
    if len(src) and (src[:, 0].min() < 0 or src[:, 0].max() >= w or src[:, 1].min() < 0
                     or src[:, 1].max() >= h):
        raise ValueError(f"sources outside the {w}x{h} grid")
    n = len(src)
    dist = np.full((n, h, w), np.inf, dtype=np.float32)
    free = ~walls
    frontier = np.zeros((n, h, w), dtype=bool)
    frontier[np.arange(n), src[:, 1], src[:, 0]] = True
    frontier &= free
    visited = frontier.copy()
    nxt = np.empty_like(frontier)
    d = 0
    while frontier.any():
        dist[frontier] = d
        nxt[:] = False
        nxt[:, 1:, :] |= frontier[:, :-1, :]
        nxt[:, :-1, :] |= frontier[:, 1:, :]
        nxt[:, :, 1:] |= frontier[:, :, :-1]
        nxt[:, :, :-1] |= frontier[:, :, 1:]
        nxt &= free
        nxt &= ~visited
        visited |= nxt
        frontier, nxt = nxt, frontier
        d += 1
    return dist


def bfs_distance_field(walls: np.ndarray, source: tuple[int, int]) -> np.ndarray:
    """(H, W) geodesic distances from one source cell (x, y); see ``bfs_distance_fields``."""
    return bfs_distance_fields(walls, np.array([source]))[0]


def segment_cells(dx: int, dy: int) -> tuple[set[tuple[int, int]], set[tuple[tuple[int, int], ...]]]:
    """Line of sight from the centre of cell (0, 0) to the centre of cell (dx, dy).

    Returns ``(crossed, corners)``: the cells whose open interior the segment crosses (excluding
    both end cells), and, for every grid corner the segment passes exactly through, the pair of
    cells beside that corner. Sight is blocked by a wall in ``crossed`` or by *both* cells of a
    corner pair (no squeezing between diagonal walls); grazing one wall's corner is allowed.
    """
    ax, ay = 0.5, 0.5
    vx, vy = float(dx), float(dy)
    eps = 1e-9
    crossed: set[tuple[int, int]] = set()
    for cx in range(min(0, dx), max(0, dx) + 1):
        for cy in range(min(0, dy), max(0, dy) + 1):
            lo, hi = 0.0, 1.0  # slab test against the open square (cx, cx+1) x (cy, cy+1)
            for a, v, c in ((ax, vx, cx), (ay, vy, cy)):
                if v == 0:
                    if not (c + eps < a < c + 1 - eps):
                        lo, hi = 1.0, 0.0
                    continue
                t0, t1 = (c + eps - a) / v, (c + 1 - eps - a) / v
                lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
            if lo < hi:
                crossed.add((cx, cy))
    crossed.discard((0, 0))
    crossed.discard((int(dx), int(dy)))
    corners: set[tuple[tuple[int, int], ...]] = set()
    if dx != 0 and dy != 0:
        sx, sy = (1 if dx > 0 else -1), (1 if dy > 0 else -1)
        for gx in range(min(0, dx) + 1, max(0, dx) + 1):
            t = (gx - ax) / vx
            gy = ay + t * vy
            if 0 < t < 1 and abs(gy - round(gy)) < 1e-9:
                before = (gx - 1 if sx > 0 else gx, int(round(gy)) - 1 if sy > 0 else int(round(gy)))
                corners.add(((before[0] + sx, before[1]), (before[0], before[1] + sy)))
    return crossed, corners


@dataclass(frozen=True)
class ViewCone:
    """Relative cells inside the view cone of each heading plus, per cell, the line-of-sight
    tables of ``segment_cells``. Padding entries use offset (0, 0), the agent's own cell, which
    is never a wall."""

    targets: tuple[np.ndarray, ...]  # per heading: (N, 2) int offsets (dx, dy)
    between: tuple[np.ndarray, ...]  # per heading: (N, L, 2) crossed cells
    corners: tuple[np.ndarray, ...]  # per heading: (N, P, 2, 2) cell pairs beside corners

    @staticmethod
    def build(fov_deg: float, radius: float) -> ViewCone:
        half = math.radians(fov_deg) / 2.0
        r = int(math.floor(radius))
        base: list[tuple[int, int]] = []  # (forward, right) in the agent frame
        for f in range(0, r + 1):
            for s in range(-r, r + 1):
                dist = math.hypot(f, s)
                if dist > radius or (f == 0 and s == 0):
                    continue
                # A cell is in the cone when any part of it can be: centre bearing within the
                # half-FOV plus the cell's angular half-width.
                bearing = abs(math.atan2(s, f))
                if bearing <= half + math.atan2(0.5, dist):
                    base.append((f, s))
        targets, between, corners = [], [], []
        for h in range(4):
            fw, rt = FORWARD[h], RIGHT[h]
            offs = [(int(f * fw[0] + s * rt[0]), int(f * fw[1] + s * rt[1])) for f, s in base]
            los = [segment_cells(dx, dy) for dx, dy in offs]
            width = max(1, max((len(c) for c, _ in los), default=1))
            n_corner = max(1, max((len(p) for _, p in los), default=1))
            tab = np.zeros((len(offs), width, 2), dtype=np.int64)
            ctab = np.zeros((len(offs), n_corner, 2, 2), dtype=np.int64)
            for i, (crossed, pairs) in enumerate(los):
                if crossed:
                    tab[i, : len(crossed)] = np.array(sorted(crossed), dtype=np.int64)
                if pairs:
                    ctab[i, : len(pairs)] = np.array(sorted(pairs), dtype=np.int64)
            targets.append(np.array(offs, dtype=np.int64).reshape(-1, 2))
            between.append(tab)
            corners.append(ctab)
        return ViewCone(targets=tuple(targets), between=tuple(between), corners=tuple(corners))


def crop_offsets(size: int) -> tuple[np.ndarray, ...]:
    """Per heading, (S, S) world offsets (dx, dy) of an egocentric heading-up crop: the agent is
    at pixel (S//2, S//2), row 0 is furthest ahead, column S-1 is furthest to the right."""
    c = size // 2
    rows, cols = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    fwd = c - rows
    right = cols - c
    out = []
    for h in range(4):
        dx = fwd * FORWARD[h, 0] + right * RIGHT[h, 0]
        dy = fwd * FORWARD[h, 1] + right * RIGHT[h, 1]
        out.append(np.stack([dx, dy], axis=-1))
    return tuple(out)


class LayoutGeometry:
    """Cached static arrays of one layout, padded by ``pad`` cells of wall on every side so that
    crops and view-cone gathers never index out of bounds."""

    def __init__(self, layout: Layout, pad: int) -> None:
        self.layout = layout
        self.pad = int(pad)
        self.height, self.width = layout.walls.shape
        self.padded_height = self.height + 2 * self.pad
        self.padded_width = self.width + 2 * self.pad
        walls = np.ones((self.padded_height, self.padded_width), dtype=bool)
        walls[self.pad : self.pad + self.height, self.pad : self.pad + self.width] = layout.walls
        self.walls_padded = walls
        self.walls_flat = walls.reshape(-1)
        inside = np.zeros_like(walls)
        inside[self.pad : self.pad + self.height, self.pad : self.pad + self.width] = True
        self.inside_flat = inside.reshape(-1)
        self._fields: np.ndarray | None = None  # (N free cells, H, W), built on first use
        self._cell_index = np.full(layout.walls.shape, -1, dtype=np.int64)
        self._rays: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self.visibility: dict[tuple, np.ndarray] = {}  # (cone key, x, y, heading) -> flat idx
        self.minigrid_cells: list | None = None  # row-major minigrid Grid.grid template
        self.free_cells = layout.free_cells()
        self._cell_index[self.free_cells[:, 1], self.free_cells[:, 0]] = np.arange(
            len(self.free_cells)
        )

    def flat_index(self, x: int, y: int) -> int:
        """Flat index of cell (x, y) in the padded arrays."""
        return (y + self.pad) * self.padded_width + (x + self.pad)

    def cell_index(self, x: int, y: int) -> int:
        """Row of free cell (x, y) in ``free_cells`` and the per-cell tables (-1 for walls)."""
        return int(self._cell_index[y, x])

    def flat_offsets(self, offsets: np.ndarray) -> np.ndarray:
        """Convert (..., 2) (dx, dy) offsets to flat offsets in the padded arrays."""
        return offsets[..., 1] * self.padded_width + offsets[..., 0]

    def distance_field(self, cell: tuple[int, int]) -> np.ndarray:
        """(H, W) geodesic distances from ``cell`` (read-only). All free cells' fields are
        computed together on the first call (one batched BFS) and kept."""
        x, y = int(cell[0]), int(cell[1])
        i = self._cell_index[y, x]
        if i < 0:
            return np.full(self._cell_index.shape, np.inf, dtype=np.float32)
        if self._fields is None:
            fields = bfs_distance_fields(self.layout.walls, self.free_cells)
            fields.setflags(write=False)
            self._fields = fields
        return self._fields[i]

    def geodesic(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Geodesic distance in cells between cells a and b (symmetric)."""
        return float(self.distance_field(b)[int(a[1]), int(a[0])])


_GEOMETRY_CACHE: OrderedDict[tuple[str, int], LayoutGeometry] = OrderedDict()
_GEOMETRY_CACHE_SIZE = 256


def layout_geometry(layout: Layout, pad: int) -> LayoutGeometry:
    """Process-wide LRU cache of LayoutGeometry by (layout key, padding)."""
    key = (layout.key, int(pad))
    geo = _GEOMETRY_CACHE.get(key)
    if geo is None:
        geo = LayoutGeometry(layout, pad)
        _GEOMETRY_CACHE[key] = geo
        while len(_GEOMETRY_CACHE) > _GEOMETRY_CACHE_SIZE:
            _GEOMETRY_CACHE.popitem(last=False)
    else:
        _GEOMETRY_CACHE.move_to_end(key)
    return geo
