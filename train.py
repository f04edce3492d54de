"""Train SAC on the paper's navigation task: four reward variants x seeds in one compiled program.

    python train.py                      # preset paper: RFAC, RFWAC, RFWSR, RFWSRAC x 1 seed x 1000 episodes
    python train.py --preset smoke       # the whole pipeline in under two minutes
    python train.py --out runs/x --resume
"""

import sys

from jaxnav.experiment.cli import train_main as main

if __name__ == "__main__":
    sys.exit(main())
