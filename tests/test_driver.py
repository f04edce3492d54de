"""The Python driver of the compiled chunk (jaxnav.sac.driver): chunks sized to a time bound, stops within it."""

from __future__ import annotations

import os
import signal
import threading
import time

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.experiment.runs import build_runs
from jaxnav.sac.driver import (BAR_FORMAT, MAX_GROWTH, PROBE_STEPS, TrainingInterrupted, eta_text, fit,
                               next_chunk_steps, steps_left)
from jaxnav.sac.train import ConfigError, SACConfig, Trainer


# Many runs, and chunk_steps longer than the whole training: fixed chunks would run it all before a stop.
CONFIG = SACConfig(episodes=400, max_episode_steps=20, hidden=(16, 16), batch_size=8, chunk_steps=100_000)


@pytest.fixture(scope="module")
def trainer():
    """16 runs (2 rewards x 8 seeds) of CONFIG, compiled once for every test here."""
    env, params = jaxnav.make("paper", max_steps=CONFIG.max_episode_steps)
    batched, keys, _ = build_runs(params, ("RFAC", "RFWSR"), tuple(range(8)))
    trainer = Trainer(CONFIG, env, batched)
    trainer.compile(trainer.init(keys))
    return trainer, keys


def test_chunk_steps_by_hand():
    """Fixed chunks without a time bound; else a probe per phase, then the last chunk's rate, capped."""
    assert next_chunk_steps(1000, None) == 1000
    assert next_chunk_steps(1000, 0.0, 10, 1.0, fill_left=5) == 1000  # no bound: the config's chunk, always
    assert next_chunk_steps(1000, 30.0) == PROBE_STEPS  # nothing measured yet
    assert next_chunk_steps(1000, 30.0, 8, 0.4, same_phase=False) == PROBE_STEPS  # a new phase: probe again
    assert next_chunk_steps(1000, 30.0, 100, 10.0, same_phase=True) == 300  # 10 steps/s x 30 s
    assert next_chunk_steps(1000, 30.0, 100, 60.0, same_phase=True) == 50  # too slow: shrinks
    assert next_chunk_steps(1000, 30.0, 100, 1.0, same_phase=True) == 100 * MAX_GROWTH  # grows, but gradually
    assert next_chunk_steps(1000, 30.0, 500, 1.0, same_phase=True) == 1000  # never past chunk_steps
    assert next_chunk_steps(1000, 30.0, 100, 1e5, same_phase=True) == 1  # at least one step
    assert next_chunk_steps(1000, 30.0, 100, 1.0, fill_left=7, same_phase=True) == 7  # stops where learning starts


def test_chunk_length_is_checked(trainer):
    trainer, keys = trainer
    states = trainer.init(keys)
    for bad in (0, -1, 2.5, True, "3"):
        with pytest.raises(ConfigError, match="positive integer number of steps"):
            trainer.chunk(states, bad)


def test_chunk_boundaries_never_change_a_runs_bits(trainer):
    """50 steps in one chunk, or in chunks of 1, 7 and 42 (past the buffer fill at 8), give the same bits, with
    the one compilation."""
    trainer, keys = trainer
    whole = trainer.chunk(trainer.init(keys), 50)
    pieces = trainer.init(keys)
    for steps in (1, 7, 42):
        pieces = trainer.chunk(pieces, steps)
    assert trainer.trace_count == 1
    assert int(np.asarray(whole.total_steps).min()) == 50
    for a, b in zip(jax.tree_util.tree_leaves(whole), jax.tree_util.tree_leaves(pieces)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_stop_comes_within_the_chunk_time_bound_whatever_the_chunk_steps(trainer):
    """With a bound of 0.2 s a SIGINT is honoured within seconds and long before the end of training, where
    fixed chunks (CONFIG.chunk_steps) would run the whole training first."""
    trainer, keys = trainer
    states = trainer.init(keys)
    sent = {}

    def interrupt():
        sent["at"] = time.perf_counter()
        os.kill(os.getpid(), signal.SIGINT)

    timer = threading.Timer(1.0, interrupt)
    timer.start()
    try:
        with pytest.raises(TrainingInterrupted) as stopped:
            fit(trainer, states, progress=False, chunk_seconds=0.2)
        waited = time.perf_counter() - sent["at"]
    finally:
        timer.cancel()
    episodes = np.asarray(stopped.value.states.episode)
    assert (episodes < CONFIG.episodes).all(), "the stop waited for the end of training"
    assert stopped.value.chunks > 1
    assert trainer.trace_count == 1
    assert waited < 5.0, f"the stop took {waited:.1f} s for a 0.2 s chunk bound"


def test_time_left_counts_env_steps_to_the_step_limit():
    """The time left is the env steps the runs can still take at most (every episode left to its step limit, the
    one in progress less its steps; finished and diverged runs none) at the learning rate, not the episode rate,
    so it does not grow as episodes lengthen; the bar shows it in place of tqdm's episode-rate estimate."""
    from types import SimpleNamespace

    states = SimpleNamespace(episode=np.array([10, 3, 0, 7]), current=SimpleNamespace(steps=np.array([0, 40, 5, 9])),
                             failed=np.array([False, False, False, True]))
    # run 0 done; run 1: 7 left x 300 - 40; run 2: 10 x 300 - 5; run 3 diverged
    assert steps_left(states, episodes=10, max_steps=300) == 7 * 300 - 40 + 10 * 300 - 5
    assert eta_text(9000, 1.0) == "at most 2:30:00 left" and eta_text(9000, 0.0) == ""
    assert "{remaining}" not in BAR_FORMAT and "{postfix}" in BAR_FORMAT
