"""Helpers shared by the brax and gymnasium adapters, free of both dependencies."""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

from jaxnav.env import EnvParams, NavEnv, make, validate_params
from jaxnav.errors import JaxnavError

GYMNASIUM_ID = "jaxnav/Nav-v0"


def build(env: NavEnv | None, params: EnvParams | None, make_kwargs: dict) -> tuple[NavEnv, EnvParams]:
    """Resolve an (env, params) pair from explicit objects or ``jaxnav.make`` keyword arguments, checked as
    ``jaxnav.make`` checks its own (JaxnavError naming what is wrong)."""
    if env is None:
        if params is not None:
            raise JaxnavError("params given without env; pass both, or neither and jaxnav.make options")
        return make(**make_kwargs)
    if not isinstance(env, NavEnv):
        raise JaxnavError(f"env must be a jaxnav NavEnv, got {type(env).__name__}")
    if make_kwargs:
        raise JaxnavError(f"jaxnav.make options {sorted(make_kwargs)} given together with an env; pass the env "
                          "and its params, or only jaxnav.make options")
    if params is None:
        return env, env.default_params()
    if not isinstance(params, EnvParams):
        raise JaxnavError(f"params must be jaxnav EnvParams, got {type(params).__name__}")
    validate_params(params)
    return env, params


def register_gymnasium(env_id: str = GYMNASIUM_ID) -> bool:
    """Register ``env_id`` with gymnasium if it is installed; returns whether the id is registered."""
    if not isinstance(env_id, str) or not env_id:
        raise JaxnavError(f"env_id must be a gymnasium id such as {GYMNASIUM_ID!r}, got {env_id!r}")
    if importlib.util.find_spec("gymnasium") is None:
        return False
    import gymnasium

    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point="jaxnav.gymnasium_env:GymnasiumNavEnv")
    return True


class _RegisterAfterImport(importlib.abc.MetaPathFinder):
    """Registers the gymnasium id right after gymnasium itself is imported, so ``import jaxnav`` stays
    free of gymnasium and ``gymnasium.make("jaxnav/Nav-v0")`` still works whenever gymnasium is used."""

    def find_spec(self, fullname, path=None, target=None):
        """Wrap gymnasium's loader; every other import passes through untouched."""
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # find the real spec, and never intercept again
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            """Run gymnasium's own import, then register our id."""
            exec_module(module)
            if GYMNASIUM_ID not in module.registry:
                module.register(id=GYMNASIUM_ID, entry_point="jaxnav.gymnasium_env:GymnasiumNavEnv")

        spec.loader.exec_module = exec_then_register
        return spec


def register_gymnasium_on_import() -> None:
    """Make ``jaxnav/Nav-v0`` known to gymnasium: now if gymnasium is loaded, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register_gymnasium()
    elif not any(isinstance(f, _RegisterAfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterImport())
