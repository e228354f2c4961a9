"""MultiON episode metrics (Wani et al. 2020, habitat ``nav.py``), on grid geodesics.

Per episode with m goals, k of them found:

* Success  S = 1[k = m]
* Progress P = k / m
* SPL      = S * G_m / max(G_m, L_T)
* PPL      = P * G_k / max(G_k, L_{t_k})   (0 when k = 0)

G_j is the optimal route length start -> g_1 -> ... -> g_j (point-to-point geodesics, not shortened
by the success radius), L_T the agent's path length over the episode and L_{t_k} its path length at
the k-th correct FOUND (wandering afterwards does not lower PPL). Path length = number of
successful forward moves, in the same cell unit as the geodesics.

S-MON uses the episode's goal order. U-MON (not in the MultiON code; the analogue proposed in
``reference/multion.md``) uses the shortest visiting order: G_m = min over permutations of all
goals, and G_k = the shortest route from the start visiting exactly the found set F in any order.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

TASKS: tuple[str, ...] = ("smon", "umon")
METRIC_KEYS: tuple[str, ...] = (
    "success", "progress", "spl", "ppl", "length", "goals_found", "steps",
)


def route_length(start: Sequence[float], pairwise: np.ndarray, order: Sequence[int]) -> float:
    """Length of start -> goals[order[0]] -> goals[order[1]] -> ... (0 for an empty order)."""
    if len(order) == 0:
        return 0.0
    total = float(start[order[0]])
    for a, b in itertools.pairwise(order):
        total += float(pairwise[a, b])
    return total


def shortest_route(
    start: Sequence[float], pairwise: np.ndarray, subset: Iterable[int]
) -> tuple[float, tuple[int, ...]]:
    """Shortest route from the start visiting every goal in ``subset`` (any order), by brute
    force over permutations (m <= 3 here, fine up to ~8). Returns (length, order); ties keep
    the lexicographically first order."""
    items = tuple(sorted(set(int(i) for i in subset)))
    if not items:
        return 0.0, ()
    best, best_order = math.inf, items
    for perm in itertools.permutations(items):
        length = route_length(start, pairwise, perm)
        if length < best:
            best, best_order = length, perm
    return best, best_order


@dataclass(frozen=True)
class EpisodeRecord:
    """Everything the metrics need from one episode (MultiON's ``raw_metrics`` plus G_m, G_k).

    ``subgoal_geodesics[j]`` is G_{j+1} and ``subgoal_path_lengths[j]`` is L_{t_{j+1}} for the
    found goals (j < k); ``geodesic_total`` is G_m, ``geodesic_found`` is G_k (0 if k = 0).
    """

    task: str
    num_goals: int
    goals_found: int
    geodesic_total: float
    geodesic_found: float
    path_length: float
    path_length_at_last_find: float
    steps: int
    subgoal_geodesics: tuple[float, ...] = ()
    subgoal_path_lengths: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {TASKS}, got {self.task!r}")
        if self.num_goals < 1:
            raise ValueError(f"num_goals must be >= 1, got {self.num_goals}")
        if not 0 <= self.goals_found <= self.num_goals:
            raise ValueError(
                f"goals_found must be in [0, {self.num_goals}], got {self.goals_found}"
            )
        for name in ("geodesic_total", "geodesic_found", "path_length",
                     "path_length_at_last_find"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.path_length_at_last_find > self.path_length:
            raise ValueError("path_length_at_last_find must be <= path_length")


def make_record(
    task: str,
    start_distances: Sequence[float],
    pairwise_distances: np.ndarray,
    found_order: Sequence[int],
    path_lengths_at_finds: Sequence[float],
    path_length: float,
    steps: int,
) -> EpisodeRecord:
    """Build a record from geodesics (start -> goal i, goal i -> goal j) and the episode's events.

    ``found_order`` lists goal indices in the order they were FOUND (S-MON: must be 0, 1, ...),
    ``path_lengths_at_finds`` the agent's path length at each of those FOUNDs.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    start = [float(d) for d in start_distances]
    pairwise = np.asarray(pairwise_distances, dtype=np.float64)
    m = len(start)
    if pairwise.shape != (m, m):
        raise ValueError(f"pairwise_distances must have shape ({m}, {m}), got {pairwise.shape}")
    found = [int(i) for i in found_order]
    if len(found) != len(path_lengths_at_finds):
        raise ValueError("found_order and path_lengths_at_finds must have the same length")
    if len(set(found)) != len(found) or any(not 0 <= i < m for i in found):
        raise ValueError(f"found_order must list distinct goal indices in [0, {m}), got {found}")
    if task == "smon":
        if found != list(range(len(found))):
            raise ValueError(f"S-MON goals must be found in order 0, 1, ...; got {found}")
        order = list(range(m))
        cumulative = [route_length(start, pairwise, order[: j + 1]) for j in range(m)]
        total = cumulative[-1]
        subgoals = tuple(cumulative[: len(found)])
    else:
        total, _ = shortest_route(start, pairwise, range(m))
        subgoals = tuple(shortest_route(start, pairwise, found[: j + 1])[0]
                         for j in range(len(found)))
    g_found = subgoals[-1] if subgoals else 0.0
    lengths = tuple(float(x) for x in path_lengths_at_finds)
    return EpisodeRecord(
        task=task,
        num_goals=m,
        goals_found=len(found),
        geodesic_total=float(total),
        geodesic_found=float(g_found),
        path_length=float(path_length),
        path_length_at_last_find=lengths[-1] if lengths else 0.0,
        steps=int(steps),
        subgoal_geodesics=subgoals,
        subgoal_path_lengths=lengths,
    )


def _ratio(g: float, length: float) -> float:
    """g / max(g, length), with 0/0 (a zero-length optimal route walked perfectly) = 1."""
    denom = max(g, length)
    return 1.0 if denom == 0 else g / denom


def episode_metrics(record: EpisodeRecord) -> dict[str, float]:
    """MultiON's per-episode metrics as floats (keys: METRIC_KEYS)."""
    k, m = record.goals_found, record.num_goals
    success = 1.0 if k == m else 0.0
    progress = k / m
    spl = success * _ratio(record.geodesic_total, record.path_length)
    ppl = progress * _ratio(record.geodesic_found, record.path_length_at_last_find) if k else 0.0
    return {
        "success": success,
        "progress": float(progress),
        "spl": float(spl),
        "ppl": float(ppl),
        "length": float(record.path_length),
        "goals_found": float(k),
        "steps": float(record.steps),
    }


def average_metrics(records: Iterable[EpisodeRecord | dict[str, float]]) -> dict[str, float]:
    """Mean of each metric over episodes (records or per-episode metric dicts), plus
    ``"episodes"``, the count. Raises ValueError on an empty input."""
    rows = [episode_metrics(r) if isinstance(r, EpisodeRecord) else r for r in records]
    if not rows:
        raise ValueError("records must contain at least one episode")
    out = {key: float(np.mean([float(r[key]) for r in rows])) for key in METRIC_KEYS}
    out["episodes"] = float(len(rows))
    return out
