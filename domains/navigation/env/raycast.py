"""A small vectorised column raycaster giving an egocentric first-person RGB-D image of a grid.

Geometry: walls are 1 cell high, the camera sits at half wall height in the centre of the agent's
cell, pixels are square (vertical focal length = horizontal one). Because the camera is at half
height, the depth of a floor / ceiling pixel depends only on its row, and a pixel shows a wall
exactly when the wall is nearer than that row's floor depth; so depth = min(wall depth of the
column, floor depth of the row). Wall depths per (cell, heading, column) are static per layout
and computed once with a batched DDA; objects (upright cylinders) are composited per step.
"""

from __future__ import annotations

import math

import numpy as np

from tbro_domains.navigation.env.geometry import FORWARD, RIGHT, LayoutGeometry

WALL_RGB = np.array([[0.62, 0.60, 0.56], [0.47, 0.45, 0.42]], dtype=np.float32)  # by hit side
FLOOR_RGB = np.array([0.30, 0.26, 0.22], dtype=np.float32)
CEILING_RGB = np.array([0.80, 0.82, 0.86], dtype=np.float32)


class Camera:
    """Pinhole camera parameters and per-row / per-column constants."""

    def __init__(
        self,
        width: int = 32,
        height: int = 24,
        hfov_deg: float = 79.0,
        max_depth: float = 10.0,
        object_radius: float = 0.3,
        object_height: float = 0.8,
    ) -> None:
        self.width = int(width)
        self.height = int(height)
        self.hfov_deg = float(hfov_deg)
        self.max_depth = float(max_depth)
        self.object_radius = float(object_radius)
        self.object_height = float(object_height)
        self.focal = (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)
        # Column ray directions in the agent frame: forward 1, right u / focal.
        u = np.arange(self.width, dtype=np.float64) + 0.5 - self.width / 2.0
        self.column_slope = u / self.focal
        self.column_centres = np.arange(self.width, dtype=np.float32) + 0.5
        v = np.arange(self.height, dtype=np.float64) + 0.5 - self.height / 2.0
        self.row_v = v.astype(np.float32)
        with np.errstate(divide="ignore"):
            row_depth = self.focal * 0.5 / np.abs(v)
        self.row_depth = np.minimum(row_depth, 1e6).astype(np.float32)  # floor/ceiling depth
        self.lower_half = (v > 0)[:, None]  # floor rows (below the horizon)

    @property
    def key(self) -> tuple:
        return (self.width, self.height, self.hfov_deg)

    def wall_table(self, geo: LayoutGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Per free cell (indexed as ``geo.free_cells``) and heading: (N, 4, ncols) perpendicular
        wall depth and (N, 4, 4, 1, ncols) wall pixel values (shaded RGB, normalised depth) of
        each column; cached on the geometry object."""
        cached = geo._rays.get(self.key)
        if cached is not None:
            return cached
        walls = geo.layout.walls
        gh, gw = walls.shape
        cells = geo.free_cells  # (N, 2) x, y
        n = len(cells)
        # Ray set: N cells x 4 headings x ncols columns.
        px = np.repeat(cells[:, 0].astype(np.float64) + 0.5, 4 * self.width)
        py = np.repeat(cells[:, 1].astype(np.float64) + 0.5, 4 * self.width)
        heading = np.tile(np.repeat(np.arange(4), self.width), n)
        slope = np.tile(self.column_slope, 4 * n)
        rdx = FORWARD[heading, 0] + RIGHT[heading, 0] * slope
        rdy = FORWARD[heading, 1] + RIGHT[heading, 1] * slope
        mx = np.floor(px).astype(np.int64)
        my = np.floor(py).astype(np.int64)
        with np.errstate(divide="ignore"):
            ddx = np.where(rdx == 0, np.inf, np.abs(1.0 / np.where(rdx == 0, 1.0, rdx)))
            ddy = np.where(rdy == 0, np.inf, np.abs(1.0 / np.where(rdy == 0, 1.0, rdy)))
        stepx = np.where(rdx < 0, -1, 1)
        stepy = np.where(rdy < 0, -1, 1)
        sdx = np.where(rdx < 0, (px - mx) * ddx, (mx + 1.0 - px) * ddx)
        sdy = np.where(rdy < 0, (py - my) * ddy, (my + 1.0 - py) * ddy)
        depth = np.zeros(len(px))
        side = np.zeros(len(px), dtype=np.uint8)
        active = np.ones(len(px), dtype=bool)
        for _ in range(2 * (gh + gw)):
            if not active.any():
                break
            go_x = active & (sdx < sdy)
            go_y = active & ~go_x
            mx[go_x] += stepx[go_x]
            my[go_y] += stepy[go_y]
            np.clip(mx, 0, gw - 1, out=mx)
            np.clip(my, 0, gh - 1, out=my)
            hit = active & walls[my, mx]
            depth[hit & go_x] = sdx[hit & go_x]
            depth[hit & go_y] = sdy[hit & go_y]
            side[hit & go_y] = 1
            sdx[go_x & ~hit] += ddx[go_x & ~hit]
            sdy[go_y & ~hit] += ddy[go_y & ~hit]
            active &= ~hit
        table_depth = depth.reshape(n, 4, self.width).astype(np.float32)
        rgb = WALL_RGB[side.reshape(n, 4, self.width)] * self._shade(table_depth)[..., None]
        pixels = np.empty((n, 4, 4, 1, self.width), dtype=np.float32)
        pixels[:, :, :3, 0, :] = np.moveaxis(rgb, -1, -2)
        pixels[:, :, 3, 0, :] = self._norm(table_depth)
        table_depth.setflags(write=False)
        pixels.setflags(write=False)
        geo._rays[self.key] = (table_depth, pixels)
        return table_depth, pixels

    def _background(self) -> np.ndarray:
        """(4, H, W) floor / ceiling image with no walls (shaded RGB + normalised depth)."""
        bg = getattr(self, "_bg", None)
        if bg is None:
            depth = np.broadcast_to(self.row_depth[:, None], (self.height, self.width))
            rgb = np.where(self.lower_half, FLOOR_RGB[:, None, None], CEILING_RGB[:, None, None])
            bg = np.concatenate([rgb * self._shade(depth)[None], self._norm(depth)[None]])
            bg = np.ascontiguousarray(bg, dtype=np.float32)
            self._bg = bg
        return bg

    def _shade(self, depth: np.ndarray) -> np.ndarray:
        return 1.0 - 0.6 * np.minimum(depth / self.max_depth, 1.0)

    def _norm(self, depth: np.ndarray) -> np.ndarray:
        return np.minimum(depth / self.max_depth, 1.0)

    def render(
        self,
        wall_depth: np.ndarray,
        wall_pixels: np.ndarray,
        agent_xy: tuple[int, int],
        heading: int,
        object_xy: np.ndarray,
        object_rgb: np.ndarray,
    ) -> np.ndarray:
        """Compose a (4, H, W) float32 RGB-D image in [0, 1] from one row of the wall table
        (``wall_depth`` (ncols,), ``wall_pixels`` (4, 1, ncols)) plus the objects
        (``object_xy`` (n, 2) cells, ``object_rgb`` (n, 3) in [0, 1]).

        Pixel values: RGB = colour * (1 - 0.6 * depth / max_depth), depth channel =
        min(depth / max_depth, 1), depth in cells along the heading (perpendicular distance)."""
        is_wall = self.row_depth[:, None] > wall_depth[None, :]
        out = np.where(is_wall, wall_pixels, self._background())
        if len(object_xy):
            self._draw_objects(out, wall_depth, agent_xy, heading, object_xy, object_rgb)
        return out

    def _draw_objects(
        self,
        out: np.ndarray,
        wall_depth: np.ndarray,
        agent_xy: tuple[int, int],
        heading: int,
        object_xy: np.ndarray,
        object_rgb: np.ndarray,
    ) -> None:
        """Paint upright cylinders (billboards) into ``out`` with a per-pixel depth test."""
        # Few objects: plain Python scalars beat numpy's per-call overhead here.
        ax, ay = agent_xy
        fx, fy = (int(v) for v in FORWARD[heading])
        rx, ry = (int(v) for v in RIGHT[heading])
        half_fov = (self.width / 2.0) / self.focal
        visible = []
        for i, (ox, oy) in enumerate(object_xy.tolist()):
            dx, dy = ox - ax, oy - ay
            f = dx * fx + dy * fy
            s = dx * rx + dy * ry
            if f <= 0 or abs(s) - self.object_radius >= f * half_fov:
                continue
            centre = self.width / 2.0 + self.focal * s / f
            half_w = self.focal * self.object_radius / f
            lo = max(0, math.floor(centre - half_w))
            hi = min(self.width, math.ceil(centre + half_w))
            if lo < hi:
                visible.append((float(f), i, centre, half_w, lo, hi))
        # Far to near, so nearer objects overwrite; walls occlude via the column depth.
        for fi, i, centre, half_w, lo, hi in sorted(visible, reverse=True):
            cols = (np.abs(self.column_centres[lo:hi] - centre) < half_w) & (
                wall_depth[lo:hi] > fi
            )
            if not cols.any():
                continue
            top = self.focal * (0.5 - self.object_height) / fi  # screen v of the object's top
            bottom = self.focal * 0.5 / fi  # screen v of its base on the floor
            r0 = int(np.searchsorted(self.row_v, top, side="right"))
            r1 = int(np.searchsorted(self.row_v, bottom, side="left"))
            if r0 >= r1:
                continue
            shade = 1.0 - 0.6 * min(fi / self.max_depth, 1.0)
            value = np.empty((4, 1, 1), dtype=np.float32)
            value[:3, 0, 0] = object_rgb[i] * shade
            value[3, 0, 0] = min(fi / self.max_depth, 1.0)
            region = out[:, r0:r1, lo:hi]
            region[:, :, cols] = value
