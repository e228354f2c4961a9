"""Geometry hot paths: BFS geodesics, fog of war occlusion, heading-up crops, raycast RGB-D,
privileged direction labels."""

import math

import numpy as np
import pytest

from tbro_domains.navigation.env import MAP_EXPLORED, MAP_FREE, MAP_OBJECTS, MAP_WALL, MultiONEnv
from tbro_domains.navigation.env.geometry import FORWARD, RIGHT, bfs_distance_field, bfs_distance_fields
from tbro_domains.navigation.layouts import generate_layout, layout_from_strings

OPEN = layout_from_strings(["#" * 11] + ["#" + "." * 9 + "#"] * 9 + ["#" * 11])


def floyd_warshall(walls):
    h, w = walls.shape
    n = h * w
    d = np.full((n, n), np.inf)
    for y in range(h):
        for x in range(w):
            if walls[y, x]:
                continue
            i = y * w + x
            d[i, i] = 0
            for nx, ny in ((x + 1, y), (x, y + 1)):
                if nx < w and ny < h and not walls[ny, nx]:
                    j = ny * w + nx
                    d[i, j] = d[j, i] = 1
    for k in range(n):
        d = np.minimum(d, d[:, k : k + 1] + d[k : k + 1, :])
    return d


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bfs_equals_floyd_warshall(seed):
    rng = np.random.default_rng(seed)
    walls = rng.random((7, 8)) < 0.3  # random, possibly disconnected, no border
    fw = floyd_warshall(walls)
    for y in range(7):
        for x in range(8):
            field = bfs_distance_field(walls, (x, y))
            expect = fw[y * 8 + x].reshape(7, 8) if not walls[y, x] else np.full((7, 8), np.inf)
            assert np.array_equal(field, expect.astype(np.float32)), (x, y)
    # The batched BFS over all cells at once gives the same all-pairs matrix.
    cells = np.array([(x, y) for y in range(7) for x in range(8)])
    batched = bfs_distance_fields(walls, cells).reshape(56, 56)
    fw[walls.reshape(-1)] = np.inf  # rows of wall sources: unreachable everywhere
    assert np.array_equal(batched, fw.astype(np.float32))


def test_env_geodesics_match_bfs_on_generated_layout():
    env = MultiONEnv(m=3)
    env.reset(seed=4)
    walls = env._geo.layout.walls
    fw = floyd_warshall(walls)
    w = walls.shape[1]
    x, y = env.agent_pos
    for i, (gx, gy) in enumerate(env._goal_cells):
        assert env._start_distances[i] == fw[y * w + x, gy * w + gx]


def segment_hits_wall(walls, a, b, samples=400):
    """Brute force: does the segment between the centres of cells a and b pass through a wall
    cell other than b itself?"""
    (ax, ay), (bx, by) = a, b
    for t in np.linspace(0, 1, samples)[1:-1]:
        cx = math.floor(ax + 0.5 + t * (bx - ax))
        cy = math.floor(ay + 0.5 + t * (by - ay))
        if (cx, cy) != (bx, by) and walls[cy, cx]:
            return True
    return False


@pytest.mark.parametrize(("family", "seed"), [("rooms", 0), ("bsp", 3)])
def test_fog_never_reveals_a_cell_behind_a_wall(family, seed):
    lay = generate_layout(seed, family, 17)
    env = MultiONEnv(agent="oracleegomap", layouts=[lay], max_steps=10_000)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    walls = lay.walls
    before = env.explored_mask()
    n_seen = 0
    for _ in range(150):
        env.step(int(rng.integers(1, 4)))
        vis = env.visible_cells()
        n_seen += len(vis)
        for x, y in vis:
            assert not segment_hits_wall(walls, env.agent_pos, (x, y)), (env.agent_pos, (x, y))
        after = env.explored_mask()
        assert np.all(after >= before)  # accumulated
        assert np.all(after[vis[:, 1], vis[:, 0]])
        before = after
    assert n_seen > 150 * 3  # the cone does reveal cells


def test_fog_stops_at_a_wall_and_map_is_masked():
    lay = layout_from_strings(["#########", "#...#...#", "#...#...#", "#...#...#", "#.......#",
                               "#########"])
    env = MultiONEnv(agent="oracleegomap", layouts=[lay], m=1, k=2, crop_size=9,
                     min_start_distance=0)
    obs, _ = env.reset(seed=0, options={"agent_pos": (3, 2), "agent_dir": 0,
                                        "goal_cells": [(6, 2)], "goal_categories": [1]})
    explored = env.explored_mask()
    assert explored[2, 4]  # the wall ahead is revealed
    assert not explored[:4, 5:].any()  # nothing behind it
    assert explored[2, 3]  # the agent's cell
    assert explored[1, 4] and explored[3, 4]  # diagonal wall cells: the sight line grazes a corner
    assert not explored[1, 3] and not explored[3, 3]  # beside the agent: outside the 79 deg cone
    m = obs["map"]
    c = 4
    # Goal behind the wall is hidden in the ego map but shown in the oracle map.
    assert m[MAP_OBJECTS + 1].sum() == 0
    assert m[MAP_WALL, c - 1, c] == 1 and m[MAP_EXPLORED, c - 1, c] == 1
    assert m[MAP_EXPLORED, c - 3, c] == 0  # beyond the wall, unexplored
    full = MultiONEnv(agent="oraclemap", layouts=[lay], m=1, k=2, crop_size=9,
                      min_start_distance=0)
    obs, _ = full.reset(seed=0, options={"agent_pos": (3, 2), "agent_dir": 0,
                                         "goal_cells": [(6, 2)], "goal_categories": [1]})
    assert obs["map"][MAP_OBJECTS + 1, c - 3, c] == 1


def test_sight_cannot_squeeze_between_diagonal_walls():
    # Agent at (1, 2) facing north; (2, 1) is diagonal ahead-right, beside the corner shared
    # with (1, 1) and (2, 2). Both walls: blocked. One wall: the sight line grazes it, visible.
    for row1, visible in (("##..#", False), ("#...#", True)):
        lay = layout_from_strings(["#####", row1, "#.#.#", "#...#", "#####"])
        env = MultiONEnv(agent="oracleegomap", layouts=[lay], m=1, k=2, min_start_distance=0)
        env.reset(seed=0, options={"agent_pos": (1, 2), "agent_dir": 3, "goal_cells": [(3, 3)]})
        vis = {tuple(c) for c in env.visible_cells().tolist()}
        assert ((2, 1) in vis) == visible, row1
        assert (1, 1) in vis  # straight ahead


@pytest.mark.parametrize("agent", ["oraclemap", "oracleegomap"])
@pytest.mark.parametrize("heading", [0, 1, 2, 3])
def test_map_crop_is_heading_up_and_centred(agent, heading):
    env = MultiONEnv(agent=agent, layouts=[OPEN], m=2, k=4, crop_size=7, min_start_distance=0)
    ax, ay = 5, 5
    fx, fy = FORWARD[heading]
    rx, ry = RIGHT[heading]
    ahead = (ax + 2 * fx, ay + 2 * fy)
    right = (ax + rx, ay + ry)
    obs, _ = env.reset(seed=0, options={"agent_pos": (ax, ay), "agent_dir": heading,
                                        "goal_cells": [ahead, right], "goal_categories": [3, 1]})
    m = obs["map"]
    c = 3
    ahead_ch = m[MAP_OBJECTS + 3]
    assert ahead_ch[c - 2, c] == 1 and ahead_ch.sum() == 1  # two rows above the centre
    right_ch = m[MAP_OBJECTS + 1]
    if agent == "oraclemap":  # (the cell to the right is outside the 79 deg view cone)
        assert right_ch[c, c + 1] == 1 and right_ch.sum() == 1
    else:
        assert right_ch.sum() == 0
    assert m[MAP_FREE, c, c] == 1 and m[MAP_EXPLORED, c, c] == 1
    # The house wall 5 cells ahead appears above the centre; nothing else along that column.
    env2 = MultiONEnv(agent="oraclemap", layouts=[OPEN], m=1, k=4, crop_size=13)
    obs2, _ = env2.reset(seed=0, options={"agent_pos": (ax, ay), "agent_dir": heading,
                                          "goal_cells": [(1, 1)]})
    col = obs2["map"][MAP_WALL, :, 6]
    assert col[6 - 5] == 1 and col[6 - 4 : 7].sum() == 0 and col[0] == 0  # outside: 0


def test_raycast_depth_and_object_colour():
    env = MultiONEnv(layouts=[OPEN], m=1, k=4, min_start_distance=0, max_depth=10.0)
    obs, _ = env.reset(seed=0, options={"agent_pos": (2, 5), "agent_dir": 0,
                                        "goal_cells": [(4, 5)], "goal_categories": [2]})
    rgbd = obs["rgbd"]
    _, h, w = rgbd.shape
    top = rgbd[:, 0, w // 2]
    assert top[3] < 7.5 / 10  # the top row shows the ceiling, nearer than the wall
    # The blue object 2 cells ahead covers the centre column near the horizon at depth 2.
    from tbro_domains.navigation.env import CATEGORY_RGB

    centre = rgbd[:, h // 2, w // 2]
    assert centre[3] == pytest.approx(2 / 10)
    shade = 1 - 0.6 * centre[3]
    assert np.allclose(centre[:3], CATEGORY_RGB[2] * shade, atol=1e-5)
    # Without the object, the centre pixel is the wall face at x = 10, 7.5 cells ahead.
    obs, _ = env.reset(seed=0, options={"agent_pos": (2, 5), "agent_dir": 0,
                                        "goal_cells": [(2, 1)], "goal_categories": [2]})
    assert obs["rgbd"][3, h // 2, w // 2] == pytest.approx(7.5 / 10, abs=1e-5)
    assert obs["rgbd"].min() >= 0 and obs["rgbd"].max() <= 1


def test_object_behind_a_wall_is_not_rendered():
    lay = layout_from_strings(["#########", "#...#...#", "#...#...#", "#...#...#", "#.......#",
                               "#########"])
    env = MultiONEnv(layouts=[lay], m=1, k=2, min_start_distance=0)
    from tbro_domains.navigation.env import CATEGORY_RGB

    for cell, visible in (((6, 2), False), ((3, 2), None)):
        obs, _ = env.reset(seed=0, options={"agent_pos": (1, 2), "agent_dir": 0,
                                            "goal_cells": [cell], "goal_categories": [0]})
        rgb = obs["rgbd"][:3]
        shade = 1 - 0.6 * obs["rgbd"][3]
        match = np.all(np.abs(rgb - CATEGORY_RGB[0][:, None, None] * shade) < 1e-5, axis=0)
        assert match.any() == (visible is None)


@pytest.mark.parametrize(
    ("offset", "bins", "seen"),
    [((0, -3), {0}, 1), ((3, 0), {3}, 0), ((0, 3), {6}, 0), ((-3, 0), {9}, 0),
     ((3, -3), {1, 2}, 1), ((-1, -3), {11}, 1)],
)
def test_privileged_direction_distance_and_seen(offset, bins, seen):
    env = MultiONEnv(layouts=[OPEN], m=1, k=4, min_start_distance=0)
    _, info = env.reset(seed=0, options={"agent_pos": (5, 5), "agent_dir": 3,  # facing north
                                         "goal_cells": [(5 + offset[0], 5 + offset[1])]})
    p = info["privileged"]
    assert p["direction"] in bins  # clockwise from the heading, 30 deg bins centred on 0
    assert p["distance_bin"] == int(math.hypot(*offset))
    assert p["seen"] == seen
    assert p["distance"] == abs(offset[0]) + abs(offset[1])  # open room: Manhattan


def test_raycast_wall_depth_matches_brute_force_ray_march():
    lay = generate_layout(5, "bsp", 17)
    env = MultiONEnv(layouts=[lay])
    env.reset(seed=0)
    cam = env.camera
    depth, _ = cam.wall_table(env._geo)
    rng = np.random.default_rng(0)
    cells = env._geo.free_cells
    ts = np.arange(1, 20_001) * 1e-3  # march 20 cells along the ray in 0.001 steps
    for i in rng.choice(len(cells), size=12, replace=False):
        x, y = cells[i]
        for h in range(4):
            for col in (0, 7, 16, 31):
                slope = cam.column_slope[col]
                dx = FORWARD[h, 0] + RIGHT[h, 0] * slope
                dy = FORWARD[h, 1] + RIGHT[h, 1] * slope
                px = np.floor(x + 0.5 + ts * dx).astype(int).clip(0, 16)
                py = np.floor(y + 0.5 + ts * dy).astype(int).clip(0, 16)
                first = ts[np.argmax(lay.walls[py, px])]  # forward component of dir is 1
                assert depth[i, h, col] == pytest.approx(first, abs=2e-3), (x, y, h, col)


def test_wall_slice_height_is_inverse_to_depth():
    env = MultiONEnv(layouts=[OPEN], m=1, k=4, min_start_distance=0)
    heights = {}
    for x in (8, 5, 2):  # wall face at x = 10: 1.5, 4.5 and 7.5 cells ahead
        obs, _ = env.reset(seed=0, options={"agent_pos": (x, 5), "agent_dir": 0,
                                            "goal_cells": [(1, 1)]})
        d = 9.5 - x
        col = obs["rgbd"][3, :, 16]
        heights[d] = int(np.sum(np.isclose(col, d / 10, atol=1e-6)))
    for d, rows in heights.items():
        assert abs(rows - env.camera.focal / d) <= 2, (d, rows)  # pinhole: height = f / depth
    assert heights[1.5] > heights[4.5] > heights[7.5] >= 1
