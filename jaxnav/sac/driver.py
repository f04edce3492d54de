"""Drive the compiled training chunk from Python: progress bar, atomic checkpoints, resume, divergence stop."""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import jax
import numpy as np

from jaxnav.errors import JaxnavError
from jaxnav.sac import checkpoint
from jaxnav.sac.train import RunState, Trainer, still_training


class TrainingDiverged(JaxnavError, RuntimeError):
    """A loss went non-finite; names the run(s) and episode; the last good checkpoint is kept."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM arrived: the driver finished the chunk in flight, checkpointed it, and stopped."""

    def __init__(self, states, chunks: int):
        super().__init__(f"interrupted after chunk {chunks}; state checkpointed")
        self.states = states
        self.chunks = chunks


class _StopRequest:
    """Signal handler that asks the loop to stop at the next chunk boundary; a second signal stops at once."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\n{signal.Signals(signum).name}: finishing the current chunk and checkpointing "
              f"(send it again to stop at once)", flush=True)


@dataclass
class FitResult:
    """Final state of every run, with wall time and env steps driven by this call, and the run's total time."""

    states: RunState
    wall_seconds: float  # training time of this call, compilation excluded
    env_steps: int
    chunks: int
    total_wall_seconds: float  # training time over every resumed call (from the checkpoints), compilation excluded
    compile_seconds: float = 0.0  # compiling the chunk in this call


def state_template(trainer: Trainer, keys) -> RunState:
    """Shapes and dtypes of the trainer's state, for loading a checkpoint without computing anything."""
    return jax.eval_shape(trainer.init, keys)


class ExtendError(JaxnavError, ValueError):
    """A state that cannot be continued as a longer run."""


def extend_states(states: RunState, longer: Trainer, keys) -> RunState:
    """``states`` of a run continued under ``longer`` (the same config with more episodes): the bits a run
    trained for ``longer``'s episodes from the start would hold at this point.

    A run's first episodes do not depend on how many follow (only the episode records and the replay
    capacity are sized by the episode count), so the state is copied into ``longer``'s fresh one: new
    episode records empty, new buffer slots unfilled. Refused where the shorter run's buffer has wrapped
    and the longer one's is larger, since that ring would not have.
    """
    episodes = states.metrics.steps.shape[-1]
    if longer.config.episodes < episodes:
        raise ExtendError(f"the runs were sized for {episodes} episodes, more than the {longer.config.episodes} "
                          f"to continue to")
    old_capacity = states.buffer.data.reward.shape[-1]
    grows = old_capacity < longer.config.capacity
    if grows and np.any(np.asarray(states.total_steps) > old_capacity):  # every active step writes one slot
        raise ExtendError(f"a run's replay buffer has wrapped (more steps than its {old_capacity} slots), so a "
                          f"longer run's larger buffer would hold other transitions; "
                          f"train the longer run from the start")

    def fits(old, new):
        if np.ndim(old) != len(new.shape) or any(o > n for o, n in zip(np.shape(old), new.shape)):
            raise ExtendError(f"a state field of shape {np.shape(old)} does not fit the longer run's {new.shape} "
                              f"(another configuration?)")

    jax.tree_util.tree_map(fits, states, state_template(longer, keys))  # shapes only: refusals cost no init
    fresh = jax.device_get(longer.init(keys))

    def grow(old, new):
        old, new = np.asarray(old), np.array(new)
        if old.shape == new.shape:
            return old
        new[tuple(slice(0, o) for o in old.shape)] = old
        return new

    extended = jax.tree_util.tree_map(grow, jax.device_get(states), fresh)
    if grows:  # a buffer filled exactly to its slots wrote its next slot at 0; the longer one writes on
        buffer = extended.buffer
        position = np.where(np.asarray(buffer.size) == old_capacity, old_capacity, np.asarray(buffer.position))
        extended = extended.replace(buffer=buffer.replace(position=position.astype(np.asarray(buffer.position).dtype)))
    return extended


def load_state(trainer: Trainer, keys, path) -> tuple[RunState, dict]:
    """Load a checkpointed state for ``trainer`` (raises CheckpointError on a mismatch) and place it on device."""
    tree, meta = checkpoint.load(path, state_template(trainer, keys))
    if trainer._sharding is not None:  # noqa: SLF001 - the driver is the trainer's companion
        tree = jax.device_put(tree, trainer._sharding)
    else:
        tree = jax.device_put(tree)
    return tree, meta


def _check_failed(states: RunState, labels: Sequence[str] | None) -> None:
    failed = np.asarray(states.failed)
    if not failed.any():
        return
    episodes = np.asarray(states.failed_episode)
    names = []
    for i in np.flatnonzero(failed):
        label = f"run {i}" if labels is None else labels[i]
        names.append(f"{label} at episode {int(episodes[i]) + 1}")
    raise TrainingDiverged("non-finite loss in " + "; ".join(names) + ". Training stopped; the last good "
                           "checkpoint is kept.")


def passes_checkpoint_mark(before, after, episodes: int, every: int) -> bool:
    """Whether a chunk took the most advanced run still training past a multiple of ``every`` episodes.

    Counted among the runs that had not finished before the chunk, so a run group keeps checkpointing
    after its fastest run is done (counting every run, the finished one's 1000 would never pass again).
    """
    before, after = np.asarray(before), np.asarray(after)
    training = before < episodes
    if not training.any():
        return False
    every = max(int(every), 1)
    most_before = int(np.minimum(before[training], episodes).max())
    most_after = int(np.minimum(after[training], episodes).max())
    return most_after // every > most_before // every


PROBE_STEPS = 8  # the first chunk of a phase (filling, learning): short, to measure that phase's rate
MAX_GROWTH = 4  # a chunk at most this many times longer than the last, so a rate that drops is seen early


def next_chunk_steps(most: int, seconds: float | None, last_steps: int | None = None,
                     last_seconds: float | None = None, fill_left: int = 0, same_phase: bool = False) -> int:
    """How many env steps the next chunk takes so that it lasts about ``seconds`` (None or 0: ``most``).

    ``most`` is the config's ``chunk_steps``. Filling the replay buffer (``fill_left`` steps before the first
    update) costs far less per step than learning, so a chunk never crosses that boundary, and the first
    chunk of each phase is a short probe (``PROBE_STEPS``) whose measured rate sizes the next; after that
    each chunk is sized from the last one's rate (``same_phase``), growing at most ``MAX_GROWTH`` fold.
    """
    if not seconds:
        return most
    if same_phase and last_steps and last_seconds is not None:
        sized = int(seconds * last_steps / max(last_seconds, 1e-9))
        steps = max(1, min(sized, MAX_GROWTH * last_steps))
    else:
        steps = PROBE_STEPS
    if fill_left > 0:
        steps = min(steps, fill_left)
    return min(steps, most)


def steps_left(states: RunState, episodes: int, max_steps: int) -> int:
    """The env steps the runs can still take at most: each episode left runs to the step limit ``max_steps``, the
    one in progress less the steps it has taken; a finished or diverged run takes none. Unlike the episodes
    left, this bounds the time left, since episodes grow longer as a policy learns to stay out of trouble."""
    done = np.asarray(states.episode)
    running = (done < episodes) & ~np.asarray(states.failed)
    left = (episodes - done) * int(max_steps) - np.asarray(states.current.steps)
    return int(np.where(running, np.maximum(left, 0), 0).sum())


def eta_text(steps: int, rate: float) -> str:
    """'at most H:MM:SS left': ``steps_left`` at ``rate`` env steps per second (nothing while no rate is known)."""
    if rate <= 0:
        return ""
    from tqdm.auto import tqdm

    return f"at most {tqdm.format_interval(steps / rate)} left"


# The progress bar counts episodes but takes its time left from the env steps (``eta_text``), not from the
# episode rate, which falls as episodes lengthen (17 minutes early on became 2 h 46 three minutes later).
BAR_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} ep [{elapsed}{postfix}]"


def _fill_left(trainer: Trainer, states: RunState) -> int:
    """Env steps before the slowest run still training holds enough transitions to learn (0 once all do)."""
    size = np.asarray(states.buffer.size)
    training = still_training(np.asarray(states.episode), np.asarray(states.failed), trainer.config.episodes)
    if not training.any():
        return 0
    return max(0, int(trainer.config.min_fill) - int(size[training].min()))


def fit(trainer: Trainer, states: RunState, *, labels: Sequence[str] | None = None, checkpoint_path=None,
        checkpoint_every: int = 50, chunks_done: int = 0, progress: bool = True,
        on_chunk: Callable[[RunState, int], None] | None = None, max_chunks: int | None = None,
        wall_seconds_before: float = 0.0, on_checkpoint: Callable[[RunState], None] | None = None,
        meta: dict | None = None, chunk_seconds: float | None = None,
        agree: Callable[[RunState, bool], str] | None = None) -> FitResult:
    """Run chunks until every run has finished its episodes.

    ``labels`` name the runs in messages (a run that diverged). A checkpoint is written atomically
    whenever the most advanced run still training passes a multiple of ``checkpoint_every`` episodes
    (``passes_checkpoint_mark``), and at the end. ``on_chunk(states, chunk_index)`` runs after each
    chunk (e.g. for logging). ``max_chunks`` stops early (used to simulate an interruption). Each
    checkpoint's metadata holds ``wall_seconds``: ``wall_seconds_before`` (the training time already in the
    checkpoint resumed from) plus this call's, so a run resumed over several calls knows its total,
    and whatever ``meta`` holds. ``on_checkpoint(states)`` runs after each checkpoint is written.
    ``chunk_seconds`` bounds a chunk's time (``next_chunk_steps``), and so how long a stop request waits,
    whatever the number of runs; None: every chunk is ``chunk_steps`` long. A run's bits never depend on it.
    ``agree(states, stop_requested)``, for several processes that each train some of the runs, is called
    before every chunk (and in place of one while this process's runs are done and another's are not) and
    returns what they all agreed: ``"train"``, ``"stop"`` (a stop was asked for, or a loss diverged, in some
    process: each checkpoints and stops; one whose loss diverged raises TrainingDiverged) or ``"done"``.
    """
    cfg = trainer.config
    total_episodes = cfg.episodes * trainer.num_runs
    episodes_now = np.asarray(states.episode)
    start_steps = int(np.asarray(states.total_steps).sum())
    # Compiled before the clock starts (and before the bar exists), so rates, the ETA and the checkpoints'
    # wall time are training alone, with the same definition as summary.json's.
    compile_seconds = 0.0
    if not trainer.all_done(states):
        announce = progress and not trainer.compiled
        if announce:
            print("compiling the training chunk...", end=" ", flush=True)
        compile_seconds = trainer.compile(states)
        if announce:
            print(f"{compile_seconds:.1f} s", flush=True)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        # initial= keeps restored episodes out of the rate, so a resumed run's ETA is honest.
        bar = tqdm(total=total_episodes, initial=int(np.minimum(episodes_now, cfg.episodes).sum()),
                   unit="ep", desc="training", dynamic_ncols=True, bar_format=BAR_FORMAT)
    start = time.perf_counter()
    chunks = chunks_done
    stop = _StopRequest()
    last_steps, last_seconds, last_filling = None, None, None
    learning = [0, 0.0]  # env steps and seconds of the chunks that learned: the rate the time left is paid at
    total_before = start_steps

    def save():
        checkpoint.save(checkpoint_path, states, {**(meta or {}), "chunks": chunks,
                                                  "wall_seconds": wall_seconds_before + time.perf_counter() - start})
        if on_checkpoint is not None:
            on_checkpoint(states)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while agree is not None or not trainer.all_done(states):
            if agree is not None:
                verdict = agree(states, stop.requested)
                if chunks == chunks_done:  # the first agreement waits for the others' compilation: not training
                    start = time.perf_counter()
                if verdict == "done":
                    break
                if verdict == "stop":
                    _check_failed(states, labels)  # a diverged state is never checkpointed
                    stop.requested = True
            if stop.requested:
                if checkpoint_path is not None:
                    save()
                raise TrainingInterrupted(states, chunks)
            if max_chunks is not None and chunks - chunks_done >= max_chunks:
                break
            if agree is not None and trainer.all_done(states):
                continue  # this process's runs are done: it waits for the others at the next agreement
            # Buffers only grow within a call: once every run has filled, no chunk needs to look again.
            fill_left = _fill_left(trainer, states) if chunk_seconds and last_filling is not False else 0
            steps = next_chunk_steps(cfg.chunk_steps, chunk_seconds, last_steps, last_seconds, fill_left,
                                     same_phase=(fill_left > 0) == last_filling)
            tic = time.perf_counter()
            states = trainer.chunk(states, steps)
            episodes = np.asarray(states.episode)  # host sync
            last_steps, last_seconds, last_filling = steps, time.perf_counter() - tic, fill_left > 0
            if bar is not None:
                total_now = int(np.asarray(states.total_steps).sum())
                if not last_filling:
                    learning[0] += total_now - total_before
                    learning[1] += last_seconds
                total_before = total_now
            chunks += 1
            if agree is None:
                _check_failed(states, labels)
            elif np.asarray(states.failed).any():
                continue  # told to every process at the next agreement, and never checkpointed
            if bar is not None:
                done = int(np.minimum(episodes, cfg.episodes).sum())
                bar.update(done - bar.n)
                # Steps the runs really took since training began here (a finished run takes none), over
                # training time: summary.json's rate, so the bar and the final line agree.
                stepped = total_before - start_steps
                rate = stepped / max(time.perf_counter() - start, 1e-9)
                eta = eta_text(steps_left(states, cfg.episodes, cfg.max_episode_steps),
                               learning[0] / learning[1] if learning[1] else rate)
                bar.set_postfix_str(f"min ep {int(episodes.min())}/{cfg.episodes}, {rate:,.0f} env steps/s"
                                    + (f", {eta}" if eta else ""))
            if on_chunk is not None:
                on_chunk(states, chunks)
            if checkpoint_path is not None and passes_checkpoint_mark(episodes_now, episodes, cfg.episodes,
                                                                      checkpoint_every):
                save()
            episodes_now = episodes
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if bar is not None:
            bar.close()
    if checkpoint_path is not None:
        save()
    steps = int(np.asarray(states.total_steps).sum()) - start_steps
    wall = time.perf_counter() - start
    return FitResult(states=states, wall_seconds=wall, env_steps=steps, chunks=chunks,
                     total_wall_seconds=wall_seconds_before + wall, compile_seconds=compile_seconds)
