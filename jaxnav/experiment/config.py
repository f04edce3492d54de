"""Experiment configuration: a dataclass whose field docs become ``--help``, and the presets (SPEC section 7)."""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

import jax

from jaxnav import __version__
from jaxnav.env import SCALAR_RANGES, TABLE6_START, TABLE6_TARGET, EnvParams
from jaxnav.errors import JaxnavError, is_number
from jaxnav.experiment.host import usable_cores
from jaxnav.experiment.study import REWARD_NAMES, STUDY_PRESETS, STUDY_REWARDS
from jaxnav.rewards import PAPER_REWARDS, REWARDS
from jaxnav.sac.train import HYPER_RANGES, SACConfig, SACHyperparams, hyper_problem


def _flag_name(name: str) -> str:
    """A config field as its train.py flag: ``actor_lr`` -> ``--actor-lr``."""
    return "--" + name.replace("_", "-")


def _opt(default, doc: str, **kw):
    """A config field: its default, its --help text and metadata (``parse``, ``choices``, ``free``)."""
    return field(default=default, metadata={"help": doc, **kw})


# How a run directory's twins may differ from it: the same run resumed (--resume) or continued for more
# episodes (--extend), and another run directory of the same task that supplies trained runs (eval.py
# --with). Each field that may differ says how (``_opt(..., free=KIND)``), once, where it is declared; a
# field without a kind is part of the task and must be equal in every twin. Every check below and in
# the run directory (fingerprint, --resume, --extend, the training command, the same-task test) is a
# view of these kinds (``free_fields``).
SESSION = "session"  # where and how one command runs (out, resume, extend, progress): not in what is computed
PROCESSES = "processes"  # how the runs are split over processes (workers, worker): the results never depend on it
PINNING = "pinning"  # one_core_workers: not in the fingerprint, but several workers compute other bits with it
NAME = "name"  # preset: where the values came from; the values are what count
LENGTH = "length"  # episodes: an extension trains the same runs for more
RUNS = "runs"  # rewards, seeds: which runs of the task a directory holds
SCHEDULE = "schedule"  # run_group, checkpoint_every, chunk_steps: how the runs were scheduled

# config.json's format, a top-level key beside the fields (not a field: outside the fingerprint, so run
# directories written before it keep theirs; a file without it is version 1). A version that adds fields
# bumps it, so an older jaxnav names the version instead of calling the file corrupt.
FORMAT_KEY = "format"
CONFIG_FORMAT_NAME = "jaxnav-config"
CONFIG_VERSION = 2  # 2 added chunk_seconds and the jax.distributed fields, and retired worker
CONFIG_FORMAT = f"{CONFIG_FORMAT_NAME}/{CONFIG_VERSION}"

# Fields of older versions that config.json files may still hold, read and fingerprinted as if absent: worker
# (--worker k/n, whose job a jax.distributed job's processes do now; it never changed what is computed).
RETIRED_FIELDS = frozenset({"worker"})

# The fields that count or space things out: each must be a positive integer.
COUNT_FIELDS = ("episodes", "max_steps", "batch_size", "buffer_size", "max_minibatches", "chunk_steps",
                "checkpoint_every")


class NewerConfigError(JaxnavError):
    """A config.json of a newer format, or with fields this version of jaxnav does not know."""


# Parsers of the fields that are lists on the command line. Each takes the text a user types (or what
# config.json holds: that text in files written before December 2026, a JSON list after) and returns
# the typed value; ExperimentConfig applies them once, when it is made, so code reads typed fields.


def _items(value) -> list:
    """The items of a sequence as given, or of comma-separated text, each stripped (empty ones kept)."""
    if isinstance(value, (list, tuple)):
        return list(value)
    return [s.strip() for s in str(value).split(",")]


def parse_seeds(value, flag: str = "--seeds") -> tuple[int, ...]:
    """Seeds from a count N (seeds 0..N-1), a comma list ('5,' is seed 5 alone) or a sequence of ints."""
    malformed = f"{flag} must be a count or a comma list of integers, got {value!r}"
    if not isinstance(value, (list, tuple)) and "," not in str(value):
        try:
            n = int(str(value).strip())
        except ValueError:
            raise ValueError(malformed) from None
        if n < 1:
            raise ValueError(f"{flag} must be at least 1, got {n}")
        return tuple(range(n))
    items = _items(value) if isinstance(value, (list, tuple)) else [s for s in _items(value) if s]  # '5,' is seed 5
    try:
        out = tuple(int(s) for s in items)
    except (TypeError, ValueError):
        raise ValueError(malformed) from None
    if not out:
        raise ValueError(f"{flag} must name at least one seed, got {value!r}")
    return out


def parse_rewards(value, flag: str = "--rewards") -> tuple[str, ...]:
    """Reward variants from a comma list or a sequence of names, validated against the reward table."""
    names = tuple(str(r).strip() for r in _items(value) if str(r).strip())
    unknown = [r for r in names if r not in REWARD_NAMES]
    if unknown or not names:
        raise ValueError(f"unknown reward variant(s) {unknown or [value]}; choose from {', '.join(REWARDS)} "
                         f"(or a screen of the remedy's search: {', '.join(STUDY_REWARDS)})")
    twice = sorted({r for r in names if names.count(r) > 1})
    if twice:
        raise ValueError(f"{flag} lists {', '.join(twice)} more than once")
    return names


def parse_pose(value, flag: str) -> tuple[float, float, float]:
    """A pose x,y,theta from its text or a sequence of three numbers."""
    try:
        pose = tuple(float(v) for v in _items(value))
    except (TypeError, ValueError):
        pose = ()
    if len(pose) != 3 or not all(np.isfinite(pose)):
        raise ValueError(f"{flag} must be x,y,theta (three numbers), got {value!r}")
    return pose


def parse_widths(value, flag: str = "--hidden") -> tuple[int, ...]:
    """Hidden layer widths from a comma list or a sequence of positive ints."""
    try:
        widths = tuple(int(v) for v in _items(value))
    except (TypeError, ValueError):
        raise ValueError(f"{flag} must be comma-separated integers, got {value!r}") from None
    if not widths or min(widths) < 1:
        raise ValueError(f"{flag} must be positive integers, got {value!r}")
    return widths


def format_value(name: str, value) -> str:
    """Field ``name``'s value as it is typed on the command line (one seed keeps its comma: '5,' is seed 5,
    '5' five seeds)."""
    if isinstance(value, tuple):
        return ",".join(f"{v}" for v in value) + ("," if name == "seeds" and len(value) == 1 else "")
    return str(value)


def command_flag(name: str, value) -> str:
    """Field ``name`` set to ``value`` as a train.py flag: ``--name value``, or ``--name`` / ``--no-name``
    for a switch."""
    flag = name.replace("_", "-")
    if isinstance(value, bool):
        return f"--{flag}" if value else f"--no-{flag}"
    return f"--{flag} {format_value(name, value)}"


# Each default is declared once, where it is used: the trainer's shapes (SACConfig), its traced scalars
# (SACHyperparams) and the task (EnvParams); the experiment config adds the command line and the docs.
_SAC, _HYPER = SACConfig(), SACHyperparams()
_ENV = {name: f.default for name, f in EnvParams.__dataclass_fields__.items()}


# What each preset is for, one line each (the --preset help); PRESETS below holds their values.
PRESET_DOCS: dict[str, str] = {
    "paper": "4 rewards x 1 seed x 1000 episodes",
    "paper-stats": "10 seeds",
    "remedy": "a policy that navigates, not the paper's: PATH reward, forward-only, random starts, 5 seeds "
              "x 3000 episodes",
    "remedy-time": "the remedy's task under PATHTIME: the PATH reward plus the task's minimum time to the "
                   "target pose as a potential, 5 seeds x 3000 episodes",
    "smoke": "the whole pipeline in about a minute",
}

@dataclass
class ExperimentConfig:
    """Everything needed to rerun an experiment; ``config.json`` in a run directory is this, resolved."""

    preset: str = _opt("paper", "preset to start from: " + ", ".join(f"{k} ({v})" for k, v in PRESET_DOCS.items())
                       + "; the remedy's screens (" + ", ".join(STUDY_PRESETS) + ") are jaxnav.experiment.study's",
                       free=NAME)
    episodes: int = _opt(_SAC.episodes, "episodes per run (SPEC 7)", free=LENGTH)
    seeds: tuple[int, ...] = _opt((0,), "seeds: a count N (seeds 0..N-1) or a comma list such as 3,7 ('5,' is seed "
                                        "5 alone)", parse=parse_seeds, free=RUNS)
    rewards: tuple[str, ...] = _opt(PAPER_REWARDS, "comma list of reward variants (Table 2; "
                                    + ", ".join(r for r in REWARDS if r not in PAPER_REWARDS)
                                    + " are the remedies', not the paper's)", parse=parse_rewards, free=RUNS)
    map: str = _opt("paper", "map name (paper, empty) or a .yaml/.png/.pgm/.txt map file")
    resolution: float = _opt(0.1, "cell size in metres of a named, ASCII or image map (a map_server YAML sets its own)")
    start: tuple[float, float, float] = _opt(TABLE6_START, "start pose x,y,theta (Table 6)",
                                             parse=parse_pose)
    target: tuple[float, float, float] = _opt(TABLE6_TARGET, "target pose x,y,theta (Table 6)",
                                              parse=parse_pose)
    max_steps: int = _opt(_ENV["max_steps"], "episode maximum step (Table 5)")
    dt: float = _opt(_ENV["dt"], "sample time in seconds (Table 5)")
    lidar_range: float = _opt(_ENV["lidar_range"], "lidar maximum range in metres (MATLAB rangeSensor default)")
    theta_error: str = _opt("paper", "theta error rule: paper (Table 1, quirks kept) or wrapped",
                            choices=("paper", "wrapped"))
    integrator: str = _opt("exact", "unicycle integration: exact (closed-form arc) or euler",
                           choices=("exact", "euler"))
    max_wheel_speed: float = _opt(_ENV["max_wheel_speed"], "wheel speed limit in rad/s (Table 7: unlimited)")
    random_start_prob: float = _opt(_ENV["random_start_prob"], "probability that a training episode starts at a "
                                    "random collision-free pose instead of --start (not the paper's: 0)")
    min_linear_velocity: float = _opt(_ENV["min_linear_velocity"], "lowest linear velocity in m/s, in [-1, 0]; the "
                                      "action [-1, 1] maps linearly onto [this, 1]: -1 is Eq. 8 (the robot may "
                                      "reverse), 0 drives forwards only (not the paper's)")
    target_frame: bool = _opt(False, "append the target in the robot's frame to the observation: distance, cos/sin of "
                              "its bearing, heading difference and its cos/sin (6 values; not the paper's)")
    path_hint: bool = _opt(False, "append the obstacle-free path to the target to the observation: its length and "
                           "the cos/sin of its direction from the heading (3 values; not the paper's)")
    path_margin: float = _opt(_ENV["path_margin"], "metres beyond the collision distance that the obstacle-free "
                              "path (the PATH reward's field and --path-hint) keeps from obstacles (not the paper's)")
    hidden: tuple[int, ...] = _opt(tuple(_SAC.hidden), "hidden layer widths of actor and critics (Figures 3, 4)",
                                   parse=parse_widths)
    batch_size: int = _opt(_SAC.batch_size, "minibatch size (Table 5)")
    buffer_size: int = _opt(_SAC.buffer_size, "replay buffer size (Table 5); capped at episodes x max steps")
    actor_lr: float = _opt(_HYPER.actor_lr, "actor learning rate (Table 5)")
    critic_lr: float = _opt(_HYPER.critic_lr, "critic learning rate (Table 5)")
    alpha_lr: float = _opt(_HYPER.alpha_lr, "entropy weight learning rate (MATLAB EntropyWeightOptions)")
    gamma: float = _opt(_HYPER.gamma, "discount factor (Table 5)")
    tau: float = _opt(_HYPER.tau, "target smooth factor (Table 5)")
    initial_alpha: float = _opt(_HYPER.initial_alpha, "initial entropy weight (MATLAB default)")
    target_entropy: float = _opt(_HYPER.target_entropy, "target entropy (-action dims, MATLAB default)")
    update_schedule: str = _opt(_SAC.update_schedule, "step: one gradient step per env step (MATLAB R2021-22); "
                                "episode: up to --max-minibatches steps at each episode end (MATLAB R2023)",
                                choices=("step", "episode"))
    max_minibatches: int = _opt(_SAC.max_minibatches,
                                "gradient steps at each episode end under --update-schedule episode")
    demo_starts: int = _opt(0, "demonstrations in every run's replay: the time-to-go planner's episodes (it knows "
                               "the map) from this many training starts, replayed under the run's reward (not the "
                               "paper's; 0: none)")
    demo_batch: int = _opt(_SAC.demo_batch, "transitions of each minibatch drawn from the demonstrations, the rest "
                                            "from the run's own buffer (RLPD: half the batch)")
    chunk_steps: int = _opt(_SAC.chunk_steps, "env steps per compiled chunk between progress updates", free=SCHEDULE)
    chunk_seconds: float = _opt(30.0, "the most seconds one training chunk should take: chunks run fewer than "
                                      "--chunk-steps steps to fit, so a stop (Ctrl-C) or a progress update comes "
                                      "within about that whatever the number of runs; 0: every chunk --chunk-steps",
                                free=SESSION)
    checkpoint_every: int = _opt(50, "write a checkpoint every N episodes (of the most advanced run still training)",
                                 free=SCHEDULE)
    run_group: int = _opt(-1, "runs vmapped together (a run's float results depend on its group's size, never on "
                              "--workers); -1: decided when the run is created, recorded in config.json (on a CPU, "
                              "runs / cores when that leaves groups of 2 or more; on an accelerator 0 = all runs)",
                         free=SCHEDULE)
    workers: str = _opt("auto", "training processes, each on its own core with single-threaded XLA, splitting the "
                                "runs (auto: one per usable core on a CPU, one on an accelerator); results do not "
                                "depend on it unless --one-core-workers", free=PROCESSES)
    one_core_workers: bool = _opt(False, "start each --workers process already pinned to its core, so XLA compiles "
                                         "for one core: faster (benchmarks/RESULTS.md), but float results then equal "
                                         "those of a one-core process, not those of one process on every core",
                                   free=PINNING)
    oversubscribe: bool = _opt(False, "allow --workers above the usable cores on a CPU (the workers then share "
                                      "cores, each slower)", free=PROCESSES)
    distributed: bool = _opt(False, "be one process of a jax.distributed job whose coordinator, size and process "
                                    "ids the cluster provides (SLURM, Open MPI, ...: jax.distributed.initialize() "
                                    "detects them); each process trains its share of the runs (docs/cluster.md)",
                             free=PROCESSES)
    coordinator: str = _opt("", "HOST:PORT of process 0 of a jax.distributed job started by hand, with "
                                "--num-processes and --process-id (docs/cluster.md)", free=PROCESSES)
    num_processes: int = _opt(0, "processes of the jax.distributed job (with --coordinator; 0: not one)",
                              free=PROCESSES)
    process_id: int = _opt(-1, "this process's id in the jax.distributed job, 0 to --num-processes - 1 (with "
                               "--coordinator; -1: not one)", free=PROCESSES)
    out: str = _opt("", "run directory", free=SESSION)
    resume: bool = _opt(False, "continue the run directory's last checkpoint instead of refusing to overwrite it",
                        free=SESSION)
    extend: str = _opt("", "a run directory to train on for more --episodes, into a new --out (it stays as it is): "
                           "the bits of a run trained that long from the start", free=SESSION)
    progress: bool = _opt(True, "show a progress bar", free=SESSION)
    evaluate: bool = _opt(True, "when training ends, evaluate as eval.py does: table8.md, results.json, the figures "
                                "and evaluation.gif into the run directory", free=SESSION)

    def __setattr__(self, name, value):
        # The one place the list-valued fields are parsed, on every assignment (the generated __init__
        # included): from the command line's text, config.json's text or list, or a caller's sequence.
        parse = _PARSERS.get(name)
        super().__setattr__(name, value if parse is None else parse(value, "--" + name.replace("_", "-")))

    @property
    def num_runs(self) -> int:
        """Reward variants x seeds."""
        return len(self.seeds) * len(self.rewards)

    def validate(self) -> None:
        """Raise ValueError naming the first field that cannot be used (parsed lists, ranges)."""
        for name in ("random_start_prob", "min_linear_velocity", "path_margin"):
            low, high, _ = SCALAR_RANGES[name]
            if not low <= getattr(self, name) <= high:
                raise ValueError(f"--{name.replace('_', '-')} must be in [{low:g}, {high:g}], "
                                 f"got {getattr(self, name)}")
        if not (is_number(self.chunk_seconds, "iuf") and np.isfinite(self.chunk_seconds) and self.chunk_seconds >= 0):
            raise JaxnavError(f"--chunk-seconds must be a number >= 0 (0: fixed chunks), got {self.chunk_seconds!r}")
        for name in COUNT_FIELDS:
            value = getattr(self, name)
            if not is_number(value, "iu"):
                raise JaxnavError(f"--{name.replace('_', '-')} must be an integer, got {value!r}")
            if value < 1:
                raise JaxnavError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
        for name in ("demo_starts", "demo_batch"):
            value = getattr(self, name)
            if not is_number(value, "iu") or value < 0:
                raise JaxnavError(f"--{name.replace('_', '-')} must be an integer >= 0, got {value!r}")
        if (self.demo_starts > 0) != (self.demo_batch > 0):
            raise JaxnavError(f"--demo-starts and --demo-batch go together (both 0: no demonstrations), got "
                              f"{self.demo_starts} and {self.demo_batch}")
        problem = hyper_problem({name: getattr(self, name) for name in HYPER_RANGES}, spell=_flag_name)
        if problem:
            raise JaxnavError(problem)
        self._check_workers()
        self._check_processes()
        if self.extend and (self.resume or self.distributed or self.coordinator):
            raise ValueError(f"--extend starts a new run directory from another run, in one process; "
                             f"{'--resume' if self.resume else 'a jax.distributed job'} "
                             f"continues one (after an interruption, continue the new one with --resume)")
        runs = self.num_runs
        if self.run_group < -1 or (self.run_group > 0 and runs % self.run_group):
            raise ValueError(f"--run-group must be -1, 0 or a divisor of the {runs} runs, got {self.run_group}")

    def _check_processes(self) -> None:
        """Refuse an incomplete or inconsistent jax.distributed job (--coordinator, --num-processes, --process-id),
        or one combined with --workers."""
        if self.coordinator and not _is_address(self.coordinator):  # jax.distributed would fail inside, unnamed
            raise JaxnavError(f"--coordinator must be HOST:PORT, the address of process 0 with a port 1-65535 (e.g. "
                              f"10.0.0.1:1234), got {self.coordinator!r}")
        given = [bool(self.coordinator), self.num_processes != 0, self.process_id != -1]
        if any(given) and not all(given) and not self.distributed:
            raise JaxnavError("--coordinator HOST:PORT, --num-processes N and --process-id K go together (or "
                              "--distributed, where the cluster provides them)")
        if self.num_processes < 0 or (self.num_processes and not 0 <= self.process_id < self.num_processes) or (
                self.process_id < -1):
            raise JaxnavError(f"--process-id must be 0 to --num-processes - 1, got --process-id {self.process_id} "
                              f"--num-processes {self.num_processes}")
        if (any(given) or self.distributed) and str(self.workers) not in ("auto", "1"):
            raise JaxnavError("--workers starts the processes of one host; a process of a jax.distributed job "
                              "(--distributed, --coordinator) trains its share itself")

    def _check_workers(self) -> None:
        """Refuse a --workers that is not auto or a positive count, or (on a CPU, unless --oversubscribe) one
        above the usable cores: each worker is meant to own a core."""
        if str(self.workers) == "auto":
            return
        try:
            count = int(str(self.workers))
        except ValueError:
            count = 0
        if count < 1:
            raise JaxnavError(f"--workers must be a positive integer or auto, got {self.workers!r}")
        cores = len(usable_cores())
        if count > cores and not self.oversubscribe and jax.default_backend() == "cpu":
            raise JaxnavError(f"--workers {count} is more than the {cores} usable core{'s' if cores > 1 else ''} "
                              f"here (each worker owns one); use --workers {cores} or auto, or add --oversubscribe "
                              f"to share the cores")

    def to_json(self) -> str:
        """Serialise with the format key (infinite wheel speed as the string 'inf')."""
        data = dataclasses.asdict(self)
        data = {k: (str(v) if isinstance(v, float) and not np.isfinite(v) else v) for k, v in data.items()}
        return json.dumps({FORMAT_KEY: CONFIG_FORMAT, **data}, indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ExperimentConfig":
        """Inverse of ``to_json``; a newer format or unknown keys are a NewerConfigError naming them."""
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("config.json must hold a JSON object")
        for name in RETIRED_FIELDS:
            data.pop(name, None)
        version = config_format_version(data.pop(FORMAT_KEY, CONFIG_FORMAT))
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if version > CONFIG_VERSION or unknown:
            parts = [f"format {CONFIG_FORMAT_NAME}/{version}"] if version > CONFIG_VERSION else []
            parts += [f"field(s) unknown here: {', '.join(unknown)}"] if unknown else []
            raise NewerConfigError(f"config.json has {' and '.join(parts)} (written by a newer jaxnav? this is "
                                   f"jaxnav {__version__}, which reads {CONFIG_FORMAT})")
        for name, value in list(data.items()):
            if known[name].type in ("float", float) and isinstance(value, str):
                data[name] = float(value)
        data.setdefault("run_group", 0)  # run directories from before groups: all runs in one vmap
        return cls(**data)


def _is_address(text) -> bool:
    """Whether ``text`` is HOST:PORT (an IPv6 host in brackets) with a port 1-65535."""
    host, sep, port = str(text).rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    return bool(sep and host and port.isdigit() and 1 <= int(port) <= 65535 and not any(c.isspace() for c in host))


def config_format_version(value) -> int:
    """The version N of a config.json format ``jaxnav-config/N``; ValueError for anything else."""
    prefix = CONFIG_FORMAT_NAME + "/"
    number = value[len(prefix):] if isinstance(value, str) and value.startswith(prefix) else ""
    if not number.isdigit() or int(number) < 1:
        raise ValueError(f"its {FORMAT_KEY} is {value!r}, not {CONFIG_FORMAT_NAME}/N")
    return int(number)


_PARSERS = {f.name: f.metadata["parse"] for f in fields(ExperimentConfig) if "parse" in f.metadata}


def free_fields(*kinds: str) -> frozenset[str]:
    """The config fields declared free in one of ``kinds`` (SESSION, PROCESSES, ...)."""
    return frozenset(f.name for f in fields(ExperimentConfig) if f.metadata.get("free") in kinds)


# The views of that declaration, one per comparison of twins:
# outside the checkpoint fingerprint: how a run is driven and named, not what it computes;
FINGERPRINT_FREE = free_fields(SESSION, PROCESSES, PINNING, NAME)
# a --resume takes these from its command line; the others must equal config.json's where given;
RESUME_TAKES = free_fields(SESSION, PROCESSES)
# an --extend refuses an explicit flag that contradicts its source in any other field;
EXTEND_FREE = FINGERPRINT_FREE | free_fields(LENGTH)
# the train.py command that reproduces a run leaves these out (the preset comes first, as --preset);
COMMAND_OMITS = free_fields(SESSION, NAME)
# a run directory supplying trained runs to another (eval.py --with) may differ in these only.
SAME_TASK_FREE = FINGERPRINT_FREE | free_fields(RUNS, SCHEDULE)

# Presets override the defaults; flags given on the command line override presets.
CORE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "paper-stats": {"seeds": "10"},
    # docs/SPEC.md section 9: the PATH reward, a robot that only drives forwards, seeing the target in its
    # frame and the obstacle-free path's length and direction, every episode from a random start, a path
    # field 0.5 m clear of obstacles, 3000 episodes.
    "remedy": {**STUDY_PRESETS["shaped-path-hint-long-margin"], "episodes": 3000},
    # docs/SPEC.md section 9: the remedy's task with the time-to-go potential added to its reward.
    "remedy-time": {**STUDY_PRESETS["shaped-path-hint-long-margin"], "episodes": 3000, "rewards": "PATHTIME"},
    "smoke": {"episodes": 3, "max_steps": 40, "hidden": "32,32", "batch_size": 16, "chunk_steps": 40,
              "checkpoint_every": 1, "workers": "1", "run_group": 0},
}
# What --preset accepts: the core presets, then the screens of the remedy's search (so their recorded
# commands rerun).
PRESETS: dict[str, dict[str, Any]] = {**CORE_PRESETS, **STUDY_PRESETS}


def _preset_of(argv) -> str:
    """The --preset on a command line (before the full parse, so --help can show that preset's values)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="paper")
    known, _ = pre.parse_known_args(argv)
    return known.preset if known.preset in PRESETS else "paper"


def resolve_run_group(cfg: "ExperimentConfig") -> "ExperimentConfig":
    """A copy of ``cfg`` with ``run_group`` -1 decided for this machine (see the field's help)."""
    if cfg.run_group != -1:
        return cfg
    runs = cfg.num_runs
    group = 0
    if jax.default_backend() == "cpu":
        cores = len(usable_cores())
        split = max(w for w in range(1, runs + 1) if runs % w == 0 and w <= cores and (runs // w >= 2 or w == 1))
        group = runs // split
    return dataclasses.replace(cfg, run_group=group)


def _default_text(name: str, value) -> str:
    if name == "out":
        return "runs/<preset>"
    return "none" if value == "" else format_value(name, value)


class BriefUsageParser(argparse.ArgumentParser):
    """An argument parser whose errors show a one-line usage above the error (``--help`` keeps the whole
    usage), so the line that matters is not lost below a screen of flags."""

    def error(self, message):
        """Print the short usage and the error; exit 2."""
        positionals = [a.metavar or a.dest for a in self._actions if not a.option_strings]
        usage = " ".join([self.prog, *positionals, "[options]"])
        self.exit(2, f"usage: {usage}  (all options: {self.prog} --help)\n{self.prog}: error: {message}\n")


def parse_command_line(argv=None, description: str | None = None, prog: str | None = None,
                       examples: str | None = None) -> tuple[ExperimentConfig, set[str]]:
    """Parse ``train.py`` flags: preset values first, explicit flags on top; also return the explicit flags.
    ``examples`` (text as it is to show) end the ``--help``."""
    preset_defaults = {**{f.name: f.default for f in fields(ExperimentConfig)}, **PRESETS[_preset_of(argv)]}
    epilog = ("Preset values apply first; flags given explicitly override them. Defaults shown are those of\n"
              "the preset on the command line.")
    parser = BriefUsageParser(prog=prog, description=description,
                              epilog=epilog if examples is None else f"{epilog}\n\n{examples}",
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in fields(ExperimentConfig):
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{f.metadata.get('help', '')} (default: {_default_text(f.name, preset_defaults[f.name])})"
        if f.type in ("bool", bool):
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text)
            continue
        kind = {"int": int, "float": float, "str": str}.get(f.type if isinstance(f.type, str) else f.type.__name__, str)
        parser.add_argument(flag, dest=f.name, type=kind, default=None, choices=f.metadata.get("choices"),
                            help=help_text)
    ns = parser.parse_args(argv)
    preset = ns.preset or "paper"
    if preset not in PRESETS:
        parser.error(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    explicit = {k for k, v in vars(ns).items() if v is not None}
    values = dict(PRESETS[preset], preset=preset)
    values.update({k: v for k, v in vars(ns).items() if v is not None})
    try:
        cfg = ExperimentConfig(**values)
        cfg.validate()
    except ValueError as err:
        parser.error(str(err))
    return cfg, explicit


def parse_args(argv=None, description: str | None = None, prog: str | None = None) -> ExperimentConfig:
    """Parse ``train.py`` flags into an ExperimentConfig (see ``parse_command_line``)."""
    return parse_command_line(argv, description, prog)[0]


def training_command(cfg: ExperimentConfig) -> str:
    """The train.py command line that reproduces a run's configuration (non-default fields only)."""
    known = cfg.preset in PRESETS  # a preset this version no longer has: every flag spelled out instead
    base = ExperimentConfig(**PRESETS[cfg.preset]) if known else ExperimentConfig()
    # An extended run (train.py --extend) holds the bits of a straight run with its config, so its command
    # is that run's, not the path of the run it continued (extend is a SESSION field).
    flags = [f"--preset {cfg.preset}"] if known and cfg.preset != "paper" else []
    for f in fields(ExperimentConfig):
        value = getattr(cfg, f.name)
        if f.name not in COMMAND_OMITS and value != getattr(base, f.name):
            flags.append(command_flag(f.name, value))
    return " ".join(["python train.py", *flags])
