"""metrics.csv: one row per run and finished episode, written with every checkpoint and read back by eval."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from jaxnav._files import atomic_write
from jaxnav.env import DONE_REASONS


def write_metrics_csv(path: Path, table: dict[str, np.ndarray]) -> None:
    """metrics.csv: one row per run and episode (reward, seed, episode, return, steps, how it ended, ...)."""
    names = list(table)

    def write(f):
        writer = csv.writer(f)
        writer.writerow([n if n != "done_reason" else "ended" for n in names])
        for i in range(len(table["episode"])):
            row = []
            for n in names:
                v = table[n][i]
                if n == "done_reason":
                    v = DONE_REASONS[int(v)]
                elif isinstance(v, (float, np.floating)):
                    v = f"{float(v):.6g}"
                row.append(v)
            writer.writerow(row)

    atomic_write(path, write)


def read_metrics_csv(path) -> list[dict]:
    """Rows of metrics.csv as dicts with numeric fields converted (ValueError for a corrupt file)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        if None in row or None in row.values():
            raise ValueError(f"{path}: a short or long row (corrupt metrics)")
        for k, v in row.items():
            if k in ("reward", "ended"):
                continue
            row[k] = int(v) if k in ("seed", "episode", "steps") else float(v)
    return rows


def rows_table(rows: list[dict]) -> dict[str, np.ndarray]:
    """The columns ``write_metrics_csv`` takes, from rows ``read_metrics_csv`` gave (in their order)."""
    table = {k: np.asarray([r[k] for r in rows]) for k in rows[0]}
    table = {("done_reason" if k == "ended" else k): v for k, v in table.items()}
    table["done_reason"] = np.asarray([DONE_REASONS.index(v) for v in table["done_reason"]])
    return table


__all__ = ["write_metrics_csv", "read_metrics_csv", "rows_table"]
