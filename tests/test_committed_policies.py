"""The committed policies (policies/): each loads without a run directory and reproduces the outcomes
that policies/README.md states for it."""

from __future__ import annotations

import json

import pytest

import jaxnav
from jaxnav.experiment.evaluate import actor_policy, episodes_from, random_starts_for
from tests.shared_files import POLICIES

RECORDS = json.loads((POLICIES / "policies.json").read_text()) if (POLICIES / "policies.json").is_file() else []


def test_every_committed_policy_file_has_a_record_and_the_folder_stays_small():
    """Every .npz in policies/ is listed in policies.json (so README.md states its rates), and the folder
    keeps under issue 11's 3 MB."""
    assert RECORDS, "policies/policies.json is missing or empty"
    assert sorted(p.name for p in POLICIES.glob("*.npz")) == sorted(r["file"] for r in RECORDS)
    assert sum(p.stat().st_size for p in POLICIES.iterdir()) < 3 * 2 ** 20
    readme = (POLICIES / "README.md").read_text()
    assert all(f"`{r['file']}`" in readme for r in RECORDS)


@pytest.mark.parametrize("record", RECORDS, ids=[r["file"] for r in RECORDS])
def test_committed_policy_reproduces_its_recorded_outcomes(record):
    """From the paper start the episode ends as recorded; from the recorded random starts (eval.py's
    sampler, seed and margin) it reaches the target as often as recorded. Floating-point results may
    differ on another CPU, so a step count may move by a few and a borderline start or two may flip."""
    policy = jaxnav.load_policy(POLICIES / record["file"])
    assert (policy.meta.get("reward"), policy.meta.get("seed")) == (record["reward"], record["seed"])
    ep = policy.episode()
    assert ep["ended"] == record["paper_start"]["ended"]
    assert abs(ep["steps"] - record["paper_start"]["steps"]) <= 3
    starts = record.get("starts")
    if starts:
        poses = random_starts_for(policy.params, starts["n"], seed=starts["seed"], margin=starts["margin"])
        out = episodes_from(policy.env, actor_policy(policy.actor), policy.actor_params, policy.params, poses)
        reached = out["ended"].count("reached")
        assert abs(reached - starts["reached"]) <= 2
