"""Evaluate a trained run directory: Table 8 (Eq. 17, 18), Figures 9-13, an animated GIF and results.json.

    python eval.py runs/paper                 # writes table8.md, results.json, fig9..fig13 PNGs, evaluation.gif
    python eval.py runs/paper --starts 50     # also: success rate from 50 random collision-free start poses
    python eval.py runs/smoke --out runs/ev   # write the outputs elsewhere
"""

import sys

from jaxnav.experiment.cli import eval_args as parse_args  # noqa: F401  (the command line, for tests and docs)
from jaxnav.experiment.cli import eval_main as main

if __name__ == "__main__":
    sys.exit(main())
