"""The path library: its paths are exactly the self-avoiding walks, and W is the discounted
non-detection weight, checked against brute force and hand-computed entries."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tbro_domains.navigation.path_library import AHEAD, LEFT, STAY, PathLibrary

STEPS = [(-1, 0), (1, 0), (0, -1), (0, 1)]


def brute_force_paths(E: int, tau: int) -> set[tuple[int, ...]]:
    """Every move sequence of length ≤ τ, kept if it stays on the grid and never revisits."""
    start = (E // 2, E // 2)
    out = set()
    for length in range(tau + 1):
        for seq in itertools.product(STEPS, repeat=length):
            cells = [start]
            for dr, dc in seq:
                r, c = cells[-1][0] + dr, cells[-1][1] + dc
                if not (0 <= r < E and 0 <= c < E) or (r, c) in cells:
                    break
                cells.append((r, c))
            else:
                out.add(tuple(r * E + c for r, c in cells))
    return out


@pytest.mark.parametrize(("E", "tau", "K"), [(3, 4, 29), (3, 6, 45), (5, 4, 113), (4, 3, None)])
def test_paths_are_the_self_avoiding_walks(E, tau, K):
    lib = PathLibrary(E, tau)
    got = {tuple(row[: n + 1]) for row, n in zip(lib.cells, lib.length, strict=True)}
    assert got == brute_force_paths(E, tau)
    assert lib.K == len(got)  # no duplicates
    if K is not None:
        assert lib.K == K  # the prototype's counts (issue): 29, 113 at (3, 4), (5, 4)
    # early stops stay put
    for row, n in zip(lib.cells, lib.length, strict=True):
        assert (row[n:] == row[n]).all()


def test_weights_by_hand():
    """E = 3, τ = 2, γ = 0.9: the path centre → ahead → ahead-left corner."""
    lib = PathLibrary(3, 2, gamma=0.9)
    k = next(i for i, (row, n) in enumerate(zip(lib.cells, lib.length, strict=True))
             if n == 2 and tuple(row) == (4, 1, 0))
    assert lib.first_move[k] == AHEAD
    w = lib.W[k]
    gamma_sum = 0.9 + 0.81
    assert lib.Gamma == pytest.approx(gamma_sum)
    assert w[4] == 0.0                           # the agent's cell: detected at s = 0
    assert w[1] == pytest.approx(0.0)            # detected at step 1: never counted
    assert w[0] == pytest.approx(0.9)            # undetected after step 1, found at step 2
    assert w[8] == pytest.approx(gamma_sum)      # never visited
    assert w[lib.outside] == pytest.approx(gamma_sum)
    stay = int(np.flatnonzero(lib.length == 0)[0])
    assert lib.first_move[stay] == STAY
    assert np.allclose(np.delete(lib.W[stay], 4), gamma_sum)


def test_radius_detection_sees_the_neighbours_at_once():
    lib = PathLibrary(5, 2, gamma=0.9, radius=1)
    near = lib.within(1)
    assert near.sum() == 5
    assert np.allclose(lib.W[:, near], 0.0)
    # a cell two steps ahead is detected after one move ahead (it is then a neighbour)
    k = next(i for i, (row, n) in enumerate(zip(lib.cells, lib.length, strict=True))
             if n == 1 and lib.first_move[i] == AHEAD)
    two_ahead = (5 // 2 - 2) * 5 + 5 // 2
    assert lib.W[k, two_ahead] == pytest.approx(0.0)
    kl = next(i for i, n in enumerate(lib.length) if n == 1 and lib.first_move[i] == LEFT)
    assert lib.W[kl, two_ahead] == pytest.approx(0.9 + 0.81)


def test_costs_price_length_and_blocked_cells():
    lib = PathLibrary(3, 3)
    blocked = np.zeros(lib.V)
    blocked[1] = 1.0  # the cell ahead
    c = lib.path_costs(kappa=0.5, blocked=blocked, block_penalty=10.0)
    enters = np.array([1 in row[1 : n + 1] for row, n in zip(lib.cells, lib.length,
                                                            strict=True)])
    assert np.allclose(c, 0.5 * lib.length + 10.0 * enters)
    with pytest.raises(ValueError, match="blocked must have shape"):
        lib.path_costs(blocked=np.zeros(3), block_penalty=1.0)


@pytest.mark.parametrize(("kw", "match"), [({"E": 0, "tau": 2}, "E must"),
                                           ({"E": 3, "tau": 0}, "tau must"),
                                           ({"E": 3, "tau": 2, "gamma": 1.5}, "gamma"),
                                           ({"E": 3, "tau": 2, "radius": -1}, "radius")])
def test_bad_arguments(kw, match):
    with pytest.raises(ValueError, match=match):
        PathLibrary(**kw)
