"""Trained policies as files: the actor's weights with the environment they were trained in.

A policy file (``.npz``) holds the actor parameters, the ``EnvParams`` (map included) and ``NavEnv``
options of its run, the reward variant and a JSON header (the training command, the source run and
anything the exporter adds). ``load_policy(path)`` needs nothing else: no run directory, no config.

    policy = jaxnav.load_policy("policies/RFAC-seed3.npz")
    obs, state = policy.env.reset(key, policy.params)
    action = policy.act(obs)        # deterministic tanh(mean); jit and vmap as you like
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._files import atomic_write
from jaxnav.env import DONE_REASONS, SCALAR_RANGES, EnvParams, NavEnv, check_scalars
from jaxnav.errors import JaxnavError
from jaxnav.maps import OccupancyMap
from jaxnav.rewards import REWARD_COMPONENTS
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

    @functools.cached_property
    def _episode(self):
        """The compiled episode function, built on first use and kept (one compilation per policy)."""
        from jaxnav.experiment.evaluate import actor_policy, make_episode

        return jax.jit(make_episode(self.env, actor_policy(self.actor), int(self.params.max_steps)))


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
    arrays = {**_flatten(jax.device_get(params), "env_params"), **_flatten(jax.device_get(actor_params), "actor")}
    payload = np.frombuffer(json.dumps(header).encode(), np.uint8)
    atomic_write(path, lambda f: np.savez_compressed(f, __header__=payload, **arrays), binary=True)
    return path


def load_policy(path) -> Policy:
    """Load a policy file written by ``save_policy`` (``eval.py --export-policies``)."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: no such policy file")
    try:
        with np.load(path, allow_pickle=False) as arrays:
            header = json.loads(bytes(arrays["__header__"]).decode())
            if header.get("format") != FORMAT:
                raise PolicyError(f"{path}: not a jaxnav policy file (format {header.get('format')!r})")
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


CARD_FILE, CARD_DATA_FILE = "README.md", "policies.json"
CARD_BEGIN, CARD_END = "<!-- policies:begin -->", "<!-- policies:end -->"


def _percent(k: int, n: int, interval) -> str:
    """'k/n (p %, 95 % CI lo-hi %)'."""
    return f"{k}/{n} ({100 * k / n:.0f} %, 95 % CI {100 * interval[0]:.0f}-{100 * interval[1]:.0f} %)"


def _card_row(e: dict) -> str:
    """One policy's row of the card table."""
    paper = f"{'reached' if e['paper_start']['reached'] else 'not reached'} ({e['paper_start']['ended']}, " \
            f"{e['paper_start']['steps']} steps)"
    starts = ctrl = "not evaluated"
    if e.get("starts"):
        st = e["starts"]
        starts = _percent(st["reached"], st["n"], st["interval"]) + f", start seed {st['seed']}"
        if e.get("controller_starts"):
            c = e["controller_starts"]
            ctrl = _percent(c["reached"], c["n"], c["interval"])
    trained = f"{e['reward']} seed {e['seed']}, {e['episodes_trained']} episodes"
    if e.get("twin_file"):
        trained += f", derived from `{e['twin_file']}` (its bonus never fired, so the runs are bit-identical)"
    return (f"| `{e['file']}` | {trained} | {paper} | "
            f"{starts} | {ctrl} | `{e['training_command']}` |")


_RECORD_KEYS = ("file", "reward", "seed", "episodes_trained", "training_command", "paper_start")


def read_policy_records(out_dir) -> dict[str, dict]:
    """The records of ``DIR/policies.json`` by file name (none if it does not exist); PolicyError if it is
    unreadable or a record lacks a field, so an export can refuse before it writes anything."""
    path = Path(out_dir) / CARD_DATA_FILE
    if not path.exists():
        return {}
    try:
        records = json.loads(path.read_text())
        missing = [k for e in records for k in _RECORD_KEYS if k not in e]
        if missing:
            raise KeyError(", ".join(sorted(set(missing))))
        return {e["file"]: e for e in records}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise PolicyError(f"{path}: unreadable policy records ({err}); move it away to start afresh") from None


def write_policy_card(out_dir, entries: list[dict]) -> list[Path]:
    """Record ``entries`` (one per exported policy file, replacing older ones of the same file) in
    ``DIR/policies.json`` and regenerate the table between the markers of ``DIR/README.md``, whose other
    text is kept (a new README gets a heading and a loading example). Records whose file is gone are
    dropped."""
    out_dir = Path(out_dir)
    data_path, card_path = out_dir / CARD_DATA_FILE, out_dir / CARD_FILE
    known = read_policy_records(out_dir)
    known.update({e["file"]: e for e in entries})
    records = [known[name] for name in sorted(known) if (out_dir / name).exists()]
    atomic_write(data_path, lambda f: f.write(json.dumps(records, indent=2) + "\n"))
    table = "\n".join([CARD_BEGIN, "| policy | trained | from the paper start (deterministic) | from random "
                       "collision-free starts | go-to-pose controller on the same starts | training command |",
                       "|---|---|---|---|---|---|", *(_card_row(e) for e in records), CARD_END])
    text = card_path.read_text() if card_path.exists() else (
        "# Trained policies\n\nEach file loads without a run directory:\n\n```python\nimport jax, jaxnav\n\n"
        f"policy = jaxnav.load_policy(\"{out_dir.name}/<file>.npz\")\n"
        "obs, state = policy.env.reset(jax.random.PRNGKey(0), policy.params)\n"
        "action = policy.act(obs)  # deterministic tanh(mean); jit and vmap as you like\n"
        "ep = policy.episode()     # eval.py's deterministic episode from the trained start\n```\n\n"
        "The table is written by `eval.py RUN_DIR --export-policies DIR` (rates from `--starts N`).\n\n"
        f"{CARD_BEGIN}\n{CARD_END}\n")
    if CARD_BEGIN not in text or CARD_END not in text:
        text = text.rstrip("\n") + f"\n\n{CARD_BEGIN}\n{CARD_END}\n"
    head, rest = text.split(CARD_BEGIN, 1)
    text = head + table + rest.split(CARD_END, 1)[1]
    atomic_write(card_path, lambda f: f.write(text))
    return [data_path, card_path]


def policy_file_name(preset: str, reward: str, seed: int) -> str:
    """``<reward>-seed<k>.npz``, prefixed ``<preset>-`` outside the paper's preset, since the remedy
    presets share one reward (POTENTIAL) and differ in the robot and the observation."""
    return f"{'' if preset == 'paper' else preset + '-'}{reward}-seed{seed}.npz"


def export_run_policies(exp, states, out_dir, labels=None, meta: dict | None = None, name: str | None = None) -> list[Path]:
    """One policy file (``policy_file_name`` of ``name``, default the run's preset) per run of a trained
    experiment (or the runs in ``labels``)."""
    params = jax.device_get(exp.trainer.inputs.env_params)
    actor_params = jax.device_get(states.learner.actor_params)
    written = []
    for i, (reward, seed) in enumerate(exp.spec.labels):
        if labels is not None and (reward, seed) not in labels:
            continue
        take = lambda x: x[i]  # noqa: E731 - one run's slice of the runs axis
        run_params = jax.tree_util.tree_map(take, params)
        run_meta = {"reward": reward, "seed": int(seed), "episodes_trained": int(np.asarray(states.episode)[i]),
                    **(meta or {})}
        written.append(save_policy(Path(out_dir) / policy_file_name(name or exp.config.preset, reward, seed), exp.env, run_params,
                                   jax.tree_util.tree_map(take, actor_params), exp.config.hidden, run_meta))
    return written


__all__ = ["Policy", "PolicyError", "save_policy", "load_policy", "export_run_policies", "policy_file_name",
           "read_policy_records",
           "write_policy_card"]
