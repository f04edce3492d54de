"""Building a config's env and params (jaxnav.experiment.build)."""

from __future__ import annotations

from jaxnav.experiment.build import make_env
from jaxnav.experiment.config import parse_args


def test_experiment_builds_the_field_when_any_reward_or_the_observation_reads_it():
    """The shaped-path preset, a run set whose later reward is PATH, and --path-hint carry the field; others
    do not."""
    for argv in (["--preset", "shaped-path"], ["--rewards", "POTENTIAL,PATH"],
                 ["--preset", "shaped-frame", "--path-hint"]):
        env, params = make_env(parse_args(argv))
        assert params.path_distance.shape == params.map.shape, argv
        assert env.path_hint == ("--path-hint" in argv)
    assert make_env(parse_args(["--preset", "shaped-frame"]))[1].path_distance.shape == (0, 0)
    assert make_env(parse_args(["--preset", "shaped-path"]))[0].target_frame
