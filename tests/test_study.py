"""The study's reward screens and presets (jaxnav.experiment.study) next to the core tables."""

from __future__ import annotations

import numpy as np
import pytest

import jaxnav
from jaxnav.experiment.study import STUDY_REWARDS, named_weights


def test_core_tables_hold_the_papers_and_the_remedys_and_the_screens_still_resolve():
    """jaxnav.REWARDS is the paper's four, PATH and PATHTIME; the screened rewards resolve by name in the experiment
    (their recorded configs rerun) to the vectors of the independent NumPy reference."""
    from jaxnav.experiment.config import CORE_PRESETS, PRESETS, parse_args
    from tests.numpy_reference import REFERENCE_REWARDS

    assert tuple(jaxnav.REWARDS) == ("RFAC", "RFWAC", "RFWSR", "RFWSRAC", "PATH", "PATHTIME")
    assert tuple(CORE_PRESETS) == ("paper", "paper-stats", "remedy", "remedy-time", "smoke")
    for name in STUDY_REWARDS:
        assert name not in jaxnav.REWARDS
        np.testing.assert_array_equal(named_weights(name), np.asarray(REFERENCE_REWARDS[name], np.float32))
    with pytest.raises(jaxnav.JaxnavError, match="unknown reward"):
        jaxnav.make("paper", reward="POTENTIAL")  # the world knows only its core table
    assert parse_args(["--rewards", "POTENTIAL,PATH"]).rewards == ("POTENTIAL", "PATH")
    remedy = parse_args(["--preset", "remedy"])
    assert (remedy.rewards, remedy.episodes, remedy.path_margin) == (("PATH",), 3000, 0.5)
    assert PRESETS["shaped-path-hint-long-margin-3000"] == CORE_PRESETS["remedy"]
    timed = parse_args(["--preset", "remedy-time"])
    assert (timed.rewards, timed.episodes, timed.path_margin) == (("PATHTIME",), 3000, 0.5)
    assert CORE_PRESETS["remedy-time"] == {**CORE_PRESETS["remedy"], "rewards": "PATHTIME"}
