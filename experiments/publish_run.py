"""Copy a finished run's small outputs, and its evaluation's, into a published folder (docs/results/).

    python eval.py runs/faithful --out runs/faithful-eval --starts 50
    python experiments/publish_run.py runs/faithful docs/results/faithful/parts/RFAC-RFWAC \\
        --eval runs/faithful-eval

From the run directory: config.json, metrics.csv and summary.json (the checkpoint stays behind). From the
eval.py output directory: table8.md, results.json, trajectories.npz and the figures (the GIF stays behind:
a few MB each); a published folder then keeps only the figures the docs show. A run that has not finished
(no summary.json) is refused unless ``--unfinished``, and the destination is replaced as a whole, so it
never mixes two runs' files.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.experiment import pipeline  # noqa: E402
from jaxnav.experiment.rundir import CONFIG_FILE, METRICS_FILE, SUMMARY_FILE  # noqa: E402

RUN_FILES = (CONFIG_FILE, METRICS_FILE, SUMMARY_FILE)
EVAL_FILES = (pipeline.TABLE_FILE, pipeline.RESULTS_FILE, pipeline.TRAJECTORIES_FILE,
              *pipeline.FIGURE_FILES.values(), pipeline.STARTS_FIGURE_FILE)


def publish(run_dir: Path, dest: Path, eval_dir: Path | None = None, unfinished: bool = False) -> list[Path]:
    """Copy the run's and the evaluation's small files into ``dest`` (replaced whole); the files written."""
    run_dir, dest = Path(run_dir), Path(dest)
    if not (run_dir / CONFIG_FILE).is_file():
        raise ValueError(f"{run_dir}: not a run directory (no {CONFIG_FILE})")
    if not unfinished and not (run_dir / SUMMARY_FILE).is_file():
        raise ValueError(f"{run_dir}: not finished (no {SUMMARY_FILE}); pass --unfinished to publish it anyway")
    if eval_dir is not None and not (Path(eval_dir) / pipeline.RESULTS_FILE).is_file():
        raise ValueError(f"{eval_dir}: not an eval.py output directory (no {pipeline.RESULTS_FILE})")
    for source in filter(None, (run_dir, eval_dir)):
        if Path(source).resolve().is_relative_to(dest.resolve()):
            raise ValueError(f"{dest} holds {source}, and publishing replaces it whole; choose another destination")
    sources = [run_dir / name for name in RUN_FILES if (run_dir / name).is_file()]
    if eval_dir is not None:
        sources += [Path(eval_dir) / name for name in EVAL_FILES if (Path(eval_dir) / name).is_file()]
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=dest.name + ".", dir=dest.parent))
    staging.chmod(0o755)  # mkdtemp makes it private; the published folder is for everyone
    try:
        for source in sources:
            shutil.copy2(source, staging / source.name)
        if dest.exists():
            shutil.rmtree(dest)
        staging.rename(dest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [dest / source.name for source in sources]


def main(argv=None) -> int:
    """Parse, copy, list what was written."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path, help="run directory written by train.py")
    parser.add_argument("dest", type=Path,
                        help="destination folder, e.g. docs/results/faithful/parts/RFAC-RFWAC (replaced)")
    parser.add_argument("--eval", type=Path, default=None, help="eval.py output directory of the run (--out)")
    parser.add_argument("--unfinished", action="store_true", help="publish a run that is still training")
    args = parser.parse_args(argv)
    try:
        written = publish(args.run_dir, args.dest, args.eval, args.unfinished)
    except ValueError as err:
        parser.error(str(err))
    print(f"wrote {len(written)} files to {args.dest}: {', '.join(p.name for p in written)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
