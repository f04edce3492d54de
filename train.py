"""Train SAC on the paper's navigation task: four reward variants x seeds in one compiled program.

    python train.py                      # preset paper: RFAC, RFWAC, RFWSR, RFWSRAC x 1 seed x 1000 episodes
    python train.py --preset smoke       # the whole pipeline in under two minutes
    python train.py --out runs/x --resume
"""

import sys

from jaxnav.experiment.config import parse_args
from jaxnav.experiment.run import RunDirError, train
from jaxnav.maps import MapError
from jaxnav.sac.checkpoint import CheckpointError
from jaxnav.sac.driver import TrainingDiverged
from jaxnav.sac.train import ConfigError


def main(argv=None) -> int:
    """Parse, build, run, report."""
    cfg = parse_args(argv, description=__doc__.splitlines()[0])
    try:
        out, result = train(cfg)
    except (RunDirError, ConfigError, MapError, CheckpointError, TrainingDiverged) as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ntrain.py: interrupted; continue from the last checkpoint with "
              f"`python train.py --out {cfg.out or 'runs/' + cfg.preset} --resume`", file=sys.stderr)
        return 130
    rate = result.env_steps / max(result.wall_seconds, 1e-9)
    print(f"done: {out} ({result.env_steps:,} env steps in {result.wall_seconds:,.0f} s, {rate:,.1f} steps/s)")
    print(f"next: python eval.py {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
