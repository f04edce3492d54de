"""A run directory and its files: names, config.json, the fingerprint, creating one and resuming one.

A run directory holds ``config.json`` (everything to rerun it), ``metrics.csv`` (one row per run and
episode), ``checkpoint.npz`` (the full training state, atomic), ``summary.json`` and TensorBoard logs
in ``tb/``. Process k of a job of n (``jaxnav.experiment.distributed``) writes its part,
``checkpoint-w<k>of<n>.npz`` with ``metrics-w<k>of<n>.csv``, and ``status-w<k>of<n>.json`` (``--workers``:
also ``worker-w<k>of<n>.log``), and process 0 the merged ``metrics.csv``; each name is built by one function
here. A directory is never overwritten silently: ``--resume`` continues it, anything else is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

from jaxnav._files import atomic_write
from jaxnav.errors import JaxnavError
from jaxnav.experiment.config import (FINGERPRINT_FREE, FORMAT_KEY, NAME, PROCESSES, RESUME_TAKES, RETIRED_FIELDS,
                                     ExperimentConfig, NewerConfigError, free_fields)

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CHECKPOINT_FILE = "checkpoint.npz"
SUMMARY_FILE = "summary.json"
TB_DIR = "tb"

_WORKER_CHECKPOINT = re.compile(r"checkpoint-w(\d+)of(\d+)\.npz")


class RunDirError(JaxnavError, RuntimeError):
    """A run directory that is missing, partial, corrupt or would be overwritten."""


# ----------------------------------------------------------------------------------------------
# File names (one process: the plain names; worker k of n: its own, tagged w<k>of<n>)
# ----------------------------------------------------------------------------------------------


def worker_tag(worker, workers) -> str:
    """``w<k>of<n>``: the tag in every file name of worker ``k`` of ``n`` (``'*'`` for a glob)."""
    return f"w{worker}of{workers}"


def checkpoint_file(worker: int = 0, workers: int = 1) -> str:
    """The checkpoint file name of worker ``worker`` of ``workers`` (one process: checkpoint.npz)."""
    return CHECKPOINT_FILE if workers == 1 else f"checkpoint-{worker_tag(worker, workers)}.npz"


def metrics_file(worker: int = 0, workers: int = 1) -> str:
    """The metrics file name of worker ``worker`` of ``workers`` (one process: metrics.csv)."""
    return METRICS_FILE if workers == 1 else f"metrics-{worker_tag(worker, workers)}.csv"


def status_file(worker: int, workers: int) -> str:
    """The status file a worker writes for the parent (``status-w<k>of<n>.json``)."""
    return f"status-{worker_tag(worker, workers)}.json"


def worker_log_file(worker: int, workers: int) -> str:
    """The file a worker's output goes to (``worker-w<k>of<n>.log``)."""
    return f"worker-{worker_tag(worker, workers)}.log"


def tb_dir(worker: int = 0, workers: int = 1) -> str:
    """The TensorBoard folder of worker ``worker`` of ``workers`` (one process: tb/)."""
    return TB_DIR if workers == 1 else f"{TB_DIR}/{worker_tag(worker, workers)}"


def checkpoint_sources(run_dir) -> list[tuple[Path, Path]]:
    """Every (checkpoint, its metrics file) in a run directory: the single-process pair and any workers'."""
    run_dir = Path(run_dir)
    pairs = [(run_dir / CHECKPOINT_FILE, run_dir / METRICS_FILE)] if (run_dir / CHECKPOINT_FILE).exists() else []
    for path in sorted(run_dir.glob(f"checkpoint-{worker_tag('*', '*')}.npz")):
        match = _WORKER_CHECKPOINT.fullmatch(path.name)
        if match:
            pairs.append((path, path.with_name(metrics_file(int(match[1]), int(match[2])))))
    return pairs


def write_text(path, text: str) -> None:
    """Write a text file of the run directory atomically."""
    atomic_write(path, lambda f: f.write(text))


# ----------------------------------------------------------------------------------------------
# config.json and its fingerprint
# ----------------------------------------------------------------------------------------------


def read_config(run_dir) -> ExperimentConfig:
    """Read and validate a run directory's config.json."""
    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise RunDirError(f"{run_dir}: not a run directory (it does not exist)")
    if not path.exists():
        raise RunDirError(f"{run_dir}: not a run directory (no {CONFIG_FILE})")
    try:
        return ExperimentConfig.from_json(path.read_text())
    except NewerConfigError as err:  # not corrupt: readable by the version that wrote it
        raise RunDirError(f"{path}: {err}") from None
    except (ValueError, TypeError) as err:
        raise RunDirError(f"{path}: corrupt config ({err})") from None


def fingerprint(data: dict) -> str:
    """sha256 of a config's fields as JSON, without those that do not change what is computed
    (``config.FINGERPRINT_FREE``) and without the file's format key (files written before it keep their hash)."""
    kept = {k: v for k, v in data.items() if k not in FINGERPRINT_FREE and k not in RETIRED_FIELDS and k != FORMAT_KEY}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()


def config_fingerprint(cfg: ExperimentConfig) -> str:
    """sha256 of everything in the config that changes what is computed."""
    return fingerprint(json.loads(cfg.to_json()))


def stored_fingerprint(run_dir) -> str:
    """The fingerprint of a run directory's config.json as written (kept in every checkpoint). Taken from
    the file, so a field that a later version of jaxnav adds, with its default, changes nothing."""
    try:
        return fingerprint(json.loads((Path(run_dir) / CONFIG_FILE).read_text()))
    except (OSError, ValueError) as err:
        raise RunDirError(f"{run_dir}: unreadable {CONFIG_FILE} ({err})") from None


def _parsed_config_fingerprint(run_dir) -> str:
    """The hash those versions took: the parsed config (fields missing from the file at their defaults),
    with the list fields as the text the file holds, since they were strings then."""
    data = json.loads(read_config(run_dir).to_json())
    written = json.loads((Path(run_dir) / CONFIG_FILE).read_text())
    data.update({k: v for k, v in written.items() if isinstance(v, str) and isinstance(data.get(k), list)})
    return fingerprint(data)


def check_fingerprint(run_dir, meta: dict, expected: str) -> None:
    """Refuse a checkpoint trained under another config.json (one edited after training).

    ``expected`` is the file's (``stored_fingerprint``); checkpoints written by jaxnav versions that
    hashed the parsed config instead (December 2026, before file fingerprints) match that hash."""
    stored = meta.get("config_fingerprint")
    if stored is not None and stored != expected and stored != _parsed_config_fingerprint(run_dir):
        raise RunDirError(f"{run_dir}: {CONFIG_FILE} does not match the configuration {CHECKPOINT_FILE} was trained "
                          f"with (was it edited?); restore the original {CONFIG_FILE}")


# ----------------------------------------------------------------------------------------------
# Creating a run directory, or resuming one
# ----------------------------------------------------------------------------------------------


def default_out(cfg: ExperimentConfig) -> Path:
    """runs/<preset> unless --out is given."""
    return Path(cfg.out) if cfg.out else Path("runs") / cfg.preset


def check_writable_dir(path, flag: str = "--out") -> None:
    """Refuse an output folder (given as ``flag``) that is a file, would be made below a file or cannot be
    written, in one line, so a command refuses before it computes anything."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"{path}: {flag} is a file, not a directory")
    base = path
    while not base.exists() and base != base.parent:  # the folder it would be made in
        base = base.parent
    if not base.is_dir():
        raise RunDirError(f"{path}: {flag} cannot be made ({base} is a file)")
    if not os.access(base, os.W_OK | os.X_OK):
        raise RunDirError(f"{path}: {flag} is not writable" if base == path else
                          f"{path}: {flag} cannot be made ({base} is not writable)")


def check_disk(out, state_bytes: int) -> None:
    """Refuse a training whose checkpoint (the whole training state, ``state_bytes``) would not fit on the file
    system of ``out``: each is written in full beside the last before it replaces it (``_files.atomic_write``)."""
    base = Path(out)
    while not base.exists() and base != base.parent:  # the folder it will be made in
        base = base.parent
    try:
        free = shutil.disk_usage(base).free
    except OSError:  # a file system that does not say: the write itself reports a full disk
        return
    if state_bytes > free:
        raise RunDirError(f"{out}: a checkpoint of this training takes about {state_bytes / 2**30:.2f} GiB (the "
                          f"training state), and the file system there has {free / 2**30:.2f} GiB free; free some "
                          "space, choose another --out, or train fewer runs or episodes")


def check_out_dir(out: Path) -> None:
    """Refuse an --out that is a file or cannot be written, before anything is built."""
    check_writable_dir(out, "--out")


def resume_config(cfg: ExperimentConfig, explicit=None) -> ExperimentConfig:
    """The stored config of ``cfg.out`` to resume, refusing explicitly given flags that differ from it.

    ``explicit`` names the fields given on the command line (None: every field counts, for API callers,
    but the preset's name). A resume takes ``config.RESUME_TAKES`` from its command line.
    """
    out = default_out(cfg)
    check_out_dir(out)
    if not (out / CONFIG_FILE).exists():
        raise RunDirError(f"{out}: nothing to resume (no {CONFIG_FILE}); drop --resume to start a new run")
    stored = read_config(out)
    unchecked = RESUME_TAKES | (free_fields(NAME) if explicit is None else frozenset())
    names = [f for f in vars(stored) if f not in unchecked and (explicit is None or f in explicit)]
    diffs = []
    for k in names:
        ours, theirs = getattr(cfg, k), getattr(stored, k)
        if ours == theirs:
            continue
        line = f"{k}: run has {theirs!r}, command line has {ours!r}"
        if k == "episodes" and ours > theirs:
            line += (f" (a run is continued for more episodes into a new directory: `jaxnav-train --extend {out} "
                     f"--episodes {ours} --out {out}-{ours}`)")
        diffs.append(line)
    if diffs:
        raise RunDirError(f"{out}: --resume with a different configuration (drop these flags, --resume reads "
                          f"{CONFIG_FILE}):\n  " + "\n  ".join(diffs))
    # What this command says of how it runs; extend stays as config.json records it (an extended run's source),
    # and so does evaluate unless the command line gives it (a run made with --no-evaluate stays one).
    stored.progress = cfg.progress
    if explicit is None or "evaluate" in explicit:
        stored.evaluate = cfg.evaluate
    for name in free_fields(PROCESSES):  # how this command's processes split the runs
        setattr(stored, name, getattr(cfg, name))
    stored.out = str(out)
    stored.resume = True
    return stored


def prepare_run_dir(cfg: ExperimentConfig, shared: bool = False) -> tuple[Path, ExperimentConfig, bool]:
    """Create a new run directory (config.json written), or validate one for --resume; returns
    (dir, config to use, whether a checkpoint exists to resume from). Call after the config is known to build.
    ``shared``: a worker (or host) of several, which may find the directory made by another with the same
    config."""
    out = default_out(cfg)
    check_out_dir(out)
    if cfg.resume:
        if config_fingerprint(read_config(out)) != config_fingerprint(cfg):
            raise RunDirError(f"{out}: the configuration to resume differs from its {CONFIG_FILE} (resume_config "
                              f"reads it)")
        return out, cfg, bool(checkpoint_sources(out))
    if shared:  # hosts may start together: the first writes config.json, the others must agree with it
        out.mkdir(parents=True, exist_ok=True)
        cfg.out = str(out)
        if not (out / CONFIG_FILE).exists():
            write_text(out / CONFIG_FILE, recorded(cfg).to_json())
        if config_fingerprint(read_config(out)) != config_fingerprint(cfg):
            raise RunDirError(f"{out}: another configuration is training there (config.json differs)")
        return out, cfg, bool(checkpoint_sources(out))
    if out.exists() and any(out.iterdir()):
        raise RunDirError(f"{out} already exists and is not empty; continue it with `jaxnav-train --out {out} "
                          f"--resume`, or choose another --out (nothing was overwritten)")
    out.mkdir(parents=True, exist_ok=True)
    cfg.out = str(out)
    write_text(out / CONFIG_FILE, recorded(cfg).to_json())
    return out, cfg, False


def recorded(cfg: ExperimentConfig) -> ExperimentConfig:
    """``cfg`` as config.json records it: without the address and place of one jax.distributed process
    (how one command ran, never what the run is)."""
    return dataclasses.replace(cfg, distributed=False, coordinator="", num_processes=0, process_id=-1)


def remove_leftovers(run_dir, mine) -> list[str]:
    """Delete the temporary files that a killed process left half-written (``<name>.<random>.tmp`` of an
    atomic write) of the files ``<name>`` for which ``mine(name)`` holds (those no other live process
    writes). Returns the names removed."""
    removed = []
    for path in sorted(Path(run_dir).glob("*.tmp")):
        if mine(path.name.rsplit(".", 2)[0]) and path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path.name)
    return removed


__all__ = ["CONFIG_FILE", "METRICS_FILE", "CHECKPOINT_FILE", "SUMMARY_FILE", "TB_DIR", "RunDirError", "worker_tag",
           "checkpoint_file", "metrics_file", "status_file", "worker_log_file", "tb_dir", "checkpoint_sources",
           "write_text", "read_config", "fingerprint", "config_fingerprint", "stored_fingerprint",
           "check_fingerprint", "default_out", "check_writable_dir", "check_disk", "check_out_dir", "resume_config",
           "prepare_run_dir", "recorded", "remove_leftovers"]
