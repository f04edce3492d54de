"""Throughput of the batched env step (the lidar is its hot path) on the paper and turtlebot3 maps.

    python benchmarks/bench_lidar.py [--envs 1024] [--samples 10] [--maps paper,turtlebot3]
                                     [--variant NAME=path/to/lidar.py ...]
    python benchmarks/bench_lidar.py --variant before=benchmarks/lidar_variants/broadcast_slab.py
    python benchmarks/bench_lidar.py --quick        # smoke test of the script: 4 envs, one sample, seconds

Times ``jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))`` at ``--envs`` envs and prints, per map
and lidar implementation, the real boxes in the map's cover, the box capacity, and steps/s: batch calls
per second and env-steps per second. Each ``--variant`` is a Python file defining ``cast_rays`` with
the signature of ``jaxnav.lidar.cast_rays`` (``benchmarks/lidar_variants/`` holds the original
broadcast version, kept to reproduce the before/after measurement); it replaces the packaged one while that variant is
traced. All variants are compiled first, then timed in turn, interleaved, ``--samples`` times; the
best sample is the figure of merit on a shared machine (the median is printed too).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
import sys
from pathlib import Path

import jax
import numpy as np

import jaxnav
from jaxnav import lidar


# The TurtleBot3 map vendored with the tests (Apache-2.0, tests/data/turtlebot3_world/README.md).
TURTLEBOT3_MAP = Path(__file__).resolve().parents[1] / "tests" / "data" / "turtlebot3_world" / "map.yaml"


# Inside the turtlebot3 arena no point is 0.5 m from every pillar, so validation is off there; a
# collision simply auto-resets, and the scan costs the same.
MAPS = {
    "paper": ("paper", None),
    "turtlebot3": (str(TURTLEBOT3_MAP),
                   ((-2.0, -0.5, 0.0), (0.5, 0.5, 0.0))),
}


def _load_variant(spec: str):
    """(name, cast_rays) from ``NAME=path``."""
    name, _, path = spec.partition("=")
    module_spec = importlib.util.spec_from_file_location(f"lidar_variant_{name}", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return name, module.cast_rays


def _compiled_step(map_name: str, num_envs: int, cast_rays):
    """(compiled batched step, its arguments, params) on ``map_name`` with ``cast_rays`` as the lidar."""
    source, poses = MAPS[map_name]
    kwargs = {} if poses is None else {"start": poses[0], "target": poses[1], "validate": False}
    env, params = jaxnav.make(source, **kwargs)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (num_envs, 2), minval=-1.0, maxval=1.0)
    packaged = lidar.cast_rays
    lidar.cast_rays = cast_rays
    try:
        step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None))).lower(keys, state, actions, params).compile()
    finally:
        lidar.cast_rays = packaged
    return step, (keys, state, actions, params), params


def _time_once(step, args, calls: int = 3) -> float:
    """Seconds per call of ``step`` over ``calls`` back-to-back calls (after one untimed call)."""
    jax.block_until_ready(step(*args))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = step(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls


def main(argv: list[str] | None = None) -> int:
    """Parse the command line, compile every (map, variant), time them interleaved, print a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=None, help="batched envs (default 1024; quick 4)")
    parser.add_argument("--samples", type=int, default=None, help="timed samples of each (default 10; quick 1)")
    parser.add_argument("--maps", default="paper,turtlebot3")
    parser.add_argument("--variant", action="append", default=[], help="NAME=path/to/lidar.py")
    parser.add_argument("--quick", action="store_true", help="smoke test of the script: 4 envs, one sample")
    args = parser.parse_args(argv)
    args.envs = args.envs or (4 if args.quick else 1024)
    args.samples = args.samples or (1 if args.quick else 10)
    unknown = sorted(set(args.maps.split(",")) - set(MAPS))
    if unknown:
        parser.error(f"--maps: unknown map {unknown[0]!r} (maps: {', '.join(MAPS)})")
    variants = [("current", lidar.cast_rays)] + [_load_variant(v) for v in args.variant]
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {os.cpu_count()} cpus, {args.envs} envs, "
          f"load {os.getloadavg()[0]:.1f}")
    runs = {}
    for map_name in args.maps.split(","):
        for name, cast_rays in variants:
            runs[map_name, name] = _compiled_step(map_name, args.envs, cast_rays)
    samples = {key: [] for key in runs}
    for _ in range(args.samples):
        for key, (step, step_args, _) in runs.items():
            samples[key].append(_time_once(step, step_args))
    for (map_name, name), (_, _, params) in runs.items():
        boxes = np.asarray(params.map.boxes)
        n_real = int(np.sum(boxes[:, 0] < boxes[:, 2]))
        best, median = min(samples[map_name, name]), float(np.median(samples[map_name, name]))
        print(f"{map_name:>11} {name:>10}: {n_real:4d} boxes (capacity {params.map.box_capacity:4d})  "
              f"best {best * 1e3:7.2f} ms = {1 / best:7.1f} batch steps/s = {args.envs / best:11,.0f} env-steps/s"
              f"  (median {median * 1e3:7.2f} ms)")
    print(f"load after {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
