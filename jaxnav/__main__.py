"""``python -m jaxnav train ...`` / ``python -m jaxnav eval ...``: the experiment's command lines."""

import sys

from jaxnav.experiment.cli import main

sys.exit(main())
