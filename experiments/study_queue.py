"""The study's trainings (issues 11 and 12) as one shared queue: each core trains the next run nobody is training.

    nohup python experiments/study_queue.py --core 0 --runs /work/runs >> logs/queue0.log 2>&1 &
    nohup python experiments/study_queue.py --core 1 --runs /work/runs >> logs/queue1.log 2>&1 &
    pkill -INT -f study_queue.py       # before a session ends: the running train.py checkpoints, the queue stops

``QUEUE`` is the study's plan, in order of priority. A queue process takes the first run that has not
finished (no summary.json, neither in its directory nor in its published folder under docs/) and that no
live process is training (train.py holds a lock in its run directory, released however it ends),
trains it, and takes the next, until none is left; so the cores stay busy however long each run takes.
A run directory that holds a config.json is resumed, any other is started with the command written
here. Every run trains in a process started on its core alone with
single-threaded XLA (what ``taskset -c K python train.py`` does), so XLA compiles it for one core, and a
resume, on either core, computes the same bits as an uninterrupted run (benchmarks/RESULTS.md, "Why
workers fall short of the floor"). Most runs created here vmap their runs in groups of 2, the fastest on one
core ("What the run group costs on one core"); remedy-path and remedy-frame vmap their 5 seeds together.
``--dry-run`` prints what this core would train next.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.experiment.cli import BUSY_EXIT_CODE  # noqa: E402
from jaxnav.experiment.run import SUMMARY_FILE, training_elsewhere  # noqa: E402

ONE_CORE = ["--workers", "1", "--no-progress", "--checkpoint-every", "25"]
FAITHFUL = ["--rewards", "RFAC,RFWAC", "--seeds", "0,1,2,3,4"]  # SPEC defaults, 5 seeds (issue 12, item 1)
CHOICE = ["--rewards", "RFAC,RFWAC", "--run-group", "2"]  # RFAC and RFWAC, seeds 0 and 1 (issue 12, item 2)

@dataclass(frozen=True)
class Queued:
    """One planned training: its run directory's name, train.py's creation flags, and the folder (relative
    to the repository) that publish_run.py fills with its outputs once it has finished. ``extends`` names a
    queued run that this one continues for more episodes (``train.py --extend``): it waits until that run
    has finished in the runs folder."""

    name: str
    creation: tuple[str, ...]
    published: str
    extends: str = ""


def one_seed(run: str, published: str, seed: int, *creation: str) -> Queued:
    """One seed of a remedy command in a directory of its own: ``<run>-s<seed>``, published as
    ``docs/remedy/<published>-s<seed>``."""
    return Queued(f"{run}-s{seed}", (*creation, "--seeds", f"{seed},", "--run-group", "1"), f"docs/remedy/{published}-s{seed}")


def path_random(seed: int) -> Queued:
    """One seed of the shaped-path-random preset."""
    return one_seed("remedy-random", "shaped-path-random", seed, "--preset", "shaped-path-random")


def path_hint(seed: int) -> Queued:
    """One seed of the shaped-path-hint preset (seed 0 is screen-pathhint)."""
    return one_seed("remedy-hint", "shaped-path-hint", seed, "--preset", "shaped-path-hint")


def hint_long(seed: int) -> Queued:
    """One seed of the shaped-path-hint-long preset (2000 episodes; seed 1 is screen-hint-long; seed 0's run
    was created as shaped-path-hint with --episodes 2000, the same config)."""
    return one_seed("remedy-hint-long", "shaped-path-hint-long", seed, "--preset", "shaped-path-hint-long")


def margin_long(seed: int) -> Queued:
    """One seed of the shaped-path-hint-long-margin preset (seed 1 is screen-hint-margin-long; seeds 0 and 2
    were created as shaped-path-hint-long with --path-margin 0.5, the same config)."""
    return one_seed("remedy-margin-long", "shaped-path-hint-long-margin", seed, "--preset", "shaped-path-hint-long-margin")


def margin_first_half(seed: int) -> Queued:
    """The first 1000 episodes of one seed of shaped-path-hint-long-margin, which its 2000-episode run repeats
    row for row (seed 1 is screen-hint-margin): what the preset reaches within 1000 episodes."""
    return one_seed("remedy-margin", "shaped-path-hint-long-margin-1000", seed, "--preset", "shaped-path-hint-long-margin",
                    "--episodes", "1000")


def margin_extended(seed: int) -> Queued:
    """:func:`margin_first_half`'s run continued to 2000 episodes (train.py --extend): the bits of one seed of
    shaped-path-hint-long-margin, published as that preset's seed."""
    return Queued(f"remedy-margin-long-s{seed}", ("--episodes", "2000"), f"docs/remedy/shaped-path-hint-long-margin-s{seed}",
                  extends=margin_first_half(seed).name)


def step_margin_first_half(seed: int) -> Queued:
    """The first 1000 episodes of one seed of shaped-path-hint-long-margin with the reward PATHSTEP (seed 1's
    2000 are screen-step-margin-long), as a run of its own: issue 11's "within 1000 episodes" is measured
    on the run that then continues to 2000."""
    return one_seed("screen-step-margin", "screen-step-margin-1000", seed, "--preset", "shaped-path-hint-long-margin",
                    "--rewards", "PATHSTEP", "--episodes", "1000")


def step_margin_extended(seed: int) -> Queued:
    """:func:`step_margin_first_half`'s run continued to 2000 episodes: the bits of one 2000-episode run."""
    first = step_margin_first_half(seed)
    return Queued(f"screen-step-margin-long-s{seed}", ("--episodes", "2000"), f"docs/remedy/screen-step-margin-long-s{seed}",
                  extends=first.name)


def margin_3000(seed: int, source: str = "") -> Queued:
    """One seed of shaped-path-hint-long-margin continued from 2000 to 3000 episodes (train.py --extend) from
    its 2000-episode run (``source``; default ``remedy-margin-long-s<seed>``)."""
    return Queued(f"remedy-margin-3000-s{seed}", ("--episodes", "3000"),
                  f"docs/remedy/shaped-path-hint-long-margin-3000-s{seed}",
                  extends=source or f"remedy-margin-long-s{seed}")


def choice(name: str, seed: int, *flags: str) -> Queued:
    """One seed of an open choice (RFAC and RFWAC, issue 12 item 2), in a directory of its own."""
    return Queued(f"choice-{name}-s{seed}", (*CHOICE, "--seeds", f"{seed},", *flags), f"docs/study/choice-{name}-s{seed}")


def choice_run(name: str, seed: int, reward: str, *flags: str) -> Queued:
    """One run (one reward, one seed) of an open choice, in a directory of its own."""
    return Queued(f"choice-{name}-s{seed}-{reward}", ("--rewards", reward, "--run-group", "1", "--seeds", f"{seed},", *flags),
                  f"docs/study/choice-{name}-s{seed}-{reward}")


QUEUE = [
    # The faithful RFAC/RFWAC study finished in session 7 (published in docs/study/faithful), so it is not
    # queued. Session 8 found /work/runs gone with a new machine, and with it every unfinished run, so the
    # runs are split into directories that each finish within one session's ~2.5 h of a core, and a run
    # whose finished outputs are published is not trained again on a new machine.
    # shaped-frame with progress along the obstacle-free path: shaped-frame reached the target from 2 of
    # 120 random starts whose straight line to it is blocked (experiments/start_failures.py).
    Queued("remedy-path", ("--preset", "shaped-path", "--run-group", "5"), "docs/remedy/shaped-path"),
    # RFWSR/RFWSRAC where the bonus fired in their RFAC/RFWAC twin, so they cannot be derived (issue 12).
    Queued("faithful-s3", ("--rewards", "RFWSR,RFWSRAC", "--seeds", "3,", "--run-group", "2"), "docs/study/faithful-s3"),
    # A one-seed screen of shaped-path with every training episode from a random start (p = 1, not 0.5):
    # at 433-529 episodes shaped-frame's policies never came within 2 m of the target from 29-32 of 50
    # random starts (experiments/approach.py). One run finishes 1000 episodes in under an hour.
    Queued("screen-path-p1", ("--preset", "shaped-path", "--seeds", "1", "--random-start-prob", "1", "--run-group", "1"),
           "docs/remedy/screen-path-p1"),
    Queued("faithful-s4", ("--rewards", "RFWSR,RFWSRAC", "--seeds", "4,", "--run-group", "2"), "docs/study/faithful-s4"),
    # The open choices. A third of the updates makes choice-episode's 4 runs about as cheap as 2 others, so
    # it is one directory; the other two train a seed per directory (~1.5 h of a busy core each), and
    # experiments/combine_published.py joins the seeds of their published evaluations.
    Queued("choice-episode", (*CHOICE, "--seeds", "2", "--update-schedule", "episode"), "docs/study/choice-episode"),
    # shaped-path-random's other four seeds, one per directory (a single run is the fastest per env step on
    # one core: ~110 env steps/s against ~90 for 5 vmapped); the screen above is its seed 0 (the same task:
    # shaped-path with --random-start-prob 1). Seed 1 comes before the other choices because it finishes
    # in ~45 min, what a core had left of session 9 once faithful-s4 was done.
    path_random(1),
    choice("wrapped", 0, "--theta-error", "wrapped"),
    # Two one-seed screens on shaped-path-random's task, each paired by seed with screen-path-p1 (18 of 50
    # random starts). shaped-path-hint sees the obstacle-free path's length and direction: the best policies
    # reached 10 of 24 random starts whose straight line to the target is blocked, 23 of 26 clear ones.
    # PATHSTEP charges 1 per step: shaped-path's deterministic policies stood still from 4-6 of 50 random
    # starts, which PATH does not charge for (README). Session 10 queued them before the choices' other
    # seeds so that they finish within it (~50 min of a core each; choice-wrapped-s1 needs ~1.8 h).
    Queued("screen-pathhint", ("--preset", "shaped-path-hint", "--seeds", "0,", "--run-group", "1"),
           "docs/remedy/screen-pathhint"),
    Queued("screen-pathstep", ("--preset", "shaped-path-random", "--rewards", "PATHSTEP", "--seeds", "0,",
                               "--run-group", "1"), "docs/remedy/screen-pathstep"),
    # shaped-path-hint's other seeds: at 626 episodes its screen had ended 143 training episodes on the
    # target (49 of the last 100), where screen-path-p1 had 7 by episode 400 (session 10).
    *map(path_hint, (1, 2)),
    choice("wrapped", 1, "--theta-error", "wrapped"),
    choice("empty", 0, "--map", "empty"),
    # Seed 1 of the empty map trains a run per directory: one run on a core steps about as fast as two
    # vmapped (90-113 against 92-103 env steps/s, summary.json of the runs so far), so the two cores share
    # the seed and it finishes in ~50 min instead of ~1.6 h (session 11).
    *(choice_run("empty", 1, reward, "--map", "empty") for reward in ("RFAC", "RFWAC")),
    *map(path_hint, (3, 4)),
    # Two one-seed screens on shaped-path-hint, each paired with its seed 1 (41 of 50 random starts, every
    # failure a start whose obstacle-free path is 20 m or longer; experiments/start_failures.py). Its
    # training episodes on the target still rose at 1000 (69 of episodes 801-900, 82 of 901-1000), so one
    # trains 2000 episodes, whose first 1000 repeat remedy-hint-s1's bit for bit on a one-core process
    # (tests/test_sac.py: a longer run repeats the shorter one first); the other discounts less (gamma 0.995: the bonus 250 steps away is worth 0.29
    # of itself, against 0.08 at 0.99), as a far start's bonus comes late (session 11).
    Queued("screen-hint-long", ("--preset", "shaped-path-hint", "--seeds", "1,", "--run-group", "1", "--episodes", "2000"),
           "docs/remedy/screen-hint-long"),
    Queued("screen-hint-gamma", ("--preset", "shaped-path-hint", "--seeds", "1,", "--run-group", "1", "--gamma", "0.995"),
           "docs/remedy/screen-hint-gamma"),
    # shaped-path-hint for 2000 episodes on its other seeds: screen-hint-long (seed 1) reached 168 of 200
    # random starts at 2000 episodes against 147 at 1000, the controller 169 (experiments/approach.py;
    # session 12). Each repeats its seed's 1000-episode run first.
    hint_long(0),
    # Both: the margin removed 12 of seed 1's 13 crashes on the way from 200 random starts at 1000 episodes
    # and 2000 episodes left those 13 (screen-hint-margin, screen-hint-long; session 12).
    Queued("screen-hint-margin-long", ("--preset", "shaped-path-hint", "--seeds", "1,", "--run-group", "1",
                                       "--path-margin", "0.5", "--episodes", "2000"), "docs/remedy/screen-hint-margin-long"),
    hint_long(2),
    # The margin on the long preset's other seeds, paired with theirs: seed 1 with both reached 169 of 200
    # random starts, the controller's count, with no crash on the way (session 12). All four come before
    # the long preset's seeds 3 and 4, since whether the combination beats the controller over seeds is
    # what issue 11's second target asks (session 13).
    *(margin_long(seed) for seed in (0, 2)),
    # PATHSTEP with both, paired with screen-hint-margin-long: 23 of that policy's 31 failures from 200
    # random starts came into the 0.5 m box too late for the final turn, and a cost per step is what pays
    # for arriving sooner (PATH does not); on shaped-path-random's task PATHSTEP reached 26 of 50 random
    # starts, PATH 18 (screen-pathstep, screen-path-p1; session 13).
    Queued("screen-step-margin-long", ("--preset", "shaped-path-hint-long", "--rewards", "PATHSTEP", "--seeds", "1,",
                                       "--run-group", "1", "--path-margin", "0.5"), "docs/remedy/screen-step-margin-long"),
    *(margin_long(seed) for seed in (3, 4)),
    # PATHSTEP on the other seeds, paired with theirs: on seed 1 it reached 882 of 1000 random starts against
    # PATH's 866 (the controller 855), and seed 2, where PATH with the margin fell to 817, comes first
    # (session 13).
    # Each trains its first 1000 episodes as a run of its own, published as the preset's 1000-episode seed,
    # and then continues it to 2000 (train.py --extend, the bits of one 2000-episode run), so one
    # training answers both of issue 11's targets (session 14).
    *(step_margin_first_half(seed) for seed in (2, 0)),
    *(step_margin_extended(seed) for seed in (2, 0)),
    # The margin preset's weakest seeds trained on to 3000 episodes: from 1000 to 2000 every seed of
    # shaped-path-hint gained 21-25 of 200 random starts, and seeds 4 and 2 reached 760 and 817 of 1000
    # at 2000, the controller 855 (session 14).
    *(margin_3000(seed) for seed in (4, 2)),
    # PATHSTEP's seeds 3 and 4 are not trained: over seeds 0-2 it reached 2542 of 3000 random starts, PATH
    # 2596 (session 14). The margin preset's other seeds follow its seeds 4 and 2 to 3000 episodes.
    *(margin_3000(seed) for seed in (3, 0)),
    margin_3000(1, "screen-hint-margin-long"),
    # Issue 11's first target asks for the paper start within 1000 episodes; the runs above are evaluated
    # at 2000, so the preset's seeds are trained to 1000 as well (session 13).
    *(margin_first_half(seed) for seed in (0, 2, 3, 4)),
    # The remedy (shaped-path-hint-long-margin-3000) on five more seeds, each trained to 1000 episodes and then
    # continued to 2000 and 3000 (train.py --extend), every stage published: its five seeds reach 87.2 % of
    # 1000 random starts against the controller's 85.5 %, seeds 2 and 4 just below it (session 15).
    *(stage for seed in range(5, 10) for stage in (margin_first_half(seed), margin_extended(seed), margin_3000(seed))),
    *(hint_long(seed) for seed in (3, 4)),
    # A screen of the path field's safety margin (--path-margin 0.5: the path keeps 1 m from obstacles),
    # paired with shaped-path-hint seed 1: from 200 random starts seed 1 collided 13 times, mostly rounding
    # the wall ends east of the target, and 5 times reading a margin-0.25 field's hint without retraining
    # (session 12).
    Queued("screen-hint-margin", ("--preset", "shaped-path-hint", "--seeds", "1,", "--run-group", "1",
                                  "--path-margin", "0.5"), "docs/remedy/screen-hint-margin"),
    # PATHSTEP (PATH - 1 per step) with the hint, paired with seed 1 too: 16 of seed 1's 200 episodes from
    # random starts ran out of time without coming within 2 m (6 having driven under 3 m), which PATH does
    # not charge for; on shaped-path-random's task PATHSTEP reached 26 of 50 (screen-pathstep, seed 0).
    Queued("screen-hint-step", ("--preset", "shaped-path-hint", "--rewards", "PATHSTEP", "--seeds", "1,",
                                "--run-group", "1"), "docs/remedy/screen-hint-step"),
    *map(path_random, (2, 3, 4)),
    # shaped-frame again: its 5-seed run (snapshot at episodes 433-529 in docs/remedy/shaped-frame) was
    # lost with the session-7 machine at episodes 664-826.
    Queued("remedy-frame", ("--preset", "shaped-frame", "--run-group", "5"), "docs/remedy/shaped-frame"),
]


def train_args(item: Queued, runs: Path) -> list[str]:
    """train.py's arguments for one queued run: resume where a config.json exists, else the creation command."""
    out = runs / item.name
    if (out / "config.json").exists():
        return ["--out", str(out), "--resume", *ONE_CORE[:3]]
    extend = ["--extend", str(runs / item.extends)] if item.extends else []
    return ["--out", str(out), *extend, *item.creation, *ONE_CORE]


def finished(item: Queued, runs: Path, repo: Path = REPO) -> bool:
    """Whether the run has finished here (summary.json in its directory) or was published finished."""
    return (runs / item.name / SUMMARY_FILE).exists() or (repo / item.published / SUMMARY_FILE).exists()


def pending(runs: Path, repo: Path = REPO) -> list[tuple[str, list[str]]]:
    """(name, train.py arguments) of every queued run not finished and not being trained now, in order; a run
    that extends another waits until that one has finished here (its checkpoint is where it starts)."""
    return [(item.name, train_args(item, runs)) for item in QUEUE
            if not finished(item, runs, repo) and not training_elsewhere(runs / item.name)
            and (not item.extends or (runs / item.extends / SUMMARY_FILE).exists())]


def main(argv=None) -> int:
    """Train queued runs on one core until none is left; stop at a run that does not finish (Ctrl-C, an error)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--core", type=int, required=True, help="the core this queue's trainings run on")
    parser.add_argument("--runs", type=Path, default=REPO / "runs", help="folder of the run directories (default runs/)")
    parser.add_argument("--dry-run", action="store_true", help="print the next command, run nothing")
    args = parser.parse_args(argv)
    from jaxnav.experiment.workers import SINGLE_THREAD_XLA

    if args.core not in os.sched_getaffinity(0):
        parser.error(f"core {args.core} is not usable here (usable: {sorted(os.sched_getaffinity(0))})")
    env = dict(os.environ, XLA_FLAGS=SINGLE_THREAD_XLA)
    from jaxnav.experiment.workers import started_on_core

    running = {"proc": None, "stop": False}

    def forward(signum, _frame):
        """Ctrl-C or SIGTERM: the running train.py finishes its chunk and checkpoints; no next run starts."""
        running["stop"] = True
        if running["proc"] is not None and running["proc"].poll() is None:
            running["proc"].send_signal(signal.SIGINT)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, forward)
    tried = set()
    while not running["stop"]:
        todo = [(name, a) for name, a in pending(args.runs) if name not in tried]
        if not todo:
            print(f"study_queue core {args.core}: nothing left to train", flush=True)
            break
        name, command_args = todo[0]
        tried.add(name)
        print(f"study_queue core {args.core}: {name}: taskset -c {args.core} python train.py "
              f"{' '.join(command_args)}", flush=True)
        if args.dry_run or running["stop"]:
            break
        cmd = started_on_core(args.core, [str(REPO / "train.py"), *command_args])
        running["proc"] = subprocess.Popen(cmd, cwd=REPO, env=env, start_new_session=True)
        code = running["proc"].wait()
        if code == BUSY_EXIT_CODE and not running["stop"]:  # another queue took it first
            continue
        if code != 0 or running["stop"]:
            print(f"study_queue core {args.core}: {name} stopped with exit code {code}; the queue stops here "
                  f"(run it again to resume)", flush=True)
            return code or 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
