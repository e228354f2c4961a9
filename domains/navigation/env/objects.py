"""Object categories: MultiON's eight coloured cylinders (plus four spare colours) as walk-through
minigrid objects."""

from __future__ import annotations

import numpy as np
from minigrid.core.constants import OBJECT_TO_IDX
from minigrid.core.world_object import WorldObj
from minigrid.utils.rendering import fill_coords, point_in_circle

# MultiON's category order: red 0, green 1, blue 2, yellow 3, white 4, pink 5, black 6, cyan 7;
# four extra colours allow k up to 12.
CATEGORY_NAMES: tuple[str, ...] = (
    "red", "green", "blue", "yellow", "white", "pink", "black", "cyan",
    "orange", "purple", "brown", "lime",
)
CATEGORY_RGB = np.array(
    [
        (0.90, 0.10, 0.10), (0.10, 0.75, 0.15), (0.15, 0.30, 0.95), (0.95, 0.90, 0.10),
        (1.00, 1.00, 1.00), (1.00, 0.45, 0.75), (0.04, 0.04, 0.04), (0.10, 0.90, 0.90),
        (1.00, 0.55, 0.00), (0.55, 0.15, 0.75), (0.50, 0.30, 0.10), (0.65, 1.00, 0.20),
    ],
    dtype=np.float32,
)
MAX_CATEGORIES = len(CATEGORY_NAMES)


class CategoryObject(WorldObj):
    """A walk-through "cylinder" of one category (habitat's navmesh ignores MultiON's objects).

    minigrid only knows six colour names, so the colour name is a dummy and ``encode``/``render``
    use the category instead (the tile cache keys on ``encode``).
    """

    def __init__(self, category: int) -> None:
        super().__init__("ball", "red")
        self.category = int(category)

    def can_overlap(self) -> bool:
        return True

    def can_pickup(self) -> bool:
        return False

    def encode(self) -> tuple[int, int, int]:
        return (OBJECT_TO_IDX["ball"], 16 + self.category, 0)

    def render(self, img: np.ndarray) -> None:
        rgb = tuple(int(c) for c in (CATEGORY_RGB[self.category] * 255).round())
        fill_coords(img, point_in_circle(0.5, 0.5, 0.36), rgb)
