"""The MPPI planner (jaxnav.planner): it reaches the target from the paper start, refuses bad options by
name, compiles once per configuration and returns what ``Policy.episode`` returns; and in eval.py
(``--planner``, ``--headings``: jaxnav.experiment.planner_eval)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import jaxnav
from jaxnav import JaxnavError
from jaxnav.experiment import cli, planner_eval
from jaxnav.experiment.build import build
from jaxnav.experiment.config import parse_args
from jaxnav.planner import CAUSES, DEFAULTS, failure_cause, make_planner
from jaxnav.rollout import random_starts_for

# Small enough for two CPU cores, large enough to reach the target from the paper start.
SMALL = {"samples": 64, "horizon": 25}


@pytest.fixture(scope="module")
def paper():
    """The paper task and a small planner on it."""
    env, params = jaxnav.make("paper")
    return env, params, make_planner(env, params, **SMALL)


@pytest.fixture(scope="module")
def paper_episode(paper):
    """The small planner's episode from the paper start (15, 15, pi/2)."""
    return paper[2].episode()


def test_reaches_the_target_from_the_paper_start(paper, paper_episode):
    env, params, _ = paper
    out = paper_episode
    assert out["ended"] == "reached"
    assert out["steps"] <= 300
    x, y, theta = out["poses"][-1]
    target = np.asarray(params.target)
    assert abs(x - target[0]) < 0.5 and abs(y - target[1]) < 0.5 and abs(theta - target[2]) < 0.25
    np.testing.assert_allclose(out["poses"][0], np.asarray(params.start), atol=1e-6)


def test_episode_has_the_keys_and_types_of_a_policy_episode(paper_episode):
    policy = jaxnav.load_policy("RFAC-seed0")
    reference = policy.episode()
    out = paper_episode
    assert set(out) == set(reference)
    for key, value in reference.items():
        assert type(out[key]) is type(value), key
        if isinstance(value, np.ndarray):
            assert out[key].ndim == value.ndim and out[key].dtype == value.dtype, key
    steps = out["steps"]
    assert out["poses"].shape == (steps + 1, 3) and out["ranges"].shape == (steps + 1, 36)
    assert out["actions"].shape == (steps, 2) and out["rewards"].shape == (steps,)
    assert out["return"] == pytest.approx(float(out["rewards"].sum()))


@pytest.fixture(scope="module")
def tiny(paper):
    """A planner too small to plan well, on episodes of at most 30 steps (3 compiled calls): for the pool."""
    env, params, _ = paper
    return make_planner(env, params.replace(max_steps=30), samples=16, horizon=8)


def test_episodes_compile_once_per_configuration(tiny):
    starts = random_starts_for(tiny.params, 6, seed=3)
    first = tiny.episodes(starts[:3], batch=3)
    assert tiny.traces.get("episodes") == 1
    second = tiny.episodes(starts[3:], batch=3)
    assert tiny.traces.get("episodes") == 1  # other starts, same slot count: no new trace
    for out in (first, second):
        assert out["final_pose"].shape == (3, 3) and out["steps"].shape == (3,) and len(out["ended"]) == 3
        assert all(e in jaxnav.DONE_REASONS[1:] for e in out["ended"])
        assert np.all((out["steps"] >= 1) & (out["steps"] <= 30))
    assert not np.allclose(first["final_pose"], second["final_pose"])


def test_episode_compiles_once(paper, paper_episode):
    planner = paper[2]
    out = planner.episode([6.0, 6.5, 4.0])  # another start, near the target
    assert planner.traces.get("episode") == 1
    assert out["ended"] == "reached"


def test_episodes_refill_slots(tiny):
    """More starts than slots: a start's outcome does not depend on the slot it ran in (its noise is fixed by
    its index), so two slots refilled give what three slots at once give."""
    starts = random_starts_for(tiny.params, 3, seed=5)
    before = tiny.traces.get("episodes", 0)
    pooled = tiny.episodes(starts, batch=2)
    at_once = tiny.episodes(starts, batch=3)
    assert tiny.traces["episodes"] - before <= 2  # one per new slot count
    assert pooled["ended"] == at_once["ended"]
    np.testing.assert_array_equal(pooled["steps"], at_once["steps"])
    np.testing.assert_allclose(pooled["final_pose"], at_once["final_pose"], atol=1e-4)


@pytest.mark.parametrize("options, named", [
    ({"samples": 1}, "samples"), ({"samples": 2.5}, "samples"), ({"horizon": 0}, "horizon"),
    ({"iterations": 0}, "iterations"), ({"temperature": 0.0}, "temperature"), ({"noise": -0.1}, "noise"),
    ({"noise": float("nan")}, "noise"), ({"seed": -1}, "seed"), ({"heading_weight": "1"}, "heading_weight"),
    ({"reach_bonus": -1.0}, "reach_bonus"), ({"failure_cost": float("inf")}, "failure_cost"),
    ({"margin": -0.5}, "margin"), ({"sample": 64}, "sample"), ({"elite_fraction": 0.1}, "elite_fraction"),
])
def test_options_are_validated_by_name(paper, options, named):
    env, params, _ = paper
    with pytest.raises(JaxnavError, match=named):
        make_planner(env, params, **options)


def test_bad_env_params_and_starts_are_refused(paper):
    env, params, planner = paper
    with pytest.raises(JaxnavError, match="env"):
        make_planner(object(), params)
    with pytest.raises(JaxnavError, match="params"):
        make_planner(env, {"map": params.map})
    with pytest.raises(JaxnavError, match="start"):
        planner.episode([1.0, 2.0])
    with pytest.raises(JaxnavError, match="starts"):
        planner.episodes(np.zeros((2, 2)))
    with pytest.raises(JaxnavError, match="starts"):
        planner.episodes([[1.0, 2.0, float("nan")]])
    with pytest.raises(JaxnavError, match="batch"):
        planner.episodes([[15.0, 15.0, 0.0]], batch=0)


def test_the_path_field_is_the_tasks_own(paper):
    env, params, planner = paper
    assert DEFAULTS["margin"] is None and planner.margin == float(params.path_margin) == 0.0
    field = jaxnav.maps.path_distance_field(params.map, (5.0, 5.0), clearance=float(params.collision_distance))
    np.testing.assert_allclose(np.asarray(planner.field), field)
    remedy = jaxnav.load_policy("remedy-seed0")
    own = make_planner(remedy.env, remedy.params, **SMALL)
    assert own.margin == float(remedy.params.path_margin)
    assert own.field is not None and np.array_equal(np.asarray(own.field), np.asarray(remedy.params.path_distance))


def test_episodes_record_the_closest_approach(tiny):
    starts = random_starts_for(tiny.params, 3, seed=3)
    out = tiny.episodes(starts, batch=3)  # the slot count of an earlier test: no new trace
    target = np.asarray(tiny.params.target)[:2]
    assert out["closest"].shape == (3,)
    assert np.all(out["closest"] <= np.linalg.norm(starts[:, :2] - target, axis=1) + 1e-5)
    assert np.all(out["closest"] <= np.linalg.norm(out["final_pose"][:, :2] - target, axis=1) + 1e-5)


def test_failure_causes(paper):
    params = paper[1]
    x, y, theta = np.asarray(params.target, float)
    assert [failure_cause(e, (x, y, theta - 2 * np.pi), params) for e in ("collision", "off_map", "theta_limit")] == [
        "collision", "off_map", "theta_limit"]
    assert failure_cause("truncated", (x + 0.3, y - 0.3, theta - 2 * np.pi), params) == "heading"
    assert failure_cause("truncated", (x + 0.6, y, theta), params) == "time"
    with pytest.raises(JaxnavError, match="did not reach"):
        failure_cause("reached", (x, y, theta), params)
    assert set(CAUSES) == {"collision", "off_map", "theta_limit", "heading", "time"}


# -- eval.py's --planner and --headings -------------------------------------------------------------

def test_eval_flags_default_to_no_planner_and_wrapped_headings(capsys):
    args = cli.eval_args(["runs/x"])
    assert args.planner is None and args.headings == "wrapped"
    args = cli.eval_args(["runs/x", "--starts", "5", "--planner", "--headings", "high"])
    assert args.planner == planner_eval.DEFAULT_SETTING and args.headings == "high"
    assert cli.eval_args(["runs/x", "--starts", "5", "--planner", "16x8"]).planner == "16x8"
    for argv, message in ((["--planner"], "--planner needs --starts N"),
                          (["--starts", "5", "--planner", "16"], "SAMPLESxHORIZON"),
                          (["--starts", "5", "--planner", "1x8"], "at least 2 samples"),
                          (["--starts", "5", "--headings", "up"], "invalid choice")):
        with pytest.raises(SystemExit):
            cli.eval_args(["runs/x", *argv])
        assert message in capsys.readouterr().err


@pytest.fixture(scope="module")
def smoke_planner_record():
    """A tiny planner's record from two high-heading starts of an untrained smoke experiment (20-step episodes)."""
    exp = build(parse_args(["--preset", "smoke", "--max-steps", "20", "--rewards", "RFAC"]))
    starts = random_starts_for(exp.params, 2, seed=1, headings="high")
    return exp, starts, planner_eval.planner_record(exp, starts, "8x4")


def test_the_planner_record_for_eval(smoke_planner_record):
    exp, starts, record = smoke_planner_record
    assert (record["reward"], record["samples"], record["horizon"]) == (planner_eval.PLANNER_NAME, 8, 4)
    assert "knows the map" in record["note"]
    r = record["starts"]
    assert r["n"] == 2 and len(r["ended_per_start"]) == 2 and all(1 <= s <= 20 for s in r["steps_per_start"])
    assert sum(record["failures"].values()) == r["n"] - r["reached"]
    # the record's episodes are the planner's own from those starts
    again = make_planner(exp.env, exp.params, samples=8, horizon=4).episodes(starts, batch=2)
    assert again["ended"] == r["ended_per_start"] and list(again["steps"]) == r["steps_per_start"]
    text = planner_eval.markdown_planner(record, {"variants": {"RFAC": {"pooled": {
        "reached": 1, "n": 2, "interval": (0.1, 0.9)}}}})
    assert "MPPI planner (knows the map)" in text and "a policy sees only its observation" in text
    assert f"| {r['reached']}/2 |" in text and "| RFAC (policy, pooled over seeds) | 1/2 |" in text


@pytest.mark.integration
def test_the_time_to_go_record_for_eval(smoke_planner_record):
    exp, starts, _ = smoke_planner_record
    record = planner_eval.planner_record(exp, starts, "time-to-go:1x0.5")
    assert (record["reward"], record["method"], record["cell"], record["heading_cell"]) == (
        planner_eval.TIME_TO_GO_NAME, "time-to-go", 1.0, 0.5)
    assert record["label"] == "time-to-go planner on 1 m x 0.5 rad cells" and "samples" not in record
    assert "value function is solved on the map" in record["note"]
    r = record["starts"]
    again = make_planner(exp.env, exp.params, method="time-to-go", cell=1.0, heading_cell=0.5).episodes(starts)
    assert again["ended"] == r["ended_per_start"] and list(again["steps"]) == r["steps_per_start"]
    text = planner_eval.markdown_planner(record, {})
    assert "the time-to-go planner (`jaxnav.planner`" in text and "| time-to-go planner (knows the map) |" in text


@pytest.mark.parametrize("setting, options", [
    ("128x30", {"method": "mppi", "samples": 128, "horizon": 30}),
    ("time-to-go", {"method": "time-to-go"}),
    ("Time-To-Go:0.5x0.2", {"method": "time-to-go", "cell": 0.5, "heading_cell": 0.2}),
])
def test_planner_settings_parse_to_make_planner_options(setting, options):
    assert planner_eval.parse_setting(setting) == options


@pytest.mark.parametrize("setting, message", [
    ("ttg", "SAMPLESxHORIZON \\(MPPI\\), e.g. 128x30, or time-to-go"),
    ("time-to-go:1", "time-to-go:CELLxHEADING_CELL"),
    ("time-to-go:0x0.2", "cell must be a finite number > 0"),
])
def test_bad_planner_settings_are_refused(setting, message):
    with pytest.raises(JaxnavError, match=message):
        planner_eval.parse_setting(setting)


@pytest.mark.integration
def test_eval_py_with_the_planner_and_high_headings(tmp_path):
    """eval.py --starts 2 --headings high --planner 8x4 on a two-episode smoke run: results.json records the
    heading range and the planner's row, and table8.md shows it with its note. (The training is of a shape
    tests/test_cli.py trains too, so one of them compiles it and the other loads it from the cache.)"""
    run = tmp_path / "run"
    assert cli.train_main(["--preset", "smoke", "--no-progress", "--no-evaluate", "--episodes", "2",
                           "--out", str(run)]) == 0
    assert cli.eval_main([str(run), "--no-figures", "--starts", "2", "--headings", "high", "--planner", "8x4",
                          "--out", str(tmp_path / "ev")]) == 0
    results = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert results["starts"]["headings"] == "high"
    assert all(math.pi < p[2] < 2 * math.pi for p in results["starts"]["poses"])
    assert results["planner"]["starts"]["n"] == 2 and results["planner"]["samples"] == 8
    report = (tmp_path / "ev" / "table8.md").read_text()
    assert "theta uniform in (π, 2π)" in report and "MPPI planner (knows the map)" in report
