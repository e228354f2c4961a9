"""Procedurally generated multi-room house layouts for the MultiON grid environment.

A layout is a static wall map (True = wall) with a solid outer border and every free cell
4-connected to every other. Two generator families exist so generalisation can be tested
on a room-generation scheme no training run has seen:

* ``"rooms"`` (train / val / test): a jittered grid of 2-3 x 2-3 rectangular rooms separated by
  full-length walls, connected by doorways along a random spanning tree plus a few extra doors.
* ``"bsp"`` (test_family): recursive binary space partitioning with irregular, T-junction walls,
  one doorway per split, and optional pillars.

Splits are disjoint by seed range *and* by content: val / test / test_family sets skip any layout
whose wall map equals a layout of the whole training pool (``training_pool``: every layout a
training split of any size can hold), or one of an earlier split's default set. Everything is
deterministic per seed.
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
FAMILIES: tuple[str, ...] = ("rooms", "bsp")
SPLIT_FAMILY: dict[str, str] = {
    "train": "rooms",
    "val": "rooms",
    "test": "rooms",
    "test_family": "bsp",
}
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
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    for r in range(nrows):
        for c in range(ncols):
            if c + 1 < ncols:
                edges.append(((c, r), (c + 1, r)))
            if r + 1 < nrows:
                edges.append(((c, r), (c, r + 1)))
    order = rng.permutation(len(edges))
    parent = {(c, r): (c, r) for r in range(nrows) for c in range(ncols)}

    def find(a: tuple[int, int]) -> tuple[int, int]:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for e in order:
        a, b = edges[int(e)]
        ra, rb = find(a), find(b)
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


_GENERATORS = {"rooms": _generate_rooms, "bsp": _generate_bsp}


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


@lru_cache(maxsize=16)
def training_pool(size: int = 17) -> tuple[Layout, ...]:
    """Every layout a training split can hold: the distinct "rooms" layouts of training seeds
    [0, TRAIN_POOL_SEEDS), in seed order; a train split of n layouts is its first n. Small
    houses have fewer distinct layouts (size 9: about 570)."""
    seeds = range(SPLIT_SEED_BASE["train"], SPLIT_SEED_BASE["train"] + TRAIN_POOL_SEEDS)
    return tuple(_distinct_layouts(SPLIT_FAMILY["train"], size, seeds))


@lru_cache(maxsize=64)
def layout_split(split: str, n_layouts: int | None = None, size: int = 17) -> tuple[Layout, ...]:
    """The layouts of one split.

    ``n_layouts`` defaults to DEFAULT_SPLIT_SIZE[split] (20 training layouts: the data-scarce
    regime). "train" is the first ``n_layouts`` of ``training_pool(size)`` (at most its size).
    The other splits skip any layout equal to one of the *whole* training pool, whatever the
    training split's size, or to one of an earlier split's default set ("val" before "test"
    before "test_family"), so they are disjoint in content, not only in seed.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    n = DEFAULT_SPLIT_SIZE[split] if n_layouts is None else n_layouts
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n_layouts must be a positive int, got {n_layouts!r}")
    if n > 1_000_000:
        raise ValueError(f"n_layouts must be <= 1e6, got {n}")
    if split == "train":
        out = list(itertools.islice(
            _distinct_layouts(SPLIT_FAMILY["train"], size, range(TRAIN_POOL_SEEDS)), n
        ))
        if len(out) < n:
            raise ValueError(
                f"n_layouts must be <= {len(training_pool(size))} for the train split at size "
                f"{size} (the distinct layouts of the training pool), got {n}"
            )
        return tuple(out)
    excluded = {lay.digest for lay in training_pool(size)}
    for earlier in SPLITS[1 : SPLITS.index(split)]:
        excluded |= {lay.digest for lay in layout_split(earlier, None, size)}
    base = SPLIT_SEED_BASE[split]
    tries = min(20 * n + 1000, 1_000_000)  # small houses can run out of new layouts
    out = []
    for lay in _distinct_layouts(SPLIT_FAMILY[split], size, range(base, base + tries)):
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
