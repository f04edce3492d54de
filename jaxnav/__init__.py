"""jaxnav: the SAC mobile-robot navigation experiment of Jurnal Teknologi 86(2) 2024, in pure JAX.

The world (``maps``, ``lidar``, ``robot``, ``rewards``, ``env``, ``rollout``, ``controller``; ``render``
and the brax/gymnasium/gymnax adapters in ``wrappers``/``gymnasium_env``/``gymnax``), the learner
(``jaxnav.sac``), the policy files (``jaxnav.policy``: the world and the learner's actor) and the experiment
(``jaxnav.experiment``, imported on its own) are separate packages; data flows one way through them.
"""

import importlib

from jaxnav import lidar, maps, rewards, robot
from jaxnav.env import DONE_REASONS, EnvParams, EnvState, NavEnv, make, validate_params
from jaxnav.errors import JaxnavError
from jaxnav.maps import MapError, OccupancyMap
from jaxnav.rewards import REWARD_COMPONENTS, REWARDS

__version__ = "0.2.0"

# gymnasium.make("jaxnav/Nav-v0") works after `import jaxnav` when gymnasium is installed; gymnasium
# itself is not imported until the user imports it.
from jaxnav._adapters import register_gymnasium_on_import as _register_gymnasium_on_import  # noqa: E402

_register_gymnasium_on_import()

# Modules with heavier optional imports (matplotlib, brax, gymnasium, gymnax, flax) load on first attribute access.
_LAZY_MODULES = ("render", "wrappers", "gymnasium_env", "gymnax", "sac", "policy", "rollout", "controller",
                 "planner", "time_to_go")


def __getattr__(name: str):
    """``jaxnav.load_policy`` and the lazy modules, loaded on first use."""
    if name == "load_policy":  # a trained policy file (jaxnav.policy: flax and the actor network)
        from jaxnav.policy import load_policy

        return load_policy
    if name in _LAZY_MODULES:
        return importlib.import_module(f"jaxnav.{name}")
    raise AttributeError(f"module 'jaxnav' has no attribute {name!r}")


__all__ = ["JaxnavError", "make", "NavEnv", "EnvParams", "EnvState", "OccupancyMap", "MapError", "REWARDS",
           "REWARD_COMPONENTS", "DONE_REASONS", "validate_params", "maps", "lidar", "robot", "rewards",
           "render", "wrappers", "gymnasium_env", "gymnax", "sac", "policy", "rollout", "controller", "planner",
           "time_to_go", "load_policy"]
