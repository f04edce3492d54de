"""Helpers shared by the brax, gymnasium and gymnax adapters, free of all three dependencies."""

from __future__ import annotations

import importlib.abc
import importlib.util
import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.env import EnvParams, NavEnv, make, validate_params
from jaxnav.errors import JaxnavError

GYMNASIUM_ID = "jaxnav/Nav-v0"
GYMNASIUM_ENTRY_POINT = "jaxnav.gymnasium_env:GymnasiumNavEnv"
GYMNASIUM_VECTOR_ENTRY_POINT = "jaxnav.gymnasium_env:GymnasiumNavVectorEnv"


def observation_bounds(env: NavEnv, params: EnvParams, slack: float = 1e-3):
    """Finite (low, high) float32 arrays of every observation reachable from a start inside the map and theta
    limits: numpy arrays for concrete params, jax arrays for traced ones (inside jit or vmap over params).

    An episode ends on the first step that leaves the map or the theta range, and one step moves at most
    dt (|v|, |omega| <= 1), so pose, errors and D_T stay within one step of those limits. D_T = D_ti - D_ct
    is bounded for any start on the map (``reset(options={"pose": ...})`` and random starts measure D_ti
    from the episode's own start, Eq. 6): D_ti lies in [0, the map's farthest corner from the target].
    """
    values = (params.dt, params.map.origin, params.map.extent, params.target, params.theta_limit, params.lidar_range,
              params.path_distance)
    # Under jit even the map's extent (a product) is a tracer; concrete params are bounded in float64 on the host,
    # as the Gymnasium space has always been.
    traced = any(isinstance(v, jax.core.Tracer) for v in values)
    xp = jnp if traced else np
    dt, origin, extent, target, theta_limit, lidar_range, path_distance = (
        jnp.asarray(v, jnp.float32) if traced else np.asarray(v, np.float64) for v in values)
    n = env.num_beams
    xlo, ylo = origin[0] - dt, origin[1] - dt
    xhi, yhi = origin[0] + extent[0] + dt, origin[1] + extent[1] + dt
    theta_max = theta_limit + dt
    tx, ty, tt = target[0], target[1], target[2]

    def farthest(xs, ys):
        """The largest distance from the target to a corner of the box xs x ys."""
        return xp.max(xp.stack([xp.hypot(x - tx, y - ty) for x in xs for y in ys]))

    d_ti_max = farthest((origin[0], origin[0] + extent[0]), (origin[1], origin[1] + extent[1]))
    d_max = farthest((xlo, xhi), (ylo, yhi))
    e_theta = xp.abs(tt) + theta_max + np.pi  # bounds every case of Table 1 and the wrapped error
    zero, one = xp.zeros((), dt.dtype), xp.ones((), dt.dtype)
    low = [xlo, ylo, -theta_max] + [zero] * n + [tx, ty, tt, xlo - tx, ylo - ty, -e_theta, -d_max]
    high = [xhi, yhi, theta_max] + [lidar_range] * n + [tx, ty, tt, xhi - tx, yhi - ty, e_theta, d_ti_max]
    if env.target_frame:  # [D_ct, cos b, sin b, dtheta, cos dtheta, sin dtheta] (jaxnav.env.target_frame_features)
        low += [zero, -one, -one, tt - theta_max, -one, -one]
        high += [d_max, one, one, tt + theta_max, one, one]
    if env.path_hint:  # [P, cos h, sin h] (jaxnav.env.path_hint_features); P is at most the field's largest value
        low += [zero, -one, -one]
        high += [xp.max(path_distance), one, one]
    low, high = xp.stack(low), xp.stack(high)
    pad = slack * xp.maximum(1.0, xp.maximum(xp.abs(low), xp.abs(high)))
    lidar = (np.arange(low.shape[0]) >= 3) & (np.arange(low.shape[0]) < 3 + n)
    pad = xp.where(lidar, 0.0, pad)  # lidar is exactly within [0, range]
    return (low - pad).astype(xp.float32), (high + pad).astype(xp.float32)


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

    _register(gymnasium, env_id)
    return True


def _register(gymnasium, env_id: str = GYMNASIUM_ID) -> None:
    """Register ``env_id`` (single and vector entry points) with the imported ``gymnasium`` module, once."""
    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point=GYMNASIUM_ENTRY_POINT,
                           vector_entry_point=GYMNASIUM_VECTOR_ENTRY_POINT)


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
            _register(module)

        spec.loader.exec_module = exec_then_register
        return spec


def register_gymnasium_on_import() -> None:
    """Make ``jaxnav/Nav-v0`` known to gymnasium: now if gymnasium is loaded, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register_gymnasium()
    elif not any(isinstance(f, _RegisterAfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterImport())
