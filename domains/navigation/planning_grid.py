"""The planner's egocentric grid seen from the environment: true target cells and blocked cells.

The search planner (DESIGN 4.1, :mod:`~tbro_domains.navigation.path_library`) works on an
``E × E`` heading-up grid centred on the agent (row 0 farthest ahead, column ``E − 1`` farthest
to the right, agent at ``(E // 2, E // 2)``) plus one "outside" cell ``E²``. One planning cell
covers ``cell × cell`` environment cells (``cell`` odd, so the agent's own planning cell is
centred on it). These functions map the environment's world coordinates into that grid: the
true cell of a goal (the label of NeuRO's prediction loss and of its conformal calibration) and
the planning cells the agent's map crop shows as walls (the planner's ``blocked`` input).
"""

from __future__ import annotations

import numpy as np

from tbro_domains.navigation.env.geometry import FORWARD, RIGHT
from tbro_domains.navigation.env.multion import MAP_WALL


def check_grid(E: int, cell: int) -> tuple[int, int]:
    """Validate ``(E, cell)``: positive ints, ``cell`` odd (the agent's cell is centred)."""
    for name, v in (("E", E), ("cell", cell)):
        if isinstance(v, bool) or int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    if cell % 2 == 0:
        raise ValueError(f"cell must be odd (the agent's planning cell is centred on it), "
                         f"got {cell!r}")
    return int(E), int(cell)


def goal_cells(goal_xy: np.ndarray, agent_xy: np.ndarray, agent_dir: np.ndarray, E: int,
               cell: int = 1) -> np.ndarray:
    """Planning-cell index of each goal relative to the agent's pose (``E²`` = outside).

    ``goal_xy`` (..., 2) world (x, y); ``agent_xy`` (..., 2) and ``agent_dir`` (...,) broadcast
    against it (minigrid headings 0 east, 1 south, 2 west, 3 north). A goal ``f`` cells ahead
    and ``r`` to the right lies in planning row ``E // 2 − ⌊(f + cell // 2) / cell⌋`` and
    column ``E // 2 + ⌊(r + cell // 2) / cell⌋``; off the grid it is the outside cell.
    """
    E, cell = check_grid(E, cell)
    rel = np.asarray(goal_xy, dtype=np.int64) - np.asarray(agent_xy, dtype=np.int64)
    d = np.asarray(agent_dir, dtype=np.int64) % 4
    fwd = (rel * FORWARD[d]).sum(-1)
    right = (rel * RIGHT[d]).sum(-1)
    h = cell // 2
    row = E // 2 - np.floor_divide(fwd + h, cell)
    col = E // 2 + np.floor_divide(right + h, cell)
    inside = (row >= 0) & (row < E) & (col >= 0) & (col < E)
    return np.where(inside, row * E + col, E * E).astype(np.int64)


def blocked_cells(maps: np.ndarray, E: int, cell: int = 1) -> np.ndarray:
    """(N, V) fraction of wall pixels in each planning cell of heading-up map crops.

    ``maps`` (N, C, S, S) are the env's ``map`` observations (agent at pixel (S//2, S//2), the
    same orientation as the planning grid); the grid must lie inside the crop. The outside
    cell is never blocked. For the oracleegomap agent unexplored walls are 0 in the crop, so
    only walls the agent has seen are priced.
    """
    E, cell = check_grid(E, cell)
    maps = np.asarray(maps)
    if maps.ndim != 4 or maps.shape[2] != maps.shape[3] or maps.shape[1] <= MAP_WALL:
        raise ValueError(f"maps must have shape (N, C, S, S) with C > {MAP_WALL}, got "
                         f"{maps.shape}")
    S = maps.shape[2]
    c0 = S // 2 - (E // 2) * cell - cell // 2  # first crop pixel of planning row / column 0
    if c0 < 0 or c0 + E * cell > S:
        raise ValueError(f"the planning grid (E = {E} cells of {cell}) must fit in the map "
                         f"crop (side {S})")
    walls = maps[:, MAP_WALL, c0 : c0 + E * cell, c0 : c0 + E * cell]
    frac = walls.reshape(len(maps), E, cell, E, cell).mean(axis=(2, 4)).reshape(len(maps), -1)
    return np.concatenate([frac, np.zeros((len(maps), 1))], axis=1)
