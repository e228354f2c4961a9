"""MultiON (Wani et al. 2020) on a minigrid house: find m objects, in order (S-MON) or in any
order (U-MON), calling FOUND near each.

minigrid provides the grid, seeding and top-down rendering; the per-step hot paths (geodesics,
raycast RGB-D, fog of war, map crops) work on cached numpy arrays from ``geometry`` / ``raycast``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from minigrid.core.grid import Grid
from minigrid.core.mission import MissionSpace
from minigrid.core.world_object import Wall
from minigrid.minigrid_env import MiniGridEnv

from tbro_domains.navigation.env.geometry import (
    FORWARD,
    RIGHT,
    LayoutGeometry,
    ViewCone,
    crop_offsets,
    layout_geometry,
)
from tbro_domains.navigation.env.objects import CATEGORY_RGB, MAX_CATEGORIES, CategoryObject
from tbro_domains.navigation.env.raycast import Camera
from tbro_domains.navigation.layouts import (
    HOUSE_FAMILIES,
    HOUSE_FAMILY,
    SPLITS,
    Layout,
    layout_split,
)
from tbro_domains.navigation.metrics import EpisodeRecord, episode_metrics, make_record

TASKS: tuple[str, ...] = ("smon", "umon")
AGENTS: tuple[str, ...] = ("nomap", "oraclemap", "oracleegomap")
RADIUS_METRICS: tuple[str, ...] = ("geodesic", "euclidean")
FOUND, FORWARD_ACTION, TURN_LEFT, TURN_RIGHT = 0, 1, 2, 3
NO_ACTION = 4  # "prev_action" at reset
N_DIRECTION_BINS = 12
# Map channels: 0 free, 1 wall, 2 explored (oraclemap: inside the map), 3.. one per category.
MAP_FREE, MAP_WALL, MAP_EXPLORED, MAP_OBJECTS = 0, 1, 2, 3


def _mission() -> str:
    return "find the goal objects"


def _require_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an int, got {value!r}")
    if value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be {bound}, got {value}")
    return int(value)


def _require_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return str(value)


def _require_number(name: str, value: Any, low: float | None = None,
                    strict: bool = False) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (out < low or (strict and out == low)):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {low}, got {value!r}")
    return out


class MultiONEnv(MiniGridEnv):
    """Multi-object navigation on procedurally generated grid houses.

    Actions: 0 FOUND, 1 forward (into a wall: no-op; objects are walk-through), 2 turn left,
    3 turn right (90 degrees). FOUND succeeds when the current goal (S-MON) / any unfound goal
    (U-MON) is within ``success_radius`` (geodesic BFS cells or Euclidean); a wrong FOUND ends
    the episode; ``max_steps`` truncates it. ``step()`` after the end raises until ``reset()``.

    Observation (``spaces.Dict``):

    * ``rgbd`` float32 (4, image_height, image_width): egocentric raycast RGB + depth / max_depth;
    * ``goal`` float32 (k,): one-hot of the current goal's category (S-MON) / multi-hot of the
      remaining goals' categories (U-MON);
    * ``prev_action`` Discrete(5): the previous action, 4 at reset;
    * ``map`` float32 (3 + k, crop_size, crop_size), oracle agents only: heading-up crop centred
      on the agent (row 0 = ahead) with channels 0 free, 1 wall, 2 explored, 3 + c category c.
      oracleegomap masks every channel by the accumulated fog of war (view cone ``fog_fov``,
      radius ``fog_radius``, wall occlusion); for oraclemap "explored" = inside the house.

    ``info["privileged"]`` (training-only labels, never observed): goal_positions (m, 2) int
    (x, y), goal_categories (m,), found (m,) bool, current_goal (index of the current /
    nearest-unfound goal, m when none is left), current_category (-1 when none), distance
    (geodesic cells to it), seen (its cell has been revealed by the fog of war), direction
    (12 bins of 30 degrees clockwise from the heading, bin 0 centred straight ahead),
    distance_bin (floor of the Euclidean distance, clipped to n_distance_bins - 1), agent_pos,
    agent_dir; absent with ``privileged_info=False`` (a quarter of a step's cost, with the
    vector env's merging of it: the baselines without auxiliary heads never read it). On an
    episode's last step ``info["episode_metrics"]`` holds MultiON's metrics
    (``metrics.episode_metrics``).

    Reward: slack_reward (-0.01) + distance_reward_scale * (d_{t-1} - d_t) to the current /
    nearest unfound goal + found_reward (3) per correct FOUND - wrong_found_penalty (0).
    MultiON's shaping is the geodesic progress in metres with 0.25 m forward steps, i.e. 0.25
    per step towards the goal; one cell is one step here, so the default scale is 0.25 (at 1.0
    the shaping was about 85 % of an oracle's return, outweighing the +3 per found).
    ``reset(options=...)`` can fix the layout, goals and start pose for scripted episodes.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 8}

    def __init__(
        self,
        task: str = "smon",
        m: int = 2,
        k: int = 8,
        agent: str = "nomap",
        split: str = "train",
        max_steps: int = 500,
        success_radius: float = 1,
        radius_metric: str = "geodesic",
        crop_size: int = 15,
        size: int = 17,
        n_layouts: int | None = None,
        n_train_layouts: int = 20,
        layout_family: str = HOUSE_FAMILY,
        layouts: Sequence[Layout] | None = None,
        n_distractors: int = 0,
        image_width: int = 32,
        image_height: int = 24,
        hfov: float = 79.0,
        max_depth: float = 10.0,
        fog_fov: float | None = None,
        fog_radius: float = 7.0,
        distance_reward_scale: float = 0.25,
        slack_reward: float = -0.01,
        found_reward: float = 3.0,
        wrong_found_penalty: float = 0.0,
        min_start_distance: int | None = None,
        n_distance_bins: int = 35,
        privileged_info: bool = True,
        render_mode: str | None = None,
        tile_size: int = 16,
    ) -> None:
        """Validate the configuration (ValueError naming the argument) and build the spaces.

        task "smon" | "umon"; m goals in {1, 2, 3} drawn without replacement from k <= 12
        categories; agent "nomap" | "oraclemap" | "oracleegomap" (whether and how ``map`` is
        observed); split "train" | "val" | "test" | "test_family" picks the layout set
        (``layouts.layout_split``): train has n_layouts or else n_train_layouts (20) layouts, the
        others n_layouts or 50, none equal to any layout of the whole training pool
        (``layouts.training_pool``; so n_train_layouts does not change them); size is the house
        side in cells; layout_family the generator of train / val / test ("house", the default,
        or the simpler "rooms"; test_family is always "bsp"); ``layouts`` overrides the split
        with explicit Layout objects.
        success_radius R in cells under radius_metric; crop_size odd map side; n_distractors
        extra objects of non-goal categories; image_width / image_height / hfov / max_depth
        the camera; fog_fov (default hfov) / fog_radius the fog-of-war view cone;
        min_start_distance the least start-to-goal geodesic (default floor(R) + 1);
        privileged_info whether infos carry the ``privileged`` labels.
        """
        self.task = _require_choice("task", task, TASKS)
        self.agent = _require_choice("agent", agent, AGENTS)
        self.split = _require_choice("split", split, SPLITS)
        self.radius_metric = _require_choice("radius_metric", radius_metric, RADIUS_METRICS)
        self.num_categories = _require_int("k", k, 1, MAX_CATEGORIES)
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or m not in (1, 2, 3):
            raise ValueError(f"m must be 1, 2 or 3, got {m!r}")
        if m > self.num_categories:
            raise ValueError(f"m={m} goals cannot be drawn without replacement from k={k}")
        self.num_goals = int(m)
        max_steps = _require_int("max_steps", max_steps, 1)
        self.success_radius = _require_number("success_radius", success_radius, 0.0)
        crop_size = _require_int("crop_size", crop_size, 3)
        if crop_size % 2 == 0:
            raise ValueError(f"crop_size must be odd (agent at the centre), got {crop_size}")
        self.crop_size = crop_size
        self.n_distractors = _require_int("n_distractors", n_distractors, 0)
        if self.n_distractors and self.num_categories == self.num_goals:
            raise ValueError("n_distractors > 0 needs k > m (distractors use non-goal categories)")
        image_width = _require_int("image_width", image_width, 8, 256)
        image_height = _require_int("image_height", image_height, 8, 256)
        hfov = _require_number("hfov", hfov, 1.0)
        if hfov >= 180:
            raise ValueError(f"hfov must be < 180 degrees, got {hfov}")
        max_depth = _require_number("max_depth", max_depth, 0.0, strict=True)
        fog_fov = hfov if fog_fov is None else _require_number("fog_fov", fog_fov, 1.0)
        if fog_fov > 360:
            raise ValueError(f"fog_fov must be <= 360 degrees, got {fog_fov}")
        self.fog_radius = _require_number("fog_radius", fog_radius, 1.0)
        self.distance_reward_scale = _require_number("distance_reward_scale",
                                                     distance_reward_scale)
        self.slack_reward = _require_number("slack_reward", slack_reward)
        self.found_reward = _require_number("found_reward", found_reward)
        self.wrong_found_penalty = _require_number("wrong_found_penalty", wrong_found_penalty)
        self.n_distance_bins = _require_int("n_distance_bins", n_distance_bins, 1)
        if min_start_distance is None:
            min_start_distance = int(math.floor(self.success_radius)) + 1
        self.min_start_distance = _require_int("min_start_distance", min_start_distance, 0)
        tile_size = _require_int("tile_size", tile_size, 2)
        if not isinstance(privileged_info, bool):
            raise ValueError(f"privileged_info must be a bool, got {privileged_info!r}")
        self.privileged_info = privileged_info

        if layouts is None:
            size = _require_int("size", size, 9)
            n_train_layouts = _require_int("n_train_layouts", n_train_layouts, 1)
            if n_layouts is not None:
                n_layouts = _require_int("n_layouts", n_layouts, 1)
            if split == "train" and n_layouts is None:
                n_layouts = n_train_layouts
            layout_family = _require_choice("layout_family", layout_family, HOUSE_FAMILIES)
            self.layouts = layout_split(split, n_layouts, size, layout_family)
        else:
            self.layouts = tuple(layouts)
            if not self.layouts or not all(isinstance(lay, Layout) for lay in self.layouts):
                raise ValueError("layouts must be a non-empty sequence of Layout")
            if len({lay.walls.shape for lay in self.layouts}) != 1:
                raise ValueError("layouts must all have the same shape")
        height, width = self.layouts[0].walls.shape

        super().__init__(
            mission_space=MissionSpace(mission_func=_mission),
            width=width,
            height=height,
            max_steps=max_steps,
            see_through_walls=True,
            agent_view_size=3,
            render_mode=render_mode,
            highlight=False,
            tile_size=tile_size,
        )
        self.camera = Camera(image_width, image_height, hfov, max_depth)
        self.cone = ViewCone.build(fog_fov, self.fog_radius)
        self._cone_key = (float(fog_fov), self.fog_radius)
        self.pad = max(crop_size // 2, int(math.ceil(self.fog_radius))) + 1
        self._crop_offsets = crop_offsets(crop_size)
        self._flat_cache_width = -1
        self.n_map_channels = MAP_OBJECTS + self.num_categories

        obs_spaces: dict[str, spaces.Space] = {
            "rgbd": spaces.Box(0.0, 1.0, (4, image_height, image_width), np.float32),
            "goal": spaces.Box(0.0, 1.0, (self.num_categories,), np.float32),
            "prev_action": spaces.Discrete(5),
        }
        if self.agent != "nomap":
            obs_spaces["map"] = spaces.Box(
                0.0, 1.0, (self.n_map_channels, crop_size, crop_size), np.float32
            )
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Discrete(4)
        self.reward_range = (-math.inf, math.inf)
        self._reset_options: dict[str, Any] = {}
        self._geo: LayoutGeometry | None = None
        self._episode_over = False

    # ------------------------------------------------------------------ episode generation
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode. ``options`` may fix ``layout`` (index into self.layouts),
        ``goal_cells`` ((m, 2) x, y), ``goal_categories`` (m,), ``agent_pos`` (x, y) and
        ``agent_dir`` (0-3); anything not given is drawn from the seeded RNG."""
        self._reset_options = dict(options or {})
        obs, _ = super().reset(seed=seed)
        return obs, self._info(done=False)

    def _set_flat_tables(self, geo: LayoutGeometry) -> None:
        if self._flat_cache_width == geo.padded_width:
            return
        self._cone_targets = [geo.flat_offsets(t) for t in self.cone.targets]
        self._cone_between = [geo.flat_offsets(b) for b in self.cone.between]
        self._cone_corners = [geo.flat_offsets(c) for c in self.cone.corners]  # (N, P, 2)
        self._crop_flat = [geo.flat_offsets(c).reshape(-1) for c in self._crop_offsets]
        self._flat_cache_width = geo.padded_width

    def _gen_grid(self, width: int, height: int) -> None:
        opts = self._reset_options
        rng = self.np_random
        if "layout" in opts:
            idx = int(opts["layout"])
            if not 0 <= idx < len(self.layouts):
                raise ValueError(f"layout index must be in [0, {len(self.layouts)}), got {idx}")
        else:
            idx = int(rng.integers(len(self.layouts)))
        self.layout_index = idx
        layout = self.layouts[idx]
        geo = layout_geometry(layout, self.pad)
        self._geo = geo
        self._set_flat_tables(geo)
        self._wall_depth, self._wall_pixels = self.camera.wall_table(geo)
        free = geo.free_cells
        m = self.num_goals

        if "goal_categories" in opts:
            cats = np.asarray(opts["goal_categories"], dtype=np.int64).reshape(-1)
            if len(cats) != m or len(set(cats.tolist())) != m or not all(
                0 <= c < self.num_categories for c in cats
            ):
                raise ValueError(f"goal_categories must be {m} distinct ints in [0, k)")
        else:
            cats = rng.choice(self.num_categories, size=m, replace=False).astype(np.int64)
        n_obj = m + self.n_distractors
        if "goal_cells" in opts:
            goal_cells = np.asarray(opts["goal_cells"], dtype=np.int64)
            if goal_cells.shape != (m, 2):
                raise ValueError(f"goal_cells must have shape ({m}, 2), got {goal_cells.shape}")
            if len({tuple(c) for c in goal_cells.tolist()}) != m:
                raise ValueError("goal_cells must be distinct")
            for x, y in goal_cells.tolist():
                self._check_free_cell("goal_cells", layout, x, y)
            others = [c for c in map(tuple, free) if c not in set(map(tuple, goal_cells))]
            pick = rng.choice(len(others), size=self.n_distractors, replace=False)
            distractor_cells = np.array([others[i] for i in pick], dtype=np.int64).reshape(-1, 2)
        else:
            if n_obj + 1 > len(free):
                raise ValueError("layout too small for the requested objects")
            pick = rng.choice(len(free), size=n_obj, replace=False)
            goal_cells = free[pick[:m]]
            distractor_cells = free[pick[m:]]
        non_goal = np.setdiff1d(np.arange(self.num_categories), cats)
        distractor_cats = (
            rng.choice(non_goal, size=self.n_distractors, replace=True).astype(np.int64)
            if self.n_distractors else np.zeros(0, dtype=np.int64)
        )
        self._goal_cells = goal_cells.copy()
        self._goal_cells.setflags(write=False)
        self._goal_cats = cats
        self._object_cells = np.concatenate([goal_cells, distractor_cells]).astype(np.int64)
        self._object_cats = np.concatenate([cats, distractor_cats]).astype(np.int64)
        self._object_rgb = CATEGORY_RGB[self._object_cats]
        self._goal_fields = [geo.distance_field((int(x), int(y))) for x, y in goal_cells]

        if "agent_pos" in opts:
            ax, ay = (int(v) for v in opts["agent_pos"])
            self._check_free_cell("agent_pos", layout, ax, ay)
        else:
            dmin = np.min(np.stack([f[free[:, 1], free[:, 0]] for f in self._goal_fields]), 0)
            occupied = np.zeros(len(free), dtype=bool)
            for x, y in self._object_cells:
                occupied |= (free[:, 0] == x) & (free[:, 1] == y)
            ok = (dmin >= self.min_start_distance) & ~occupied
            if not ok.any():  # tiny layouts: fall back to the farthest unoccupied cell
                ok = ~occupied & (dmin == dmin[~occupied].max())
            choice = np.flatnonzero(ok)[int(rng.integers(int(ok.sum())))]
            ax, ay = int(free[choice, 0]), int(free[choice, 1])
        self.agent_pos = (ax, ay)
        self.agent_dir = int(opts.get("agent_dir", rng.integers(4))) % 4

        # minigrid grid for rendering (walls share one instance: they are stateless).
        self.grid = Grid(width, height)
        template = geo.minigrid_cells
        if template is None:  # the layout's walls as minigrid's flat cell list, built once
            wall = Wall()
            template = [wall if w else None for w in layout.walls.reshape(-1).tolist()]
            geo.minigrid_cells = template
        self.grid.grid = list(template)
        for (x, y), c in zip(self._object_cells, self._object_cats, strict=True):
            self.grid.set(int(x), int(y), CategoryObject(int(c)))
        self.mission = _mission()

        # Static map channels for the episode (padded, flat).
        n_px = geo.padded_height * geo.padded_width
        stack = np.zeros((self.n_map_channels, n_px), dtype=np.float32)
        stack[MAP_FREE] = geo.inside_flat & ~geo.walls_flat
        stack[MAP_WALL] = geo.inside_flat & geo.walls_flat
        stack[MAP_EXPLORED] = geo.inside_flat
        for (x, y), c in zip(self._object_cells, self._object_cats, strict=True):
            stack[MAP_OBJECTS + c, geo.flat_index(int(x), int(y))] = 1.0
        self._map_flat = stack
        self._explored = np.zeros(n_px, dtype=bool)

        # Episode bookkeeping.
        self._episode_over = False
        self._found = np.zeros(m, dtype=bool)
        self._found_order: list[int] = []
        self._path_at_find: list[int] = []
        self._path_length = 0
        self._prev_action = NO_ACTION
        self._last_record: EpisodeRecord | None = None
        start = (ax, ay)
        self._start_distances = np.array([f[ay, ax] for f in self._goal_fields], dtype=np.float64)
        self._pairwise = np.array(
            [[f[int(y), int(x)] for x, y in goal_cells] for f in self._goal_fields],
            dtype=np.float64,
        )
        if not np.all(np.isfinite(self._start_distances)):
            raise ValueError(f"a goal is unreachable from the start cell {start}")
        self._reveal()
        self._target, self._ref_distance = self._current_target()

    @staticmethod
    def _check_free_cell(name: str, layout: Layout, x: int, y: int) -> None:
        if not (0 <= x < layout.width and 0 <= y < layout.height) or layout.walls[y, x]:
            raise ValueError(f"{name}: cell ({x}, {y}) is not a free cell of the layout")

    # ------------------------------------------------------------------ per-step helpers
    def _distance(self, i: int) -> float:
        x, y = self.agent_pos
        return float(self._goal_fields[i][y, x])

    def _current_target(self) -> tuple[int, float]:
        """(goal index, geodesic distance): S-MON the current goal, U-MON the nearest unfound
        one; (m, 0.0) when every goal is found."""
        unfound = np.flatnonzero(~self._found)
        if len(unfound) == 0:
            return self.num_goals, 0.0
        if self.task == "smon":
            i = int(unfound[0])
            return i, self._distance(i)
        dists = [self._distance(int(i)) for i in unfound]
        j = int(np.argmin(dists))
        return int(unfound[j]), float(dists[j])

    def _within_radius(self, i: int) -> bool:
        if self.radius_metric == "geodesic":
            return self._distance(i) <= self.success_radius
        gx, gy = self._goal_cells[i]
        x, y = self.agent_pos
        return math.hypot(gx - x, gy - y) <= self.success_radius

    def _visible_flat(self) -> np.ndarray:
        """Flat padded indices of the cells the agent sees now (view cone, wall occlusion).
        Static per (layout, pose), so memoised on the layout geometry."""
        geo = self._geo
        x, y = self.agent_pos
        h = self.agent_dir
        key = (self._cone_key, x, y, h)
        vis = geo.visibility.get(key)
        if vis is None:
            base = geo.flat_index(x, y)
            walls = geo.walls_flat
            blocked = walls[base + self._cone_between[h]].any(axis=1)
            blocked |= walls[base + self._cone_corners[h]].all(axis=2).any(axis=1)
            vis = np.concatenate(([base], base + self._cone_targets[h][~blocked]))
            vis.setflags(write=False)
            geo.visibility[key] = vis
        return vis

    def _reveal(self) -> None:
        self._explored[self._visible_flat()] = True

    def visible_cells(self) -> np.ndarray:
        """(n, 2) cells (x, y) inside the house that are visible from the current pose."""
        return self._flat_to_cells(self._visible_flat())

    def explored_mask(self) -> np.ndarray:
        """(H, W) bool: cells revealed so far by the accumulated fog of war."""
        geo = self._geo
        grid = self._explored.reshape(geo.padded_height, geo.padded_width)
        return grid[geo.pad : geo.pad + geo.height, geo.pad : geo.pad + geo.width].copy()

    def _flat_to_cells(self, flat: np.ndarray) -> np.ndarray:
        geo = self._geo
        ys, xs = np.divmod(np.asarray(flat), geo.padded_width)
        xs, ys = xs - geo.pad, ys - geo.pad
        keep = (xs >= 0) & (xs < geo.width) & (ys >= 0) & (ys < geo.height)
        return np.unique(np.stack([xs[keep], ys[keep]], axis=1), axis=0)

    # ------------------------------------------------------------------ observation / info
    def gen_obs(self) -> dict[str, Any]:
        x, y = self.agent_pos
        h = self.agent_dir
        c = self._geo.cell_index(x, y)
        rgbd = self.camera.render(
            self._wall_depth[c, h], self._wall_pixels[c, h], (x, y), h,
            self._object_cells, self._object_rgb,
        )
        goal = np.zeros(self.num_categories, dtype=np.float32)
        if self.task == "smon":
            if self._target < self.num_goals:
                goal[self._goal_cats[self._target]] = 1.0
        else:
            goal[self._goal_cats[~self._found]] = 1.0
        obs: dict[str, Any] = {
            "rgbd": rgbd,
            "goal": goal,
            "prev_action": np.int64(self._prev_action),
        }
        if self.agent != "nomap":
            idx = self._geo.flat_index(x, y) + self._crop_flat[h]
            crop = self._map_flat[:, idx]
            if self.agent == "oracleegomap":
                seen = self._explored[idx]
                crop *= seen
                crop[MAP_EXPLORED] = seen
            obs["map"] = crop.reshape(self.n_map_channels, self.crop_size, self.crop_size)
        return obs

    def _privileged(self) -> dict[str, Any]:
        i, dist = self._target, self._ref_distance
        x, y = self.agent_pos
        if i < self.num_goals:
            gx, gy = (int(v) for v in self._goal_cells[i])
            seen = int(self._explored[self._geo.flat_index(gx, gy)])
            rel = np.array([gx - x, gy - y])
            fwd = float(rel @ FORWARD[self.agent_dir])
            right = float(rel @ RIGHT[self.agent_dir])
            bearing = math.atan2(right, fwd) % (2 * math.pi)  # clockwise from the heading
            width = 2 * math.pi / N_DIRECTION_BINS
            direction = int((bearing + width / 2) // width) % N_DIRECTION_BINS
            dist_bin = min(int(math.hypot(fwd, right)), self.n_distance_bins - 1)
        else:
            seen, direction, dist_bin = 1, 0, 0
        return {
            "goal_positions": self._goal_cells.copy(),
            "goal_categories": self._goal_cats.copy(),
            "found": self._found.copy(),
            "current_goal": int(i),
            "current_category": int(self._goal_cats[i]) if i < self.num_goals else -1,
            "distance": float(dist),
            "seen": seen,
            "direction": direction,
            "distance_bin": dist_bin,
            "agent_pos": np.array(self.agent_pos, dtype=np.int64),
            "agent_dir": int(self.agent_dir),
        }

    def _info(self, done: bool) -> dict[str, Any]:
        info: dict[str, Any] = {"privileged": self._privileged()} if self.privileged_info else {}
        if done:
            self._last_record = self.episode_record()
            info["episode_metrics"] = episode_metrics(self._last_record)
        return info

    def episode_record(self) -> EpisodeRecord:
        """The metrics record of the episode so far (final once the episode has ended)."""
        return make_record(
            self.task, self._start_distances, self._pairwise, self._found_order,
            self._path_at_find, self._path_length, self.step_count,
        )

    def current_episode_metrics(self) -> dict[str, float]:
        """MultiON's metrics of the episode so far (what it scores if cut now)."""
        return episode_metrics(self.episode_record())

    # ------------------------------------------------------------------ dynamics
    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a <= 3:
            raise ValueError(f"action must be in {{0, 1, 2, 3}}, got {action!r}")
        if self._geo is None:
            raise RuntimeError("call reset() before step()")
        if self._episode_over:
            raise RuntimeError(
                "step() called after the episode ended (terminated or truncated); call reset()"
            )
        self.step_count += 1
        reward = self.slack_reward
        terminated = False
        if a == FORWARD_ACTION:
            dx, dy = FORWARD[self.agent_dir]
            nx, ny = self.agent_pos[0] + int(dx), self.agent_pos[1] + int(dy)
            if not self._geo.layout.walls[ny, nx]:
                self.agent_pos = (nx, ny)
                self._path_length += 1
        elif a == TURN_LEFT:
            self.agent_dir = (self.agent_dir - 1) % 4
        elif a == TURN_RIGHT:
            self.agent_dir = (self.agent_dir + 1) % 4

        target, dist = self._current_target()
        reward += self.distance_reward_scale * (self._ref_distance - dist)
        if a == FOUND:
            if self.task == "smon":
                candidates = [target] if target < self.num_goals else []
            else:
                candidates = [int(i) for i in np.flatnonzero(~self._found)]
            hits = [i for i in candidates if self._within_radius(i)]
            if hits:
                i = min(hits, key=lambda j: (self._distance(j), j))
                self._found[i] = True
                self._found_order.append(i)
                self._path_at_find.append(self._path_length)
                reward += self.found_reward
                terminated = bool(self._found.all())
                target, dist = self._current_target()  # re-target at once (MultiON)
            else:
                reward -= self.wrong_found_penalty
                terminated = True
        self._target, self._ref_distance = target, dist
        truncated = (not terminated) and self.step_count >= self.max_steps
        self._episode_over = terminated or truncated
        self._prev_action = a
        if a != FOUND:
            self._reveal()
        if self.render_mode == "human":
            self.render()
        return self.gen_obs(), float(reward), terminated, truncated, self._info(
            terminated or truncated
        )

    # ------------------------------------------------------------------ rendering
    def top_down(self, tile_size: int | None = None, fog: bool | None = None) -> np.ndarray:
        """Top-down RGB uint8 frame (minigrid renderer); unexplored cells are darkened when
        ``fog`` (default: for the oracleegomap agent)."""
        tile = self.tile_size if tile_size is None else int(tile_size)
        frame = self.get_frame(highlight=False, tile_size=tile, agent_pov=False)
        if fog is None:
            fog = self.agent == "oracleegomap"
        if fog and self._geo is not None:
            mask = np.kron(self.explored_mask(), np.ones((tile, tile), dtype=bool))
            fogged = (frame * 0.4 + np.array([20, 20, 60])).astype(np.uint8)  # dim blue-grey
            frame = np.where(mask[..., None], frame, fogged)
        return frame

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            return self.top_down()
        return super().render()
