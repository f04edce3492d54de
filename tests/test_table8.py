"""Table 8's bookkeeping (jaxnav.experiment.table8) by hand."""

from __future__ import annotations

from jaxnav.experiment import table8


def test_first_target_episodes():
    """The first training episode per run that ended on the target, None when it never did."""
    rows = [{"reward": "A", "seed": 0, "episode": e, "ended": end}
            for e, end in [(1, "collision"), (2, "reached"), (3, "reached")]]
    rows += [{"reward": "A", "seed": 1, "episode": 1, "ended": "truncated"}]
    assert table8.first_target_episodes(rows) == {("A", 0): 2, ("A", 1): None}


def test_a_short_runs_training_outcomes_count_the_episodes_it_has():
    """A run with fewer training episodes than the window counts the ones it has, in the table and in the
    report's words; seeds of different lengths say 'up to'."""
    from jaxnav.experiment.report import training_counted

    rows = [{"reward": "RFAC", "seed": 0, "episode": e, "final_x": 9.0, "final_y": 9.0, "final_theta": 0.0,
             "ended": "collision"} for e in (1, 2, 3)]
    out = table8.training_outcomes(rows, (5.0, 5.0, 4.7))
    assert out["RFAC"]["last"] == 3
    assert "| RFAC | 3 (3 x 1) |" in table8.markdown_training(out)
    assert training_counted({"training": out, "runs": [{"episodes_trained": 3}]}) == (
        "Every training episode of each run (3)")
    assert training_counted({"training": {"RFAC": {"last": 100}}, "runs": [{"episodes_trained": 1000}]}) == (
        "The last 100 training episodes of each run")
    longer = rows + [dict(r, seed=1, episode=e) for e, r in zip(range(1, 6), rows * 2)]
    assert "| RFAC | 8 (up to 5 per seed x 2) |" in table8.markdown_training(table8.training_outcomes(
        longer, (5.0, 5.0, 4.7)))
