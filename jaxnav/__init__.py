"""jaxnav: the SAC mobile-robot navigation experiment of Jurnal Teknologi 86(2) 2024, in pure JAX."""

from jaxnav import lidar, maps, rewards, robot
from jaxnav.env import DONE_REASONS, EnvParams, EnvState, NavEnv, make, validate_params
from jaxnav.maps import MapError, OccupancyMap
from jaxnav.rewards import REWARD_COMPONENTS, REWARDS

__version__ = "0.1.0"


def render(*args, **kwargs):
    """Draw the map, robot, lidar beams and trajectory to a PNG (see ``jaxnav.render.render``)."""
    from jaxnav.render import render as _render

    return _render(*args, **kwargs)


__all__ = ["make", "NavEnv", "EnvParams", "EnvState", "OccupancyMap", "MapError", "REWARDS",
           "REWARD_COMPONENTS", "DONE_REASONS", "validate_params", "maps", "lidar", "robot", "rewards",
           "render"]
