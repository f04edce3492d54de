"""Runs that need no training: a variant whose weights differ from a trained one's only on the bonus.

Two runs with the same seed share every random number, and the reward is summed in a fixed order, so a
run whose variant differs from a trained run's only in the accomplishment weight (RFWSR from RFAC,
RFWSRAC from RFWAC) is bit-identical to it as long as the bonus never fired, that is, as long as no
training episode of the trained run ended on the target. ``derive_runs`` checks that per run and
copies the trained run where it holds; where it fails, the run must be trained, and it says how.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.experiment.build import Experiment, build
from jaxnav.experiment.config import SAME_TASK_FREE, training_command
from jaxnav.experiment.rundir import RunDirError
from jaxnav.experiment.table8 import first_target_episodes
from jaxnav.experiment.study import REWARD_NAMES, named_weights
from jaxnav.rewards import REWARD_COMPONENTS

BONUS = REWARD_COMPONENTS.index("accomplish")


def bonus_twin(variant: str, trained: Sequence[str]) -> str | None:
    """The trained variant whose weights differ from ``variant``'s only on the accomplishment bonus."""
    want = named_weights(variant)
    for name in trained:
        differ = np.flatnonzero(named_weights(name) != want)
        if len(differ) and set(differ.tolist()) == {BONUS}:
            return name
    return None


def _refuse_demonstrations(config, variants) -> None:
    """RunDirError where the runs learned from demonstrations: replayed under each run's own reward they
    pay the bonus from the first update, so twins differ although no training episode reached the target."""
    if config.demo_starts:
        raise RunDirError(f"cannot derive {', '.join(variants)}: the runs learned from demonstrations "
                          f"(--demo-starts {config.demo_starts}), whose rewards under each variant hold the "
                          f"bonus from the first update; train them")


def _same_task(a, b) -> list[str]:
    """The config fields in which two configs differ, other than which runs and how they were scheduled
    (``config.SAME_TASK_FREE``: the fields a directory that supplies trained runs, ``--with``, may differ in)."""
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    return [k for k in da if k not in SAME_TASK_FREE and da[k] != db.get(k)]


def derive_runs(exp: Experiment, states, rows: list[dict], variants: Sequence[str], supplies=()):
    """Extend a trained experiment by ``variants`` derived from their bonus twins.

    Returns ``(experiment, states, rows, derived)``: the experiment and a light state (actor parameters,
    episodes, failure flags) over the extended runs, the metrics rows with the derived runs' rows (the
    twin's, relabelled), and ``derived`` mapping each derived (variant, seed) to its twin. Where a twin's
    bonus fired, the run is taken from ``supplies`` (``(experiment, states, rows)`` of other run
    directories of the same task that trained it); RunDirError when a variant has no twin, or a run
    that cannot be derived is in no supply, naming the command that trains it.
    """
    trained = list(exp.spec.rewards)
    new = [v for v in variants if v not in trained]
    if not new:
        return exp, states, rows, {}
    _refuse_demonstrations(exp.config, new)
    twins = {}
    for variant in new:
        twin = bonus_twin(variant, trained)
        if twin is None:
            raise RunDirError(f"cannot derive {variant}: no trained variant in {trained} differs from it only in "
                              f"the accomplishment weight; train it")
        twins[variant] = twin
    supplied = {}
    for other, other_states, other_rows in supplies:
        differ = _same_task(exp.config, other.config)
        if differ:
            raise RunDirError(f"{other.config.out}: not the same task as {exp.config.out} (differs in "
                              f"{', '.join(differ)})")
        for i, label in enumerate(other.spec.labels):
            supplied.setdefault(label, (other_states, i, [r for r in other_rows if (r["reward"], r["seed"]) == label]))
    first = first_target_episodes(rows)
    fired = [(v, s, first[(twins[v], s)]) for v in new for s in exp.spec.seeds
             if first.get((twins[v], s)) is not None]
    missing = [(v, s, e) for v, s, e in fired if (v, s) not in supplied]
    if missing:
        cfg = exp.config
        raise RunDirError(
            "cannot derive " + "; ".join(f"{v}/seed{s} ({twins[v]}/seed{s} reached the target in episode {e}, so "
                                         f"the bonus fired)" for v, s, e in missing)
            + ". Train those runs and pass their directory with --with: " + "; ".join(
                f"{training_command(dataclasses.replace(cfg, rewards=(v,), seeds=(s,)))} --out {cfg.out}-{v}-seed{s}"
                for v, s, _ in missing))
    cfg = dataclasses.replace(exp.config, rewards=tuple(trained + new), run_group=0)  # evaluated, not trained
    extended = build(cfg, demos=False)
    own = {label: i for i, label in enumerate(exp.spec.labels)}
    fired_labels = {(v, s) for v, s, _ in fired}
    mine = jax.device_get((states.learner.actor_params, states.episode, states.failed))

    def pick(label):
        """(actor params, episodes, failed) of one run of the extended experiment, and where it came from."""
        if label in fired_labels:
            other_states, i, _ = supplied[label]
            tree = jax.device_get((other_states.learner.actor_params, other_states.episode, other_states.failed))
            return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)
        i = own[(twins.get(label[0], label[0]), label[1])]
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], mine)

    per_run = [pick(label) for label in extended.spec.labels]
    actor, episode, failed = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *per_run)
    light = SimpleNamespace(learner=SimpleNamespace(actor_params=actor), episode=episode, failed=failed)
    derived = {(v, s): twins[v] for v in new for s in exp.spec.seeds if (v, s) not in fired_labels}
    extra = [dict(r, reward=v) for v in new for r in rows if r["reward"] == twins[v]
             if (v, r["seed"]) not in fired_labels]
    extra += [r for label in sorted(fired_labels) for r in supplied[label][2]]
    return extended, light, rows + extra, derived


def derive_policy(twin, variant: str, rows: list[dict], config):
    """The policy (``jaxnav.load_policy``'s ``Policy``) of ``variant`` from its bonus twin's, under the rule
    of ``derive_runs``: ``rows`` are the metrics of the run that ``config`` (its config.json) describes,
    which must be the run that trained the twin (the same training command), and must hold each of the
    twin's training episodes once and none that ended on the target. The actor is the twin's; the reward
    weights are ``variant``'s. RunDirError where any of that fails."""
    missing = [k for k in ("reward", "seed", "episodes_trained", "training_command") if k not in twin.meta]
    if missing:
        raise RunDirError(f"the policy file does not say which run trained it (no {', '.join(missing)} in its "
                          "meta); export it again with `jaxnav-eval RUN_DIR --export-policies DIR`")
    reward, seed, episodes = twin.meta["reward"], twin.meta["seed"], int(twin.meta["episodes_trained"])
    _refuse_demonstrations(config, [variant])
    if reward not in REWARD_NAMES or not np.array_equal(np.asarray(twin.params.reward_weights),
                                                        named_weights(reward)):
        raise RunDirError(f"the policy file says {reward!r}, but its reward weights are not that variant's")
    if bonus_twin(variant, [reward]) != reward:
        raise RunDirError(f"cannot derive {variant} from {reward}: their weights differ in more than the "
                          "accomplishment bonus; train it")
    if training_command(config) != twin.meta["training_command"]:
        raise RunDirError(f"the metrics are of another run ({training_command(config)}), not the one that trained "
                          f"the policy ({twin.meta['training_command']})")
    mine = [r for r in rows if (r["reward"], r["seed"]) == (reward, seed)]
    if sorted(r["episode"] for r in mine) != list(range(1, episodes + 1)):
        raise RunDirError(f"the metrics of {reward}/seed{seed} are not episodes 1-{episodes} once each "
                          f"({len(mine)} rows): they are not that run's complete record")
    first = first_target_episodes(mine).get((reward, seed))
    if first is not None:
        raise RunDirError(f"cannot derive {variant}/seed{seed}: {reward}/seed{seed} reached the target in episode "
                          f"{first}, so the bonus fired; train it")
    weights = jnp.asarray(named_weights(variant), twin.params.reward_weights.dtype)
    meta = dict(twin.meta, reward=variant, derived_from=f"{reward}/seed{seed}")
    return dataclasses.replace(twin, params=twin.params.replace(reward_weights=weights), meta=meta)


__all__ = ["bonus_twin", "derive_runs", "derive_policy"]
