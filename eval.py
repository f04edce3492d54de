"""Evaluate a trained run directory: Table 8 (Eq. 17, 18), Figures 9-13, an animated GIF and results.json.

    python eval.py runs/paper                 # writes table8.md, results.json, fig9..fig13 PNGs, evaluation.gif
    python eval.py runs/paper --starts 50     # also: success rate from 50 random collision-free start poses
    python eval.py runs/smoke --out /tmp/ev   # write the outputs elsewhere
"""

import argparse
from pathlib import Path
import sys


def parse_args(argv=None) -> argparse.Namespace:
    """The command line of eval.py."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by train.py (config.json, checkpoint.npz, metrics.csv)")
    parser.add_argument("--starts", type=int, default=0, metavar="N",
                        help="also evaluate each policy from N random collision-free start poses (default: 0, off)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default: RUN_DIR itself)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the random start poses, so they are reproducible (default: 0)")
    parser.add_argument("--margin", type=float, default=0.25, metavar="M",
                        help="start poses keep M metres more than the collision distance from obstacles (default: 0.25)")
    parser.add_argument("--export-policies", default=None, metavar="DIR",
                        help="also write each run's policy as DIR/<reward>-seed<k>.npz (jaxnav.load_policy reads it)")
    parser.add_argument("--derive", default="", metavar="V1,V2",
                        help="reward variants to derive, not train: each from the trained variant that differs from "
                             "it only in the bonus weight, for every seed whose bonus never fired (else refused, "
                             "naming the runs to train)")
    args = parser.parse_args(argv)
    args.derive = [v.strip() for v in args.derive.split(",") if v.strip()]
    from jaxnav.rewards import REWARDS

    unknown = [v for v in args.derive if v not in REWARDS]
    if unknown:
        parser.error(f"--derive: unknown reward variant(s) {unknown}; choose from {', '.join(REWARDS)}")
    if args.starts < 0:
        parser.error(f"--starts must be >= 0, got {args.starts}")
    if args.margin < 0:
        parser.error(f"--margin must be >= 0, got {args.margin}")
    return args


def main(argv=None) -> int:
    """Parse, build, run, report."""
    args = parse_args(argv)
    from jaxnav.experiment.evaluate import evaluate_run_dir
    from jaxnav.experiment.run import RunDirError

    try:
        results = evaluate_run_dir(args.run_dir, out=args.out, starts=args.starts, seed=args.seed,
                                   margin=args.margin, export_policies=args.export_policies,
                                   derive=args.derive)
    except (RunDirError, ValueError) as err:
        print(f"eval.py: error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    for r in results["runs"]:
        x, y, theta = r["final"]
        print(f"{r['reward']:>8}/seed{r['seed']}: ended {r['ended']:<11} after {r['steps']:>3} steps at "
              f"({x:.2f}, {y:.2f}, {theta:.2f}); AE% (Eq. 18) {r['average_error_percent']:.2f}; "
              f"target {'reached' if r['reached'] else 'not reached'}")
    b = results["baseline"]
    print(f"{b['reward']:>13} (classical): ended {b['ended']} after {b['steps']} steps; target "
          f"{'reached' if b['reached'] else 'not reached'}"
          + (f"; from random starts {100 * b['starts']['success_rate']:.0f} %" if "starts" in b else ""))
    for variant, s in results.get("starts", {}).get("variants", {}).items():
        print(f"{variant:>8}: success from {results['starts']['n']} random starts "
              f"{100 * s['success_rate']['mean']:.0f} %")
    print(f"wrote {len(results['written'])} files to {results['out']}: "
          f"{', '.join(Path(p).name for p in results['written'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
