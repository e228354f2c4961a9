"""MultiON grid environment (registered with gymnasium as ``tbro/MultiON-v0``)."""

from tbro_domains.navigation.env.geometry import bfs_distance_field
from tbro_domains.navigation.env.multion import (
    AGENTS,
    MAP_EXPLORED,
    MAP_FREE,
    MAP_OBJECTS,
    MAP_WALL,
    N_DIRECTION_BINS,
    NO_ACTION,
    RADIUS_METRICS,
    TASKS,
    MultiONEnv,
)
from tbro_domains.navigation.env.objects import CATEGORY_NAMES, CATEGORY_RGB
from tbro_domains.navigation.env.visualize import save_episode_strip

ENV_ID = "tbro/MultiON-v0"

__all__ = [
    "AGENTS",
    "CATEGORY_NAMES",
    "CATEGORY_RGB",
    "ENV_ID",
    "MAP_EXPLORED",
    "MAP_FREE",
    "MAP_OBJECTS",
    "MAP_WALL",
    "N_DIRECTION_BINS",
    "NO_ACTION",
    "RADIUS_METRICS",
    "TASKS",
    "MultiONEnv",
    "bfs_distance_field",
    "save_episode_strip",
]
