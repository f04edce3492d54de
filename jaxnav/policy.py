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
from dataclasses import dataclass, field
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._files import atomic_write
from jaxnav._memo import memoised
from jaxnav.env import DONE_REASONS, SCALAR_RANGES, EnvParams, NavEnv, check_scalars
from jaxnav.errors import JaxnavError
from jaxnav.maps import OccupancyMap
from jaxnav.rewards import REWARD_COMPONENTS
from jaxnav.rollout import episode_program
from jaxnav.sac.networks import Actor, deterministic_action

FORMAT = "jaxnav-policy/1"


class PolicyError(JaxnavError, ValueError):
    """A policy file that is missing, corrupt or of an unknown format."""


@dataclass(frozen=True)
class Policy:
    """A trained actor with its environment: ``.env``, ``.params`` and a deterministic ``.act(obs)``."""

    env: NavEnv
    params: EnvParams
    actor_params: dict
    hidden: tuple[int, ...]
    meta: dict = field(default_factory=dict)

    @property
    def actor(self) -> Actor:
        """The flax actor module (Figure 3)."""
        return Actor(action_size=self.env.action_size, hidden=self.hidden)

    def act(self, obs: jax.Array) -> jax.Array:
        """Deterministic action tanh(mean) for one observation or a batch (SPEC 6)."""
        mean, _ = self.actor.apply(self.actor_params, jnp.asarray(obs, jnp.float32))
        return deterministic_action(mean)

    def episode(self, start=None) -> dict:
        """One deterministic episode from ``start`` (x, y, theta; default: the pose it trained from), as
        eval.py runs it: ``poses`` (steps + 1, 3), ``ranges`` (steps + 1, beams), ``actions`` and
        ``rewards`` (steps, ...), ``steps``, ``ended`` (one of ``DONE_REASONS``) and ``return``."""
        if start is None:
            start = self.params.start
        else:
            start = np.asarray(start, np.float32)
            if start.shape != (3,) or not np.all(np.isfinite(start)):
                raise ValueError(f"start must be three finite numbers x, y, theta, got {start.tolist()!r}")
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


def _unflatten(arrays, prefix: str) -> dict:
    flat = {k[len(prefix) + 1:]: np.asarray(arrays[k]) for k in arrays.files if k.startswith(prefix + "/")}
    return flax.traverse_util.unflatten_dict(flat, sep="/")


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
    path = Path(name_or_path)
    if path.is_file():
        return path
    text = str(name_or_path)
    if path.suffix == "" and "/" not in text and "\\" not in text:
        committed_file = _committed_dir() / f"{ALIASES.get(text, text)}.npz"
        if committed_file.is_file():
            return committed_file
        raise PolicyError(f"{text!r} is neither a policy file nor a committed policy "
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


def load_policy(path) -> Policy:
    """Load a policy file written by ``save_policy`` (``eval.py --export-policies``), or a committed one by
    name (``committed()``: for example ``"remedy"`` or ``"RFAC-seed3"``)."""
    path = resolve_policy(path)
    try:
        with np.load(path, allow_pickle=False) as arrays:
            header = json.loads(bytes(arrays["__header__"]).decode())
            if header.get("format") != FORMAT:
                raise PolicyError(_format_refusal(path, header.get("format")))
            env_state = _unflatten(arrays, "env_params")
            actor_state = _unflatten(arrays, "actor")
    except PolicyError:
        raise
    except Exception as err:  # noqa: BLE001 - any failure here means the file is unusable
        raise PolicyError(f"{path}: corrupt policy file ({type(err).__name__}: {err})") from None
    try:
        env = NavEnv(**header["env"])
    except (KeyError, TypeError, ValueError) as err:  # no options, an option this version lacks, a bad value
        raise PolicyError(f"{path}: its environment options {header.get('env')} do not build a NavEnv here "
                          f"({type(err).__name__}: {err}): an unknown option (a newer jaxnav?) or a bad "
                          "value") from None
    m = env_state["map"]
    template = EnvParams(map=OccupancyMap(grid=m["grid"], boxes=m["boxes"], resolution=m["resolution"],
                                          origin=m["origin"]))
    # Scalars come back as the Python numbers EnvParams holds by default; arrays (the map, poses,
    # weights) as the device arrays they were.
    env_state = {k: (v.item() if k != "map" and np.ndim(v) == 0 else v) for k, v in env_state.items()}
    # A field added to EnvParams after the file was written takes its default, the value the file's
    # policy was trained under.
    env_state = {**flax.serialization.to_state_dict(template), **env_state}
    try:
        check_scalars({k: v for k, v in env_state.items() if k in SCALAR_RANGES or k == "max_steps"})
    except ValueError as err:
        raise PolicyError(f"{path}: its environment is out of range ({err})") from None
    # Reward terms are only ever appended (jaxnav.rewards), so a file from before a term existed gives
    # it weight 0, which leaves its reward bit-identical.
    weights = np.asarray(env_state["reward_weights"], np.float32)
    env_state["reward_weights"] = np.pad(weights, (0, len(REWARD_COMPONENTS) - weights.shape[-1]))
    params = flax.serialization.from_state_dict(template, env_state)
    params = jax.tree_util.tree_map(lambda x: x if isinstance(x, (int, float)) else jnp.asarray(x), params)
    hidden = tuple(header["hidden"])
    actor = Actor(action_size=env.action_size, hidden=hidden)
    actor_template = actor.init(jax.random.PRNGKey(0), jnp.zeros((env.observation_size,), jnp.float32))
    actor_params = jax.tree_util.tree_map(jnp.asarray, flax.serialization.from_state_dict(actor_template, actor_state))
    return Policy(env=env, params=params, actor_params=actor_params, hidden=hidden, meta=header["meta"])


__all__ = ["FORMAT", "Policy", "PolicyError", "actor_policy", "save_policy", "load_policy", "committed",
           "resolve_policy"]
