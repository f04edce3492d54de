"""Statistics (jaxnav.experiment.stats): Wilson intervals and exact McNemar p-values by hand."""

from __future__ import annotations

import numpy as np
import pytest

from jaxnav.experiment import stats


def test_wilson_interval_by_hand():
    """95 % Wilson intervals: 0/10 -> [0, 0.2775], 5/10 -> [0.2366, 0.7634], 10/10 -> [0.7225, 1]."""
    np.testing.assert_allclose(stats.wilson_interval(0, 10), [0.0, 0.27753], atol=1e-5)
    np.testing.assert_allclose(stats.wilson_interval(5, 10), [0.23659, 0.76341], atol=1e-5)
    np.testing.assert_allclose(stats.wilson_interval(10, 10), [0.72247, 1.0], atol=1e-5)
    assert stats.wilson_interval(0, 0) == [0.0, 1.0]


def test_mcnemar_exact_by_hand():
    """Exact two-sided McNemar p-values: 0 against 5 discordant starts 2/32, 1 against 4 2 x 6/32, and 1 when
    the discordant starts split evenly or there are none."""
    assert stats.mcnemar_exact(0, 5) == pytest.approx(0.0625)
    assert stats.mcnemar_exact(4, 1) == pytest.approx(0.375)
    assert stats.mcnemar_exact(3, 3) == 1.0 and stats.mcnemar_exact(0, 0) == 1.0
