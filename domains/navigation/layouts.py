"""Procedurally generated multi-room house layouts for the MultiON grid environment.

A layout is a static wall map (True = wall) with a solid outer border and every free cell
4-connected to every other. Two generator families exist so generalisation can be tested
on a room-generation scheme no training run has seen:

* ``"house"`` (train / val / test, the default ``HOUSE_FAMILY``): a jittered grid of 2-4 x 2-4
  rooms of varied size with some wall segments knocked through (open-plan and L-shaped rooms),
  an optional corridor, doors of width 1-2 at random positions, and furniture blocks.
* ``"rooms"`` (the earlier train / val / test family, still selectable with ``family="rooms"``):
  a jittered grid of 2-3 x 2-3 rectangular rooms separated by full-length walls, connected by
  doorways along a random spanning tree plus a few extra doors.
* ``"bsp"`` (test_family): recursive binary space partitioning with irregular, T-junction walls,
  one doorway per split, and optional pillars.

Splits are disjoint by seed range *and* by content: val / test / test_family sets skip any layout
whose wall map equals a layout of the whole training pool (``training_pool``: every layout a
training split of any size can hold), or one of an earlier split's default set. Everything is
deterministic per seed.

How far unseen layouts are from training: ``layout_distance`` (cells whose wall state differs)
and ``split_distance_report`` (each split layout's distance to its nearest training-pool layout);
``benchmarks/nav_layout_distance.py`` writes the table for both house families. At 17x17 the
median nearest-training distance of ``test`` is 25 cells for "house" and 9.5 for "rooms".
"""

from __future__ import annotations

import hashlib
import itertools
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

SPLITS: tuple[str, ...] = ("train", "val", "test", "test_family")
FAMILIES: tuple[str, ...] = ("rooms", "bsp", "house")
#: family of the train / val / test splits unless a call names another (``family=``)
HOUSE_FAMILY = "house"
SPLIT_FAMILY: dict[str, str] = {
    "train": HOUSE_FAMILY,
    "val": HOUSE_FAMILY,
    "test": HOUSE_FAMILY,
    "test_family": "bsp",
}
#: families train / val / test may use; "bsp" stays held out for test_family
HOUSE_FAMILIES: tuple[str, ...] = ("house", "rooms")
# Seed ranges per split: disjoint by construction (at most 1e6 layouts per split).
SPLIT_SEED_BASE: dict[str, int] = {
    "train": 0,
    "val": 1_000_000,
    "test": 2_000_000,
    "test_family": 3_000_000,
}
DEFAULT_SPLIT_SIZE: dict[str, int] = {"train": 20, "val": 50, "test": 50, "test_family": 50}
MIN_SIZE = 9
#: training seeds [0, TRAIN_POOL_SEEDS) make the training pool every train split draws from
TRAIN_POOL_SEEDS = 1000


def check_walls(walls: np.ndarray) -> None:
    """Raise ValueError unless ``walls`` is a 2-D map of at least 3x3 cells with a solid wall
    border and one 4-connected region of free cells (what the env's moves and BFS assume)."""
    if walls.ndim != 2 or walls.shape[0] < 3 or walls.shape[1] < 3:
        raise ValueError(f"Layout walls must be a 2-D map of at least 3x3 cells, got {walls.shape}")
    border = np.ones(walls.shape, dtype=bool)
    border[1:-1, 1:-1] = False
    open_border = np.argwhere(border & ~walls)
    if len(open_border):
        cells = ", ".join(f"({x}, {y})" for y, x in open_border[:4].tolist())
        raise ValueError(
            f"Layout walls must have a solid wall border; {len(open_border)} border cell(s) are "
            f"free, e.g. (x, y) = {cells}"
        )
    free = ~walls
    if not free.any():
        raise ValueError("Layout has no free cell")
    cut_off = free & ~_reachable(free)
    if cut_off.any():
        ys, xs = np.nonzero(free)
        uy, ux = np.argwhere(cut_off)[0].tolist()
        raise ValueError(
            f"Layout free cells must be 4-connected: cell (x, y) = ({ux}, {uy}) cannot be reached "
            f"from ({int(xs[0])}, {int(ys[0])}) ({int(cut_off.sum())} of {int(free.sum())} free "
            "cells are cut off)"
        )


@dataclass(frozen=True, eq=False)
class Layout:
    """A static house map. ``walls[y, x]`` is True for wall cells (row = y, column = x).

    Construction validates the map (``check_walls``: solid border, connected free cells), so a
    bad map fails here with a clear error instead of an IndexError or "goal unreachable" at reset.
    """

    walls: np.ndarray
    family: str
    seed: int
    digest: str = field(init=False)

    def __post_init__(self) -> None:
        walls = np.ascontiguousarray(self.walls, dtype=bool)
        check_walls(walls)
        walls.setflags(write=False)
        object.__setattr__(self, "walls", walls)
        digest = hashlib.sha1(walls.tobytes() + str(walls.shape).encode()).hexdigest()
        object.__setattr__(self, "digest", digest)

    @property
    def key(self) -> str:
        """Unique identifier used to cache per-layout precomputations."""
        return f"{self.family}:{self.height}x{self.width}:{self.seed}:{self.digest[:12]}"

    @property
    def height(self) -> int:
        return int(self.walls.shape[0])

    @property
    def width(self) -> int:
        return int(self.walls.shape[1])

    @property
    def free(self) -> np.ndarray:
        """Boolean (H, W) mask of walkable cells."""
        return ~self.walls

    def free_cells(self) -> np.ndarray:
        """(N, 2) int array of walkable cells as (x, y), in row-major order."""
        ys, xs = np.nonzero(~self.walls)
        return np.stack([xs, ys], axis=1).astype(np.int64)


def _reachable(free: np.ndarray) -> np.ndarray:
    """Boolean mask of the free cells 4-connected to the first free cell (row-major)."""
    ys, xs = np.nonzero(free)
    seen = np.zeros_like(free)
    if len(xs) == 0:
        return seen
    queue = deque([(int(ys[0]), int(xs[0]))])
    seen[ys[0], xs[0]] = True
    h, w = free.shape
    while queue:
        y, x = queue.popleft()
        for ny, nx in ((y - 1, x), (y + 1, x), (y, x - 1), (y, x + 1)):
            if 0 <= ny < h and 0 <= nx < w and free[ny, nx] and not seen[ny, nx]:
                seen[ny, nx] = True
                queue.append((ny, nx))
    return seen


def is_connected(walls: np.ndarray) -> bool:
    """True when all free cells form one 4-connected component (and there is at least one)."""
    free = ~np.asarray(walls, dtype=bool)
    return bool(free.any()) and bool((_reachable(free) == free).all())


def _find(parent: dict[tuple[int, int], tuple[int, int]], a: tuple[int, int]) -> tuple[int, int]:
    """Root of room ``a`` in the union-find forest ``parent`` (with path halving)."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


def _cuts(rng: np.random.Generator, lo: int, hi: int, n_rooms: int, min_room: int) -> list[int]:
    """Wall coordinates splitting the interior [lo, hi] into n_rooms spans of >= min_room cells."""
    interior = hi - lo + 1
    slack = interior - n_rooms * min_room - (n_rooms - 1)
    if slack < 0:
        return []
    # Distribute the slack randomly over the rooms (stars and bars).
    extra = rng.multinomial(slack, np.full(n_rooms, 1.0 / n_rooms))
    cuts, pos = [], lo
    for r in range(n_rooms - 1):
        pos += min_room + int(extra[r])
        cuts.append(pos)
        pos += 1
    return cuts



def _adjacent_rooms(ncols: int, nrows: int) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """Every pair of horizontally or vertically adjacent rooms of an ``ncols`` × ``nrows`` room
    grid, rooms as ``(column, row)``, in row-major order (right neighbour first)."""
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    for r in range(nrows):
        for c in range(ncols):
            if c + 1 < ncols:
                edges.append(((c, r), (c + 1, r)))
            if r + 1 < nrows:
                edges.append(((c, r), (c, r + 1)))
    return edges

def _generate_rooms(rng: np.random.Generator, size: int) -> np.ndarray:
    """Jittered grid of rooms with full-length walls; doors on a random spanning tree."""
    walls = np.zeros((size, size), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    min_room = 3
    max_rooms = max(1, min(3, (size - 2 + 1) // (min_room + 1)))
    ncols = int(rng.integers(min(2, max_rooms), max_rooms + 1))
    nrows = int(rng.integers(min(2, max_rooms), max_rooms + 1))
    xcuts = _cuts(rng, 1, size - 2, ncols, min_room)
    ycuts = _cuts(rng, 1, size - 2, nrows, min_room)
    for x in xcuts:
        walls[:, x] = True
    for y in ycuts:
        walls[y, :] = True
    xb = [0, *xcuts, size - 1]  # room (c, r) interior: x in (xb[c], xb[c+1]), y in (yb[r], yb[r+1])
    yb = [0, *ycuts, size - 1]
    # Candidate doors between horizontally / vertically adjacent rooms.
    edges = _adjacent_rooms(ncols, nrows)
    order = rng.permutation(len(edges))
    parent = {(c, r): (c, r) for r in range(nrows) for c in range(ncols)}

    for e in order:
        a, b = edges[int(e)]
        ra, rb = _find(parent, a), _find(parent, b)
        tree_edge = ra != rb
        if tree_edge:
            parent[ra] = rb
        if not (tree_edge or rng.random() < 0.3):
            continue
        (c, r), (c2, _r2) = a, b
        width = 2 if rng.random() < 0.25 else 1
        if c2 == c + 1:  # door in vertical wall x = xb[c + 1]
            y0, y1 = yb[r] + 1, yb[r + 1] - 1
            y = int(rng.integers(y0, y1 - width + 2))
            walls[y : y + width, xb[c + 1]] = False
        else:  # door in horizontal wall y = yb[r + 1]
            x0, x1 = xb[c] + 1, xb[c + 1] - 1
            x = int(rng.integers(x0, x1 - width + 2))
            walls[yb[r + 1], x : x + width] = False
    return walls


def _generate_bsp(rng: np.random.Generator, size: int) -> np.ndarray:
    """Recursive binary space partition: irregular rooms, T-junctions, one door per split wall."""
    walls = np.zeros((size, size), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    doors: set[tuple[int, int]] = set()  # (x, y)
    min_room = 2

    def split(x0: int, y0: int, x1: int, y1: int, depth: int) -> None:
        w, h = x1 - x0 + 1, y1 - y0 + 1
        can_v = w >= 2 * min_room + 1
        can_h = h >= 2 * min_room + 1
        if not (can_v or can_h) or (depth >= 2 and rng.random() < 0.3) or depth >= 5:
            if w >= 4 and h >= 4 and rng.random() < 0.35:  # a pillar inside a large room
                px = int(rng.integers(x0 + 1, x1))
                py = int(rng.integers(y0 + 1, y1))
                walls[py, px] = True
            return
        vertical = can_v and (not can_h or (w > h if rng.random() < 0.7 else rng.random() < 0.5))
        if vertical:
            options = [
                x for x in range(x0 + min_room, x1 - min_room + 1)
                if (x, y0 - 1) not in doors and (x, y1 + 1) not in doors
            ]
            if not options:
                return
            x = int(options[int(rng.integers(len(options)))])
            walls[y0 : y1 + 1, x] = True
            door_y = int(rng.integers(y0, y1 + 1))
            walls[door_y, x] = False
            doors.add((x, door_y))
            split(x0, y0, x - 1, y1, depth + 1)
            split(x + 1, y0, x1, y1, depth + 1)
        else:
            options = [
                y for y in range(y0 + min_room, y1 - min_room + 1)
                if (x0 - 1, y) not in doors and (x1 + 1, y) not in doors
            ]
            if not options:
                return
            y = int(options[int(rng.integers(len(options)))])
            walls[y, x0 : x1 + 1] = True
            door_x = int(rng.integers(x0, x1 + 1))
            walls[y, door_x] = False
            doors.add((door_x, y))
            split(x0, y0, x1, y - 1, depth + 1)
            split(x0, y + 1, x1, y1, depth + 1)

    split(1, 1, size - 2, size - 2, 0)
    return walls


def _spans(rng: np.random.Generator, lo: int, hi: int, mins: list[int]) -> list[int] | None:
    """Wall coordinates splitting [lo, hi] into len(mins) spans, span i >= mins[i] cells."""
    slack = (hi - lo + 1) - sum(mins) - (len(mins) - 1)
    if slack < 0:
        return None
    extra = rng.multinomial(slack, np.full(len(mins), 1.0 / len(mins)))
    cuts, pos = [], lo
    for i in range(len(mins) - 1):
        pos += mins[i] + int(extra[i])
        cuts.append(pos)
        pos += 1
    return cuts


def _generate_house(rng: np.random.Generator, size: int) -> np.ndarray:
    """Richer houses: a jittered 2-4 x 2-4 grid of rooms of varied size whose wall segments are
    each present or knocked through (open-plan and L-shaped rooms, free-standing wall stubs), an
    optional full-length corridor (a 1-2 cell grid row or column with a door to most rooms),
    doors of width 1-2 at random positions on a random spanning tree plus extra doors, and 0-6
    pieces of furniture (1x1 to 2x2 blocks) that never cut a room off."""
    walls = np.zeros((size, size), dtype=bool)
    walls[0, :] = walls[-1, :] = walls[:, 0] = walls[:, -1] = True
    interior = size - 2
    max_rooms = max(2, min(4, (interior + 1) // 4))
    ncols = int(rng.integers(2, max_rooms + 1))
    nrows = int(rng.integers(2, max_rooms + 1))
    corridor = None  # ("row" | "col", index)
    if rng.random() < 0.5:
        if rng.random() < 0.5:
            nrows += 1
            corridor = ("row", int(rng.integers(1, nrows - 1)))
        else:
            ncols += 1
            corridor = ("col", int(rng.integers(1, ncols - 1)))
    cw = 1 + int(rng.random() < 0.4)  # corridor width
    min_room = 2 if rng.random() < 0.5 else 3
    xmins = [cw if corridor == ("col", c) else min_room for c in range(ncols)]
    ymins = [cw if corridor == ("row", r) else min_room for r in range(nrows)]
    xcuts = _spans(rng, 1, size - 2, xmins)
    ycuts = _spans(rng, 1, size - 2, ymins)
    if xcuts is None or ycuts is None:  # too small for this grid: fall back to 2 x 2
        ncols = nrows = 2
        corridor = None
        xcuts = _spans(rng, 1, size - 2, [2, 2]) or [size // 2]
        ycuts = _spans(rng, 1, size - 2, [2, 2]) or [size // 2]
    xb = [0, *xcuts, size - 1]
    yb = [0, *ycuts, size - 1]
    for x in xcuts:
        walls[:, x] = True
    for y in ycuts:
        walls[y, :] = True

    def in_corridor(cell: tuple[int, int]) -> bool:
        return corridor == ("col", cell[0]) or corridor == ("row", cell[1])

    parent = {(c, r): (c, r) for r in range(nrows) for c in range(ncols)}

    edges = _adjacent_rooms(ncols, nrows)

    def segment(a: tuple[int, int], b: tuple[int, int]) -> tuple[slice, slice]:
        (c, r), (c2, _) = a, b
        if c2 == c + 1:
            return slice(yb[r] + 1, yb[r + 1]), slice(xb[c + 1], xb[c + 1] + 1)
        return slice(yb[r + 1], yb[r + 1] + 1), slice(xb[c] + 1, xb[c + 1])

    # Knock through wall segments: always along the corridor, sometimes elsewhere.
    for a, b in edges:
        along = in_corridor(a) and in_corridor(b)
        if along or (not in_corridor(a) and not in_corridor(b) and rng.random() < 0.15):
            walls[segment(a, b)] = False
            parent[_find(parent, a)] = _find(parent, b)
    # Doors: a random spanning tree over the remaining walls, plus extra doors (most rooms get
    # one onto the corridor).
    for e in rng.permutation(len(edges)):
        a, b = edges[int(e)]
        ra, rb = _find(parent, a), _find(parent, b)
        tree_edge = ra != rb
        if tree_edge:
            parent[ra] = rb
        p_extra = 0.6 if in_corridor(a) != in_corridor(b) else 0.2
        if not (tree_edge or rng.random() < p_extra):
            continue
        ys, xs = segment(a, b)
        length = max(ys.stop - ys.start, xs.stop - xs.start)
        width = min(length, 2 if rng.random() < 0.3 else 1)
        off = int(rng.integers(0, length - width + 1))
        if xs.stop - xs.start == 1:  # vertical wall
            walls[ys.start + off : ys.start + off + width, xs.start] = False
        else:
            walls[ys.start, xs.start + off : xs.start + off + width] = False
    # Furniture: a block whose 8-neighbour ring is all floor cannot disconnect anything.
    for _ in range(int(rng.integers(0, 7))):
        bh, bw = int(rng.integers(1, 3)), int(rng.integers(1, 3))
        y = int(rng.integers(2, size - 2 - bh + 1))
        x = int(rng.integers(2, size - 2 - bw + 1))
        if not walls[y - 1 : y + bh + 1, x - 1 : x + bw + 1].any():
            walls[y : y + bh, x : x + bw] = True
    return walls


_GENERATORS = {"rooms": _generate_rooms, "bsp": _generate_bsp, "house": _generate_house}


def generate_layout(seed: int, family: str = "rooms", size: int = 17) -> Layout:
    """Generate one connected layout; deterministic in (seed, family, size)."""
    if family not in _GENERATORS:
        raise ValueError(f"family must be one of {FAMILIES}, got {family!r}")
    if not isinstance(size, int | np.integer) or size < MIN_SIZE:
        raise ValueError(f"size must be an int >= {MIN_SIZE}, got {size!r}")
    rng = np.random.default_rng([int(seed), FAMILIES.index(family), int(size)])
    for _ in range(100):
        walls = _GENERATORS[family](rng, int(size))
        try:  # Layout checks border and connectivity; a disconnected draw is redrawn
            return Layout(walls=walls, family=family, seed=int(seed))
        except ValueError:
            continue
    raise RuntimeError(f"could not generate a connected {family} layout for seed {seed}")


def _distinct_layouts(family: str, size: int, seeds: range) -> Iterator[Layout]:
    """The layouts of ``seeds`` in order, skipping wall maps already yielded."""
    seen: set[str] = set()
    for seed in seeds:
        lay = generate_layout(seed, family, size)
        if lay.digest not in seen:
            seen.add(lay.digest)
            yield lay


def _house_family(family: str | None) -> str:
    family = HOUSE_FAMILY if family is None else family
    if family not in HOUSE_FAMILIES:
        raise ValueError(f"family must be one of {HOUSE_FAMILIES} (bsp is held out), got {family!r}")
    return family


def training_pool(size: int = 17, family: str | None = None) -> tuple[Layout, ...]:
    """Every layout a training split can hold: the distinct layouts of ``family`` (default
    HOUSE_FAMILY) of training seeds [0, TRAIN_POOL_SEEDS), in seed order; a train split of n
    layouts is its first n. Small houses have fewer distinct layouts ("rooms" at size 9: about
    570)."""
    return _training_pool(size, _house_family(family))


@lru_cache(maxsize=16)
def _training_pool(size: int, family: str) -> tuple[Layout, ...]:
    seeds = range(SPLIT_SEED_BASE["train"], SPLIT_SEED_BASE["train"] + TRAIN_POOL_SEEDS)
    return tuple(_distinct_layouts(family, size, seeds))


def layout_split(
    split: str, n_layouts: int | None = None, size: int = 17, family: str | None = None
) -> tuple[Layout, ...]:
    """The layouts of one split.

    ``family`` is the family of train / val / test (default HOUSE_FAMILY, or "rooms");
    test_family is always "bsp", kept apart from that family's training pool.

    ``n_layouts`` defaults to DEFAULT_SPLIT_SIZE[split] (20 training layouts: the data-scarce
    regime). "train" is the first ``n_layouts`` of ``training_pool(size)`` (at most its size).
    The other splits skip any layout equal to one of the *whole* training pool, whatever the
    training split's size, or to one of an earlier split's default set ("val" before "test"
    before "test_family"), so they are disjoint in content, not only in seed.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return _layout_split(split, n_layouts, size, _house_family(family))


@lru_cache(maxsize=64)
def _layout_split(split: str, n_layouts: int | None, size: int, family: str) -> tuple[Layout, ...]:
    n = DEFAULT_SPLIT_SIZE[split] if n_layouts is None else n_layouts
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n_layouts must be a positive int, got {n_layouts!r}")
    if n > 1_000_000:
        raise ValueError(f"n_layouts must be <= 1e6, got {n}")
    if split == "train":
        out = list(itertools.islice(
            _distinct_layouts(family, size, range(TRAIN_POOL_SEEDS)), n
        ))
        if len(out) < n:
            raise ValueError(
                f"n_layouts must be <= {len(training_pool(size, family))} for the train split at size "
                f"{size} (the distinct layouts of the training pool), got {n}"
            )
        return tuple(out)
    excluded = {lay.digest for lay in training_pool(size, family)}
    for earlier in SPLITS[1 : SPLITS.index(split)]:
        excluded |= {lay.digest for lay in _layout_split(earlier, None, size, family)}
    base = SPLIT_SEED_BASE[split]
    tries = min(20 * n + 1000, 1_000_000)  # small houses can run out of new layouts
    out = []
    split_family = "bsp" if split == "test_family" else family
    for lay in _distinct_layouts(split_family, size, range(base, base + tries)):
        if lay.digest not in excluded:
            out.append(lay)
            if len(out) == n:
                return tuple(out)
    raise ValueError(
        f"n_layouts={n} is too many for the {split} split at size {size}: only {len(out)} of "
        f"{tries} seeds gave a layout outside the training pool and the earlier splits"
    )


def layout_from_strings(rows: list[str] | tuple[str, ...], seed: int = 0) -> Layout:
    """Build a layout from ASCII rows ('#' = wall, anything else = free); handy for tests."""
    if len({len(row) for row in rows}) > 1:
        raise ValueError("rows must all have the same length")
    walls = np.array([[ch == "#" for ch in row] for row in rows], dtype=bool)
    if walls.ndim != 2 or walls.shape[0] < 3 or walls.shape[1] < 3:
        raise ValueError("rows must describe a rectangle of at least 3x3 cells")
    return Layout(walls=walls, family="custom", seed=seed)


def layout_distance(a: Layout | np.ndarray, b: Layout | np.ndarray) -> int:
    """Hamming distance of two wall maps of the same shape: the number of cells that are a wall
    in one and free in the other (a metric on wall maps)."""
    wa = np.asarray(a.walls if isinstance(a, Layout) else a, dtype=bool)
    wb = np.asarray(b.walls if isinstance(b, Layout) else b, dtype=bool)
    if wa.shape != wb.shape:
        raise ValueError(f"layouts must have the same shape, got {wa.shape} and {wb.shape}")
    return int(np.count_nonzero(wa != wb))


def nearest_distances(layouts: tuple[Layout, ...] | list[Layout], pool: tuple[Layout, ...]) -> np.ndarray:
    """For each layout, its ``layout_distance`` to the nearest layout of ``pool``."""
    if not pool:
        raise ValueError("pool must not be empty")
    flat = np.stack([lay.walls.ravel() for lay in pool])
    return np.array(
        [int(np.count_nonzero(flat != lay.walls.ravel(), axis=1).min()) for lay in layouts],
        dtype=np.int64,
    )


def split_distance_report(
    split: str, n_layouts: int | None = None, size: int = 17, family: str | None = None
) -> dict:
    """How far a split is from training: each of its layouts' ``layout_distance`` to the nearest
    layout of the whole training pool (``training_pool(size, family)``), with min / median /
    mean. The train split is inside the pool, so its distances are 0."""
    family = _house_family(family)
    layouts = layout_split(split, n_layouts, size, family)
    pool = training_pool(size, family)
    d = nearest_distances(layouts, pool)
    return {
        "split": split,
        "family": "bsp" if split == "test_family" else family,
        "train_family": family,
        "size": int(size),
        "n_layouts": len(layouts),
        "pool_size": len(pool),
        "distances": d.tolist(),
        "min": int(d.min()),
        "median": float(np.median(d)),
        "mean": float(d.mean()),
        "max": int(d.max()),
    }
