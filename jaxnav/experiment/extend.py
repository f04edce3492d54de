"""``train.py --extend SRC --episodes N --out NEW``: a finished run continued for more episodes, in a
directory of its own, holding the bits of the same run trained that long from the start."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np

from jaxnav.experiment.build import build
from jaxnav.experiment.config import EXTEND_FREE, ExperimentConfig
from jaxnav.experiment.metrics import write_metrics_csv
from jaxnav.experiment.restore import restore
from jaxnav.experiment.rundir import (CHECKPOINT_FILE, METRICS_FILE, RunDirError, check_out_dir, default_out,
                                      prepare_run_dir, read_config, stored_fingerprint)
from jaxnav.experiment.runs import metrics_table
from jaxnav.experiment.summary import merge_commits, summary_commits
from jaxnav.sac import checkpoint
from jaxnav.sac.driver import ExtendError, extend_states


def start_extension(cfg: ExperimentConfig, explicit=None) -> ExperimentConfig:
    """Create ``cfg.out`` as run ``cfg.extend`` continued to ``cfg.episodes`` episodes; return its --resume config.

    The new directory gets the source's config.json with the new episode count (and ``extend`` naming the
    source), a checkpoint of the source's runs grown to that count (``extend_states``: the bits of a run
    trained that long from the start) and the metrics so far; the source is only read. Flags given
    explicitly (``explicit``; None: only episodes and out, for API callers) may not contradict the source
    outside ``config.EXTEND_FREE``; a command line must give --episodes.
    """
    source, out = Path(cfg.extend), default_out(cfg)
    stored = read_config(source)
    if not cfg.out or out.resolve() == source.resolve():
        raise RunDirError(f"--extend {source} needs --out NEW, a directory of its own (the source stays as it is)")
    check_out_dir(out)
    if explicit is not None and "episodes" not in explicit:  # else the preset's count, whatever the source's
        raise RunDirError(f"--extend {source} needs --episodes N, the longer run's episode count (N above its "
                          f"{stored.episodes})")
    if cfg.episodes <= stored.episodes:
        raise RunDirError(f"--extend {source}: --episodes {cfg.episodes} is not more than its {stored.episodes}; "
                          f"give the longer run's episode count")
    names = [f for f in vars(stored) if f not in EXTEND_FREE and f in (explicit or ())]
    diffs = [f"{k}: run has {getattr(stored, k)!r}, command line has {getattr(cfg, k)!r}" for k in names
             if getattr(cfg, k) != getattr(stored, k)]
    if diffs:
        raise RunDirError(f"--extend {source} continues its configuration with more episodes; drop these flags:\n  "
                          + "\n  ".join(diffs))
    longer = dataclasses.replace(stored, episodes=cfg.episodes, extend=str(source), out=str(out), resume=False,
                                 progress=cfg.progress, workers=cfg.workers, one_core_workers=cfg.one_core_workers,
                                 oversubscribe=cfg.oversubscribe)
    exp = build(longer)
    src_exp = build(stored, demos=False)  # only restored
    restored = restore(src_exp, source, stored_fingerprint(source))
    try:
        states = extend_states(restored.states, exp.trainer, exp.keys)
    except ExtendError as err:
        raise RunDirError(f"--extend {source}: {err}") from None
    existed, made = out.exists(), out  # made: the outermost folder prepare_run_dir creates
    while not made.parent.exists():
        made = made.parent
    out, longer, _ = prepare_run_dir(longer)
    try:
        checkpoint.save(out / CHECKPOINT_FILE, states, {
            "config_fingerprint": stored_fingerprint(out), "labels": [list(x) for x in exp.spec.labels],
            "worker": [0, 1], "chunks": restored.chunks, "wall_seconds": restored.wall_seconds,
            "commits": merge_commits(restored.commits, summary_commits(source)),  # its runs' episodes so far
            "extended_from": {"run_dir": str(source), "episodes_done": np.asarray(restored.states.episode).tolist()}})
        write_metrics_csv(out / METRICS_FILE, metrics_table(states, exp.spec))
    except BaseException:  # a half-made directory would read as a run to resume: take back what this made
        shutil.rmtree(out if existed else made, ignore_errors=True)
        if existed:  # it was there, empty: leave it so
            out.mkdir(exist_ok=True)
        raise
    low, high = int(np.min(restored.states.episode)), int(np.max(restored.states.episode))
    print(f"jaxnav: {out} continues {source} ({low if low == high else f'{low}-{high}'} of {stored.episodes} "
          f"episodes done) to {cfg.episodes} episodes", flush=True)
    return dataclasses.replace(longer, resume=True)


__all__ = ["start_extension"]
