"""The remedy's search: the rewards and presets screened on the way to the ``remedy`` preset.

None of these is the paper's, and none is a recommended configuration: each is one step of the search
that ``docs/remedy.md`` summarises, kept so that every published screen (``docs/results/screens``)
reruns from its recorded ``config.json``. The core tables hold the paper's rewards and the remedy's
(``jaxnav.REWARDS``) and the presets ``paper``, ``paper-stats``, ``smoke`` and ``remedy``. Each reward
here is a ``{term: weight}`` row over ``jaxnav.rewards.REWARD_TERMS`` (docs/SPEC.md section 9).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxnav.rewards import REWARDS, reward_weights

STUDY_REWARDS: dict[str, dict[str, float]] = {
    # Potential-based shaping towards the target pose with the paper's bonus and a failure cost.
    "SHAPED": {"progress": 10, "heading_progress": 10, "accomplish": 2000, "failure": -100},
    # RFWAC (Eq. 10) plus a heading potential within 2 m of the target; its weight outbids the spin term.
    "GUIDED": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1, "accomplish": 2000, "heading_progress": 30},
    # RFWAC plus the never-negative heading potential, which pays for entering the 2 m circle.
    "HOMING": {"avoid": 0.01, "straight": 1, "spin": -1, "distance": 1, "accomplish": 2000, "approach_heading": 30},
    # Potentials only, scaled so that a step at 1 m/s earns 10, with a failure cost above the approach.
    "POTENTIAL": {"progress": 100, "approach_heading": 30, "accomplish": 2000, "failure": -1000},
    # POTENTIAL with a heading potential ten times stronger.
    "TURNING": {"progress": 100, "approach_heading": 300, "accomplish": 2000, "failure": -1000},
    # PATH with a cost of 1 per step, a tenth of what a step at 1 m/s gains along the path.
    "PATHSTEP": {"path_progress": 100, "approach_heading": 30, "accomplish": 2000, "failure": -1000, "step": -1},
}

# Every name a run's config.json may hold: the core variants, then the screened ones.
REWARD_NAMES: tuple[str, ...] = (*REWARDS, *STUDY_REWARDS)


def named_weights(name: str) -> np.ndarray:
    """The weight vector of a reward variant named in a config: a core variant or a screened one."""
    return reward_weights(STUDY_REWARDS.get(name, name))


# Each screened preset is one change on the one before it (docs/remedy.md, "How it was found").
_SHAPED = {"rewards": "POTENTIAL", "seeds": "5", "random_start_prob": 0.5}
_FORWARD = {**_SHAPED, "min_linear_velocity": 0.0}
_FRAME = {**_FORWARD, "target_frame": True}
_PATH = {**_FRAME, "rewards": "PATH"}
_RANDOM = {**_PATH, "random_start_prob": 1.0}
_HINT = {**_RANDOM, "path_hint": True}
_LONG = {**_HINT, "episodes": 2000}
_MARGIN = {**_LONG, "path_margin": 0.5}

STUDY_PRESETS: dict[str, dict[str, Any]] = {
    "shaped": _SHAPED,
    "shaped-forward": _FORWARD,
    "shaped-frame": _FRAME,
    "shaped-path": _PATH,
    "shaped-path-random": _RANDOM,
    "shaped-path-hint": _HINT,
    "shaped-path-hint-long": _LONG,
    "shaped-path-hint-long-margin": _MARGIN,
    "shaped-path-hint-long-margin-3000": {**_MARGIN, "episodes": 3000},  # the remedy's former name
    # The remedy's task with demonstrations: the time-to-go planner's episodes as half of every minibatch.
    "remedy-demos": {**_MARGIN, "episodes": 1000, "demo_starts": 200, "demo_batch": 128},
    # remedy-demos under PATHTIME: the demonstrations' returns then pay for the winding they show.
    "remedy-time-demos": {**_MARGIN, "rewards": "PATHTIME", "episodes": 1000, "demo_starts": 200, "demo_batch": 128},
}

STUDY_PRESET_DOCS: dict[str, str] = {
    "shaped": "POTENTIAL reward, half the episodes from random starts, 5 seeds",
    "shaped-forward": "shaped on a robot that cannot reverse",
    "shaped-frame": "shaped-forward seeing the target in the robot's frame",
    "shaped-path": "shaped-frame with progress along the obstacle-free path (PATH)",
    "shaped-path-random": "shaped-path with every episode from a random start",
    "shaped-path-hint": "shaped-path-random also seeing the path's length and direction",
    "shaped-path-hint-long": "shaped-path-hint trained for 2000 episodes",
    "shaped-path-hint-long-margin": "shaped-path-hint-long with the path field 0.5 m clear of obstacles",
    "shaped-path-hint-long-margin-3000": "the remedy preset under its former name",
    "remedy-demos": "the remedy's task for 1000 episodes with the time-to-go planner's episodes from 200 "
                    "training starts as half of each minibatch (RLPD's sampling)",
    "remedy-time-demos": "remedy-demos under the PATHTIME reward (the time-to-go potential added to PATH)",
}

__all__ = ["STUDY_REWARDS", "REWARD_NAMES", "named_weights", "STUDY_PRESETS", "STUDY_PRESET_DOCS"]
