"""Table 8's bookkeeping (jaxnav.experiment.table8) by hand."""

from __future__ import annotations

from jaxnav.experiment import table8


def test_first_target_episodes():
    """The first training episode per run that ended on the target, None when it never did."""
    rows = [{"reward": "A", "seed": 0, "episode": e, "ended": end}
            for e, end in [(1, "collision"), (2, "reached"), (3, "reached")]]
    rows += [{"reward": "A", "seed": 1, "episode": 1, "ended": "truncated"}]
    assert table8.first_target_episodes(rows) == {("A", 0): 2, ("A", 1): None}
