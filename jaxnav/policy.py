"""Trained policies as files: the actor's weights with the environment they were trained in.

A policy file (``.npz``) holds the actor parameters, the ``EnvParams`` (map included) and ``NavEnv``
options of its run, the reward variant and a JSON header (the training command, the source run and
anything the exporter adds). ``load_policy(path)`` needs nothing else: no run directory, no config.
This module is the file format; it needs the world and the actor network (``jaxnav.sac.networks``)
only. The experiment writes these files for its runs (``jaxnav.experiment.export``).

    policy = jaxnav.load_policy("RFAC-seed3")   # a committed policy by name (``committed()``), or a path
    obs, state = policy.env.reset(key, policy.params)
    action = policy.act(obs)        # deterministic tanh(mean); jit and vmap as you like
"""

from __future__ import annotations

import importlib.resources
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from jaxnav import maps
from jaxnav._files import atomic_write
from jaxnav._memo import memoised
from jaxnav.env import DONE_REASONS, SCALAR_RANGES, EnvParams, NavEnv, as_pose, check_scalars, validate_params
from jaxnav.errors import JaxnavError, did_you_mean, integer, numbers, one_line
from jaxnav.maps import OccupancyMap
from jaxnav.rewards import REWARD_COMPONENTS
from jaxnav.rollout import episode_program
from jaxnav.sac.networks import Actor, deterministic_action

FORMAT = "jaxnav-policy/1"


class PolicyError(JaxnavError, ValueError):
    """A policy file that is missing, corrupt or of an unknown format."""


@dataclass(frozen=True)
class Policy:
    """A trained actor with its environment: ``.env``, ``.params`` and a deterministic ``.act(obs)``.

    ``load_policy`` makes one from a file; ``episode()`` drives eval.py's deterministic episode.
    """

    env: NavEnv
    """The env the policy trained in (its beams and observation options)."""
    params: EnvParams
    """The task it trained on: map, start, target, reward weights, constants (time_to_go left out)."""
    actor_params: dict
    """The actor network's weights (flax), as ``actor.apply`` takes them."""
    hidden: tuple[int, ...]
    """The actor's hidden layer widths (Figure 3)."""
    meta: dict = field(default_factory=dict)
    """What the exporter recorded: reward, seed, episodes trained, the training command, the source run."""

    @property
    def actor(self) -> Actor:
        """The flax actor module (Figure 3)."""
        return Actor(action_size=self.env.action_size, hidden=self.hidden)

    def act(self, obs: jax.Array) -> jax.Array:
        """Deterministic action tanh(mean) for one observation or a batch (SPEC 6); jit and vmap as you like.

        Args:
            obs: (..., observation_size) observations of ``self.env`` (any leading axes).

        Returns:
            (..., 2) actions (v, omega) in [-1, 1].

        Raises:
            JaxnavError: ``obs`` does not end in ``self.env.observation_size`` numbers (checked on the static
                shape, so under jit and vmap too).
        """
        obs = numbers("obs", obs, "an observation: an array of numbers")
        if obs.ndim < 1 or obs.shape[-1] != self.env.observation_size:
            raise JaxnavError(f"obs must end in the policy env's {self.env.observation_size} observation values, got "
                              f"shape {obs.shape} (an observation of another env? policy.env.reset gives this one's)")
        mean, _ = self.actor.apply(self.actor_params, obs)
        return deterministic_action(mean)

    def episode(self, start: ArrayLike | None = None) -> dict:
        """One deterministic episode, as eval.py runs it.

        Args:
            start: (3,) x, y, theta; default: the pose it trained from (``params.start``).

        Returns:
            ``poses`` (steps + 1, 3), ``ranges`` (steps + 1, beams), ``actions`` and ``rewards`` (steps, ...),
            ``steps``, ``ended`` (one of ``jaxnav.DONE_REASONS``) and ``return``.

        Raises:
            JaxnavError: ``start`` is not three finite numbers.
        """
        start = self.params.start if start is None else as_pose(start, "start")
        out = jax.device_get(self._episode(self.actor_params, self.params, jnp.asarray(start)))
        steps = int(out["steps"])
        return {"poses": np.asarray(out["poses"][: steps + 1]), "ranges": np.asarray(out["ranges"][: steps + 1]),
                "actions": np.asarray(out["actions"][:steps]), "rewards": np.asarray(out["rewards"][:steps]),
                "steps": steps, "ended": DONE_REASONS[int(out["done_reason"])],
                "return": float(np.sum(out["rewards"][:steps]))}

    @property
    def _episode(self):
        """The jitted episode function, shared by every policy of the same env, network and episode length
        (one trace for all of them)."""
        return episode_program(self.env, actor_policy(self.actor), int(self.params.max_steps))


@memoised
def actor_policy(actor):
    """``act(actor_params, obs)``: the deterministic action tanh(mean) of a trained actor (SPEC 6)."""
    def act(actor_params, obs):
        """tanh of the actor's mean."""
        mean, _ = actor.apply(actor_params, obs)
        return deterministic_action(mean)

    return act


def _flatten(tree, prefix: str) -> dict[str, np.ndarray]:
    flat = flax.traverse_util.flatten_dict(flax.serialization.to_state_dict(tree), sep="/")
    return {f"{prefix}/{k}": np.asarray(v) for k, v in flat.items()}


def save_policy(path, env: NavEnv, params: EnvParams, actor_params, hidden, meta: dict | None = None) -> Path:
    """Write a policy file atomically; ``params`` and ``actor_params`` are one run's (no runs axis)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"format": FORMAT, "env": {"num_beams": env.num_beams, "theta_error": env.theta_error,
                                        "integrator": env.integrator, "random_starts": env.random_starts,
                                        "target_frame": env.target_frame, "path_hint": env.path_hint},
              "hidden": [int(h) for h in hidden], "meta": meta or {}}
    # The time-to-go values are a training-time signal (SPEC section 9): the file keeps what the policy sees.
    state = flax.serialization.to_state_dict(jax.device_get(params))
    state.pop("time_to_go", None)
    arrays = {**_flatten(state, "env_params"), **_flatten(jax.device_get(actor_params), "actor")}
    payload = np.frombuffer(json.dumps(header).encode(), np.uint8)
    atomic_write(path, lambda f: np.savez_compressed(f, __header__=payload, **arrays), binary=True)
    return path


# The committed policies ship inside the package; ``load_policy`` finds them by name.
COMMITTED_DIR = "data/policies"
# Short names for the committed policies that are the headline of their study.
ALIASES = {"remedy": "remedy-seed0"}


def _committed_dir() -> Path:
    return Path(str(importlib.resources.files("jaxnav"))) / COMMITTED_DIR


def committed() -> list[str]:
    """Names of the policies that ship with jaxnav (``load_policy(name)`` loads each), aliases first."""
    return [*ALIASES, *sorted(p.stem for p in _committed_dir().glob("*.npz"))]


def resolve_policy(name_or_path) -> Path:
    """The file a ``load_policy`` argument names: an existing path, else a committed policy's name."""
    if not isinstance(name_or_path, (str, os.PathLike)) or not isinstance(os.fspath(name_or_path), str):
        raise PolicyError(f"a policy is a file path or a committed policy's name ({', '.join(committed())}), got "
                          f"{name_or_path!r} ({type(name_or_path).__name__})")
    path = Path(name_or_path)
    if path.is_file():
        return path
    text = str(name_or_path)
    if path.suffix == "" and "/" not in text and "\\" not in text:
        committed_file = _committed_dir() / f"{ALIASES.get(text, text)}.npz"
        if committed_file.is_file():
            return committed_file
    if path.is_dir():
        raise PolicyError(f"{path}: a directory, not a policy file (a policy file is one .npz, as "
                          "`jaxnav-eval RUN_DIR --export-policies DIR` writes them into DIR)")
    if path.suffix == "" and "/" not in text and "\\" not in text:
        raise PolicyError(f"{text!r} is neither a policy file nor a committed policy{did_you_mean(text, committed())} "
                          f"(committed: {', '.join(committed())})")
    raise PolicyError(f"{path}: no such policy file")


def _format_refusal(path, found) -> str:
    """Why a file whose header names ``found`` is not read: a newer jaxnav-policy/N, or not a policy file."""
    name, _, version = FORMAT.partition("/")
    number = found[len(name) + 1:] if isinstance(found, str) and found.startswith(name + "/") else ""
    if number.isdigit() and int(number) > int(version):
        return (f"{path}: policy file format {found} is newer than this jaxnav's {FORMAT} (written by a newer "
                f"jaxnav? upgrade jaxnav to load it)")
    return f"{path}: not a jaxnav policy file (format {found!r})"


# What every jaxnav-policy/1 file holds of the env: the map and the EnvParams fields there were when the format
# began. A field added to EnvParams since is optional in a file (it loads at its default, the value the file's
# policy trained under); time_to_go is never in one (save_policy leaves it out).
FORMAT_FIELDS = ("map/grid", "map/boxes", "map/resolution", "map/origin", "start", "target", "reward_weights",
                 "dt", "max_steps", "lidar_range", "collision_distance", "goal_tolerance_xy",
                 "goal_tolerance_theta", "theta_limit", "angle_radius", "wheel_radius", "track_width",
                 "max_wheel_speed")
HEADER_KEYS = {"format": str, "env": dict, "hidden": list, "meta": dict}


def _read(path: Path) -> tuple[dict, dict, dict]:
    """The header, the env params' arrays and the actor's arrays of a policy file, each named as written."""
    not_policy = f"{path}: not a jaxnav policy file"
    if not zipfile.is_zipfile(path):  # numpy would offer to unpickle it: a policy file never holds pickles
        raise PolicyError(f"{not_policy} (not an .npz archive)")
    try:
        with np.load(path, allow_pickle=False) as arrays:
            if "__header__" not in arrays.files:
                raise PolicyError(f"{not_policy} (an .npz without a jaxnav header)")
            header = json.loads(bytes(arrays["__header__"]).decode())
            if not isinstance(header, dict) or header.get("format") != FORMAT:
                raise PolicyError(_format_refusal(path, header.get("format") if isinstance(header, dict) else None))
            env_arrays = {k[len("env_params/"):]: np.asarray(arrays[k]) for k in arrays.files
                          if k.startswith("env_params/")}
            actor_arrays = {k[len("actor/"):]: np.asarray(arrays[k]) for k in arrays.files if k.startswith("actor/")}
    except PolicyError:
        raise
    except ValueError as err:
        if "pickle" in str(err):  # object arrays in the archive: jaxnav never writes them
            raise PolicyError(f"{not_policy} (it holds Python objects, which policy files never do)") from None
        raise PolicyError(f"{path}: corrupt policy file ({type(err).__name__}: {one_line(err)})") from None
    except Exception as err:  # noqa: BLE001 - any other failure here means the file is unusable
        raise PolicyError(f"{path}: corrupt policy file ({type(err).__name__}: {one_line(err)})") from None
    bad = [f"{k} ({kind.__name__})" for k, kind in HEADER_KEYS.items() if not isinstance(header.get(k), kind)]
    if bad:
        raise PolicyError(f"{path}: its header lacks {', '.join(bad)} or holds another type (an edited or cut "
                          "file); export the policy again")
    missing = [f"env_params/{k}" for k in FORMAT_FIELDS if k not in env_arrays]
    if missing:
        raise PolicyError(f"{path}: its arrays lack {', '.join(missing)} (an edited or cut file); export the policy "
                          "again")
    return header, env_arrays, actor_arrays


def _params(path: Path, env: NavEnv, env_arrays: dict) -> EnvParams:
    """The EnvParams a file's arrays hold, checked as ``jaxnav.make`` checks its own (PolicyError otherwise)."""
    m = {k[len("map/"):]: v for k, v in env_arrays.items() if k.startswith("map/")}
    occupancy_map = OccupancyMap(grid=m["grid"], boxes=m["boxes"], resolution=m["resolution"], origin=m["origin"])
    try:
        maps.check_map(occupancy_map)
    except JaxnavError as err:
        raise PolicyError(f"{path}: its map is not a map ({one_line(err)})") from None
    template = EnvParams(map=occupancy_map)
    defaults = flax.serialization.to_state_dict(template)
    unknown = sorted({k.split("/")[0] for k in env_arrays} - set(defaults))
    if unknown:
        raise PolicyError(f"{path}: its environment holds field(s) this jaxnav lacks ({', '.join(unknown)}): "
                          "written by a newer jaxnav? upgrade jaxnav to load it")
    # Scalars come back as the Python numbers EnvParams holds by default; arrays (the map, poses,
    # weights) as the device arrays they were.
    values = {k: (v.item() if np.ndim(v) == 0 else v) for k, v in env_arrays.items() if "/" not in k}
    try:
        check_scalars({k: v for k, v in values.items() if k in SCALAR_RANGES or k == "max_steps"})
    except ValueError as err:
        raise PolicyError(f"{path}: its environment is out of range ({err})") from None
    # Reward terms are only ever appended (jaxnav.rewards), so a file from before a term existed gives
    # it weight 0, which leaves its reward bit-identical.
    weights = np.asarray(values["reward_weights"])
    if weights.ndim != 1 or weights.dtype.kind != "f" or len(weights) > len(REWARD_COMPONENTS):
        raise PolicyError(f"{path}: its reward_weights must be at most {len(REWARD_COMPONENTS)} floats, got "
                          f"{weights.dtype} of shape {weights.shape}")
    values["reward_weights"] = np.pad(weights.astype(np.float32), (0, len(REWARD_COMPONENTS) - len(weights)))
    for name in ("start", "target", "path_distance"):
        if name in values and np.asarray(values[name]).dtype.kind != "f":
            raise PolicyError(f"{path}: its {name} must be floats, got {np.asarray(values[name]).dtype}")
    # A field added to EnvParams after the file was written takes its default, the value the file's
    # policy was trained under.
    state = {**defaults, **values, "map": defaults["map"]}
    params = flax.serialization.from_state_dict(template, state)
    params = jax.tree_util.tree_map(lambda x: x if isinstance(x, (int, float)) else jnp.asarray(x), params)
    try:
        validate_params(params)  # poses on the map, the path field's shape, NaNs (the path is named below)
    except JaxnavError as err:
        raise PolicyError(f"{path}: its environment is not valid ({one_line(err)})") from None
    if env.path_hint and not np.asarray(params.path_distance).size:
        raise PolicyError(f"{path}: its env has path_hint but its params hold no path_distance field")
    return params


def _actor_params(path: Path, env: NavEnv, hidden: tuple[int, ...], actor_arrays: dict) -> dict:
    """The actor's parameters, checked against the network the header describes (PolicyError otherwise)."""
    actor = Actor(action_size=env.action_size, hidden=hidden)
    template = jax.eval_shape(actor.init, jax.random.PRNGKey(0), jnp.zeros((env.observation_size,), jnp.float32))
    want = flax.traverse_util.flatten_dict(flax.serialization.to_state_dict(template), sep="/")
    network = f"the actor of its header (hidden {list(hidden)}, {env.observation_size} observation values)"
    if set(want) != set(actor_arrays):
        gone, extra = sorted(set(want) - set(actor_arrays)), sorted(set(actor_arrays) - set(want))
        raise PolicyError(f"{path}: its weights are not those of {network}: "
                          + "; ".join(part for part in (f"missing {', '.join(gone)}" if gone else "",
                                                        f"unexpected {', '.join(extra)}" if extra else "") if part))
    for name, spec in want.items():
        got = actor_arrays[name]
        if got.shape != spec.shape or got.dtype.kind != "f":
            raise PolicyError(f"{path}: its weights are not those of {network}: {name} is {got.dtype} of shape "
                              f"{got.shape}, the network's {spec.dtype} of shape {spec.shape}")
        if not np.all(np.isfinite(got)):
            raise PolicyError(f"{path}: its weight {name} holds non-finite values (a diverged or damaged policy)")
    return flax.traverse_util.unflatten_dict({k: jnp.asarray(actor_arrays[k], spec.dtype) for k, spec in want.items()},
                                             sep="/")


def load_policy(path: str | os.PathLike) -> Policy:
    """Load a policy file written by ``save_policy`` (``eval.py --export-policies``), or a committed one by
    name.

    Everything in the file is checked before it is used: its header, its env options, the env params as
    ``jaxnav.make`` checks them (a map of finite boxes, poses on it, scalars in range) and the actor's
    weights against the network its header names.

    Args:
        path: a policy file (``.npz``), or the name of a policy that ships with jaxnav (``committed()``:
            ``"remedy"``, ``"remedy-seed0"`` to ``"remedy-seed4"``, ``"RFAC-seed0"``, ``"RFAC-seed3"``, ...).

    Returns:
        The Policy: ``policy.env``, ``policy.params``, ``policy.act(obs)``, ``policy.episode()``.

    Raises:
        PolicyError: (a JaxnavError) a missing file, a misspelt name (with the closest), a directory, a file
            that is not a policy, a newer format, or anything in it that is not as written, naming the file.

    Examples:
        >>> policy = jaxnav.load_policy("remedy")
        >>> ep = policy.episode()
        >>> ep["ended"], ep["steps"]
        ('reached', 161)
    """
    path = resolve_policy(path)
    header, env_arrays, actor_arrays = _read(path)
    try:
        env = NavEnv(**header["env"])
    except (KeyError, TypeError, ValueError) as err:  # no options, an option this version lacks, a bad value
        raise PolicyError(f"{path}: its environment options {header.get('env')} do not build a NavEnv here "
                          f"({type(err).__name__}: {one_line(err)}): an unknown option (a newer jaxnav?) or a bad "
                          "value") from None
    try:
        hidden = tuple(integer("hidden", h, low=1) for h in header["hidden"])
    except JaxnavError as err:
        raise PolicyError(f"{path}: its header's hidden widths {header['hidden']} are not positive integers "
                          f"({one_line(err)})") from None
    if not hidden:
        raise PolicyError(f"{path}: its header names no hidden layer")
    params = _params(path, env, env_arrays)
    actor_params = _actor_params(path, env, hidden, actor_arrays)
    return Policy(env=env, params=params, actor_params=actor_params, hidden=hidden, meta=header["meta"])


__all__ = ["FORMAT", "Policy", "PolicyError", "actor_policy", "save_policy", "load_policy", "committed",
           "resolve_policy"]
