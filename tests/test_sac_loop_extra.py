"""The loop across devices, and a learning test: SAC reaches a near target on a small map."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.experiment.runs import build_runs
from jaxnav.sac import SACConfig, Trainer
from jaxnav.sac.driver import fit

SHARDED_SCRIPT = textwrap.dedent("""
    import os
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax, numpy as np, jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer
    from jaxnav.sac.driver import fit
    assert len(jax.devices()) == 4, jax.devices()
    env, params = jaxnav.make("paper", max_steps=15)
    cfg = SACConfig(episodes=2, max_episode_steps=15, hidden=(8, 8), batch_size=8, chunk_steps=10)
    batched, keys, spec = build_runs(params, list(jaxnav.rewards.PAPER_REWARDS), [0, 1])
    assert len(spec) == 8
    sharded = Trainer(cfg, env, batched)
    assert sharded._sharding is not None and len(sharded._sharding.mesh.devices.flat) == 4
    s = fit(sharded, sharded.init(keys), progress=False).states
    assert len(s.obs.sharding.device_set) == 4, s.obs.sharding
    single = Trainer(cfg, env, batched, devices=jax.devices()[:1])
    assert single._sharding is None
    r = fit(single, single.init(keys), progress=False).states
    for a, b in zip(jax.tree_util.tree_leaves(s), jax.tree_util.tree_leaves(r)):
        # XLA may fuse float ops differently per shard shape
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-4)
    np.testing.assert_array_equal(np.asarray(s.metrics.done_reason), np.asarray(r.metrics.done_reason))
    np.testing.assert_array_equal(np.asarray(s.metrics.steps), np.asarray(r.metrics.steps))
    print("SHARDED-OK")
""")


@pytest.mark.integration
def test_eight_runs_on_four_devices_match_one_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    proc = subprocess.run([sys.executable, "-c", SHARDED_SCRIPT], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SHARDED-OK" in proc.stdout


@pytest.mark.slow
@pytest.mark.integration
def test_sac_learns_to_reach_a_near_target():
    """Small open map, target 1.5 m straight ahead, 30-step episodes: SAC learns to reach it."""
    small = jaxnav.maps.empty_map(6.0, 0.1)
    env, params = jaxnav.make(small, reward="RFAC", start=[2.0, 3.0, 0.0], target=[3.5, 3.0, 0.0], max_steps=30,
                              lidar_range=2.0)
    cfg = SACConfig(episodes=150, max_episode_steps=30, hidden=(64, 64), batch_size=64, chunk_steps=200)
    batched, keys, _ = build_runs(params, ["RFAC"], [0, 1, 2])
    trainer = Trainer(cfg, env, batched)
    states = fit(trainer, trainer.init(keys), progress=False).states
    reasons = np.asarray(jax.device_get(states.metrics.done_reason))
    reached = reasons == jaxnav.env.REACHED
    early, late = reached[:, :50].sum(axis=1), reached[:, -50:].sum(axis=1)
    assert late.max() >= 15, f"no seed learned to reach the target: early {early}, late {late}"
    assert late.sum() >= 3 * max(early.sum(), 1), f"success did not grow with training: early {early}, late {late}"
