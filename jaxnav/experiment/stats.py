"""The statistics of the reports: spread over seeds, Wilson intervals of success rates, the exact McNemar test."""

from __future__ import annotations

import math

import numpy as np


def spread(values) -> dict:
    """mean, std (population, ddof=0), min and max of a 1-D sample (of seeds); n is its size."""
    v = np.asarray(values, float)
    return {"n": int(v.size), "mean": float(np.mean(v)), "std": float(np.std(v)), "min": float(np.min(v)),
            "max": float(np.max(v))}


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> list[float]:
    """95 % Wilson score interval [low, high] of a success rate k / n ([0, 1] when n is 0)."""
    if n <= 0:
        return [0.0, 1.0]
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value of two drivers on the same starts, from the starts only one reached:
    twice the smaller binomial(n, 1/2) tail of the discordant pairs (1 when there are none)."""
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n)


__all__ = ["spread", "wilson_interval", "mcnemar_exact"]
