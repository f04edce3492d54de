"""The committed policies (jaxnav/data/policies/): each loads without a run directory, is the policy of a published run,
and drives to the outcomes that policies.json records for it."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.experiment.build import make_env
from jaxnav.experiment.rundir import read_config
from jaxnav.policy import actor_policy
from jaxnav.rewards import reward_weights
from jaxnav.rollout import episodes_from, random_starts_for
from tests.shared_files import POLICIES, load_experiment

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
RECORDS = json.loads((POLICIES / "policies.json").read_text())
FOLDER_LIMIT = 5 * 2 ** 20  # bytes: the policies ship in the package (the six faithful ones and five remedy seeds fit)


def _published_run(record) -> tuple[Path, dict]:
    """The published folder whose results.json evaluated the policy's run, and that run's record there."""
    for results in sorted(RESULTS.glob("*/parts/*/results.json")) + sorted(RESULTS.glob("*/results.json")):
        data = json.loads(results.read_text())
        if data["run_dir"] == record["source_run"]:
            twin = record.get("twin_file") and next(r for r in RECORDS if r["file"] == record["twin_file"])
            reward = twin["reward"] if twin else record["reward"]  # a derived file's run is its twin's
            run = next(r for r in data["runs"] if (r["reward"], r["seed"]) == (reward, record["seed"]))
            return results.parent, {**data, "run": run}
    raise AssertionError(f"no published folder evaluated {record['source_run']}")


def test_every_policy_file_has_a_record_and_the_folder_stays_small():
    """Every .npz in jaxnav/data/policies/ has its record in policies.json and its row in README.md, and the folder
    stays small enough to ship."""
    assert sorted(p.name for p in POLICIES.glob("*.npz")) == sorted(r["file"] for r in RECORDS)
    assert sum(p.stat().st_size for p in POLICIES.iterdir()) < FOLDER_LIMIT
    readme = (POLICIES / "README.md").read_text()
    assert all(re.search(rf"^\| `{re.escape(r['file'])}` \|", readme, re.M) for r in RECORDS)


@pytest.mark.parametrize("record", RECORDS, ids=[r["file"] for r in RECORDS])
def test_a_policy_is_the_policy_of_a_published_run(record):
    """The file's header names the same run as its record; that run is published under docs/results, with the
    same environment (robot, observation, reward weights, map) and the paper-start outcome recorded here."""
    policy = jaxnav.load_policy(POLICIES / record["file"])
    meta = policy.meta
    for key in ("reward", "seed", "episodes_trained", "source_run", "training_command"):
        assert meta[key] == record[key], key
    folder, published = _published_run(record)
    run = published["run"]
    assert (run["ended"], run["steps"]) == (record["paper_start"]["ended"], record["paper_start"]["steps"])
    assert run["episodes_trained"] == record["episodes_trained"]
    starts = (published.get("starts") or {}).get("runs", [])
    start_run = next(r for r in starts if (r["reward"], r["seed"]) == (run["reward"], run["seed"]))
    assert start_run["reached"] == record["starts"]["reached"] and start_run["n"] == record["starts"]["n"]
    env, params = make_env(read_config(folder), [reward_weights(record["reward"])])
    assert policy.env == env
    for name in ("reward_weights", "start", "target", "max_steps", "min_linear_velocity", "path_margin",
                 "random_start_prob"):
        np.testing.assert_allclose(np.asarray(getattr(policy.params, name)), np.asarray(getattr(params, name)),
                                   atol=1e-6, err_msg=name)
    np.testing.assert_array_equal(np.asarray(policy.params.map.grid), np.asarray(params.map.grid))


@pytest.mark.parametrize("record", [r for r in RECORDS if r.get("twin_file")], ids=lambda r: r["file"])
def test_a_derived_policy_is_its_twins_actor(record):
    """A derived file (its twin's bonus never fired, so the runs are bit-identical) holds its twin's actor,
    weight for weight, under its own reward."""
    derived, twin = (jaxnav.load_policy(POLICIES / f) for f in (record["file"], record["twin_file"]))
    for a, b in zip(jax.tree_util.tree_leaves(derived.actor_params), jax.tree_util.tree_leaves(twin.actor_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(derived.params.reward_weights),
                                  reward_weights(record["reward"]))


@pytest.mark.parametrize("record", RECORDS, ids=[r["file"] for r in RECORDS])
@pytest.mark.integration
def test_a_policy_drives_to_its_recorded_outcomes(record):
    """From the paper start the episode ends as recorded; from the recorded random starts (the sampler's seed
    and margin) it reaches the target as often as recorded, the controller likewise. Another CPU's floating
    point may move a step count by a few or flip a borderline start."""
    policy = jaxnav.load_policy(POLICIES / record["file"])
    ep = policy.episode()
    assert ep["ended"] == record["paper_start"]["ended"]
    assert abs(int(ep["steps"]) - record["paper_start"]["steps"]) <= 3
    starts = record["starts"]
    poses = random_starts_for(policy.params, starts["n"], seed=starts["seed"], margin=starts["margin"])
    out = episodes_from(policy.env, actor_policy(policy.actor), policy.actor_params, policy.params, poses)
    assert abs(out["ended"].count("reached") - starts["reached"]) <= 2


@pytest.mark.slow
def test_the_remedy_beats_the_controller_from_1000_starts_as_recorded(capsys):
    """experiments/approach.py on the remedy's policy and the controller from the same 1000 random starts
    prints the counts recorded in docs/results/remedy/approach-1000-starts.md (about a minute)."""
    recorded = (RESULTS / "remedy" / "approach-1000-starts.md").read_text()
    assert load_experiment("approach").main([str(POLICIES / "remedy-seed0.npz"), "--starts", "1000"]) == 0
    printed = capsys.readouterr().out

    def counts(text):
        rows = [line.split("|")[1:4] for line in text.splitlines() if line.startswith("| ") and "---" not in line]
        return [(label.strip(), int(n), int(reached)) for label, n, reached in rows[1:]]

    assert counts(printed) == counts(recorded)
    assert printed.strip().splitlines()[-1] == recorded.strip().splitlines()[-1]  # the McNemar line
