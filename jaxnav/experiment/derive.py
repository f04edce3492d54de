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
import numpy as np

from jaxnav.experiment.run import Experiment, RunDirError, build
from jaxnav.experiment.table8 import first_target_episodes
from jaxnav.rewards import REWARD_COMPONENTS, reward_weights

BONUS = REWARD_COMPONENTS.index("accomplish")


def bonus_twin(variant: str, trained: Sequence[str]) -> str | None:
    """The trained variant whose weights differ from ``variant``'s only on the accomplishment bonus."""
    want = reward_weights(variant)
    for name in trained:
        differ = np.flatnonzero(reward_weights(name) != want)
        if len(differ) and set(differ.tolist()) == {BONUS}:
            return name
    return None


def derive_runs(exp: Experiment, states, rows: list[dict], variants: Sequence[str]):
    """Extend a trained experiment by ``variants`` derived from their bonus twins.

    Returns ``(experiment, states, rows, derived)``: the experiment and a light state (actor parameters,
    episodes, failure flags) over the extended runs, the metrics rows with the derived runs' rows (the
    twin's, relabelled), and ``derived`` mapping each derived (variant, seed) to its twin. Raises
    RunDirError when a variant has no twin or a twin's bonus fired, naming the command that trains it.
    """
    trained = list(exp.spec.rewards)
    new = [v for v in variants if v not in trained]
    if not new:
        return exp, states, rows, {}
    twins = {}
    for variant in new:
        twin = bonus_twin(variant, trained)
        if twin is None:
            raise RunDirError(f"cannot derive {variant}: no trained variant in {trained} differs from it only in "
                              f"the accomplishment weight; train it")
        twins[variant] = twin
    first = first_target_episodes(rows)
    fired = [(v, s, first[(twins[v], s)]) for v in new for s in exp.spec.seeds
             if first.get((twins[v], s)) is not None]
    if fired:
        cfg = exp.config
        raise RunDirError(
            "cannot derive " + "; ".join(f"{v}/seed{s} ({twins[v]}/seed{s} reached the target in episode {e}, so "
                                         f"the bonus fired)" for v, s, e in fired)
            + ". Train those runs: " + "; ".join(
                f"python train.py --rewards {v} --seeds {s}, --out {cfg.out}-{v}-seed{s}" for v, s, _ in fired))
    cfg = dataclasses.replace(exp.config, rewards=",".join(trained + new), run_group=0)  # evaluated, not trained
    extended = build(cfg)
    index = {label: i for i, label in enumerate(exp.spec.labels)}
    source = [index[(twins.get(r, r), s)] for r, s in extended.spec.labels]
    take = np.asarray(source)
    light = SimpleNamespace(
        learner=SimpleNamespace(actor_params=jax.tree_util.tree_map(
            lambda x: np.asarray(x)[take], jax.device_get(states.learner.actor_params))),
        episode=np.asarray(states.episode)[take], failed=np.asarray(states.failed)[take])
    derived = {(v, s): twins[v] for v in new for s in exp.spec.seeds}
    extra = [dict(r, reward=v) for v in new for r in rows if r["reward"] == twins[v]]
    return extended, light, rows + extra, derived


__all__ = ["bonus_twin", "derive_runs"]
