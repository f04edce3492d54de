"""Helpers shared by the brax and gymnasium adapters, free of both dependencies."""

from __future__ import annotations

import importlib.util

from jaxnav.env import EnvParams, NavEnv, make

GYMNASIUM_ID = "jaxnav/Nav-v0"


def build(env: NavEnv | None, params: EnvParams | None, make_kwargs: dict) -> tuple[NavEnv, EnvParams]:
    """Resolve an (env, params) pair from explicit objects or ``jaxnav.make`` keyword arguments."""
    if env is None:
        if params is not None:
            raise TypeError("params given without env; pass both, or neither and jaxnav.make options")
        return make(**make_kwargs)
    if make_kwargs:
        raise TypeError(f"jaxnav.make options {sorted(make_kwargs)} given together with an env")
    return env, env.default_params() if params is None else params


def register_gymnasium(env_id: str = GYMNASIUM_ID) -> bool:
    """Register ``env_id`` with gymnasium if it is installed; returns whether the id is registered."""
    if importlib.util.find_spec("gymnasium") is None:
        return False
    import gymnasium

    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point="jaxnav.gymnasium_env:GymnasiumNavEnv")
    return True
