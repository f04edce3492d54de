"""Throughput of the batched env step (the lidar is its hot path) on the paper and turtlebot3 maps.

    python benchmarks/bench_lidar.py [--envs 1024] [--iters 30] [--maps paper,turtlebot3]

Prints, per map, the number of real boxes in the map's cover, the box capacity, and steps/s of
``jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))``: batch calls per second and env-steps per second.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav


def _shared() -> Path:
    """The shared/ folder beside the repository, or $JAXNAV_SHARED."""
    here = Path(__file__).resolve().parents[2] / "shared"
    return here if here.exists() else Path(os.environ.get("JAXNAV_SHARED", here))


MAPS = {
    "paper": ("paper", None),
    # Inside the turtlebot3 arena no point is 0.5 m from every pillar, so validation is off there; a
    # collision simply auto-resets, and the scan costs the same.
    "turtlebot3": (str(_shared() / "maps" / "turtlebot3_world" / "map.yaml"),
                   ((-2.0, -0.5, 0.0), (0.5, 0.5, 0.0))),
}


def bench(name: str, num_envs: int, iters: int) -> dict:
    """Time ``iters`` batched steps of ``num_envs`` envs on map ``name``; returns counts and rates."""
    source, poses = MAPS[name]
    kwargs = {} if poses is None else {"start": poses[0], "target": poses[1], "validate": False}
    env, params = jaxnav.make(source, **kwargs)
    boxes = np.asarray(params.map.boxes)
    n_real = int(np.sum(boxes[:, 0] < boxes[:, 2]))
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (num_envs, 2), minval=-1.0, maxval=1.0)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    out = step(keys, state, actions, params)
    jax.block_until_ready(out)
    state = out[1]
    t0 = time.perf_counter()
    for _ in range(iters):
        out = step(keys, state, actions, params)
        state = out[1]
    jax.block_until_ready(out)
    dt = (time.perf_counter() - t0) / iters
    return {"map": name, "boxes": n_real, "capacity": params.map.box_capacity,
            "batch_steps_per_s": 1.0 / dt, "env_steps_per_s": num_envs / dt}


def main() -> None:
    """Parse the command line and print one line per map."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=1024)
    parser.add_argument("--iters", type=int, default=30)
    parser.add_argument("--maps", default="paper,turtlebot3")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {args.envs} envs, {args.iters} iters")
    for name in args.maps.split(","):
        r = bench(name, args.envs, args.iters)
        print(f"{r['map']:>11}: {r['boxes']:4d} boxes (capacity {r['capacity']:4d})  "
              f"{r['batch_steps_per_s']:8.1f} batch steps/s  {r['env_steps_per_s']:12,.0f} env-steps/s")


if __name__ == "__main__":
    main()
