"""Environment throughput: jaxnav vs jaxmarl's JaxNav vs the plain NumPy reference, in one run.

What is measured: environment steps per second with uniformly random actions, at several numbers of
parallel environments (default 1, 64, 1024, 4096).

* ours: ``jaxnav.make("paper")`` (25 m x 25 m, 0.1 m cells, 36 beams, 20 m range), ``jit`` of a
  ``lax.scan`` over ``--steps`` steps of ``vmap(env.step)`` (auto-reset included); the map and params
  are passed as traced arguments, the way a trainer uses them.
* JaxNav: ``jaxmarl.environments.jaxnav.JaxNav`` configured as close to ours as it allows: 1 agent,
  our paper map as its ``Grid-Rand-Poly-Single`` map at ``cell_size=0.1`` (250 x 250 cells = 25 m), 36
  beams over the full circle, 20 m range sampled every 0.05 m (``lidar_range_resolution``, 400 points
  per beam), v and omega in [-1, 1] with no acceleration limit, dt 0.1 s, 300 steps, and the fixed
  start (15, 15, pi/2) / goal (5, 5) given to ``step`` as ``reset_state`` (its own random reset assumes
  1 m cells). Same jit/scan/vmap driver, ``--jaxmarl-steps`` steps per call.
* NumPy: ``tests/numpy_reference.py: NumpyNavEnv`` on the same grid; N environments are a Python loop
  over N instances (reset on terminated/truncated); each batch size runs for at most ``--steps`` sweeps
  and at most ``--numpy-seconds`` seconds, and the steps actually executed are counted.

Each JAX measurement compiles first (trace + lower + compile, timed separately), runs once to warm up,
then ``--repeats`` timed samples, each of enough back-to-back calls (``block_until_ready`` on each)
to last ``--min-time`` seconds; the table reports the best sample (least disturbed by other processes
on a shared machine) and the median.

jaxmarl is not a dependency of the package: jaxmarl 0.2.0 needs gymnax, which pins gymnasium<1.4 and
jax<0.12, so installing it into the main environment would replace its gymnasium. It lives in a venv
that reuses the main environment's jax/jaxlib/flax (same XLA build for both measurements)::

    python -m venv --system-site-packages ~/venvs/jaxmarl
    ~/venvs/jaxmarl/bin/pip install jaxmarl==0.2.0

If ``jaxmarl`` is importable by this interpreter the JaxNav part runs in-process; otherwise it runs
in a subprocess of ``--jaxmarl-python`` (default: ``$JAXMARL_PYTHON``).

Usage::

    python benchmarks/env_throughput.py                 # full run, prints the tables
    python benchmarks/env_throughput.py --record        # ... and updates benchmarks/RESULTS.md
    python benchmarks/env_throughput.py --quick         # smoke test (small batches, few steps)
"""

from __future__ import annotations

import argparse
import copy
import datetime as _dt
import importlib.util
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (REPO, command_line, cpu_model, git_state, load_average, positive_int_list,  # noqa: E402
                     write_section)
RESULTS_PATH = REPO / "benchmarks" / "RESULTS.md"
NUMPY_REFERENCE = REPO / "tests" / "numpy_reference.py"
SECTION_BEGIN = "<!-- env_throughput:begin (written by benchmarks/env_throughput.py --record) -->"
SECTION_END = "<!-- env_throughput:end -->"
TARGET_RATIO, TARGET_BATCH = 100.0, 1024  # the target: ours >= 100x JaxNav at 1024 envs

# The paper task (SPEC sections 1-2, Table 6), shared by the three implementations.
START = (15.0, 15.0, float(np.pi / 2))
TARGET = (5.0, 5.0, float(3 * np.pi / 2))
NUM_BEAMS, MAX_RANGE, DT, MAX_STEPS = 36, 20.0, 0.1, 300
JAXMARL_RANGE_RESOLUTION = 0.05


def log(msg: str) -> None:
    """Progress message on stderr (stdout carries only the tables)."""
    print(f"[env_throughput] {msg}", file=sys.stderr, flush=True)


parse_batch_sizes = positive_int_list("batch sizes")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-sizes", type=parse_batch_sizes, default=None,
                   help="comma-separated numbers of parallel envs (default 1,64,1024,4096; quick: 1,64)")
    p.add_argument("--steps", type=int, default=None,
                   help="scan length for ours, and the max sweeps for NumPy (default 100; quick: 10)")
    p.add_argument("--jaxmarl-steps", type=int, default=None,
                   help="scan length for JaxNav, which is ~100x slower (default 20; quick: 5)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed calls per measurement after the warm-up (default 3; quick: 1)")
    p.add_argument("--min-time", type=float, default=None,
                   help="a JAX timed sample repeats the call until it lasts this many seconds (default 0.5; "
                        "quick: 0.1)")
    p.add_argument("--numpy-seconds", type=float, default=None,
                   help="time budget per batch size for the NumPy loop (default 5; quick: 1)")
    p.add_argument("--seed", type=int, default=0, help="random seed for the actions")
    p.add_argument("--skip-jaxmarl", action="store_true", help="do not measure jaxmarl's JaxNav")
    p.add_argument("--skip-numpy", action="store_true", help="do not measure the NumPy reference")
    p.add_argument("--jaxmarl-python", default=None,
                   help="interpreter with jaxmarl installed; the JaxNav part runs in a subprocess of it "
                        "(default: in-process if jaxmarl is importable, else $JAXMARL_PYTHON)")
    p.add_argument("--jaxmarl-timeout", type=float, default=3600.0,
                   help="seconds before the JaxNav subprocess is abandoned (default 3600)")
    p.add_argument("--quick", action="store_true", help="smoke-test mode: small batches, few steps, 1 repeat")
    p.add_argument("--record", action="store_true",
                   help=f"write/update the env-throughput section of {RESULTS_PATH.relative_to(REPO)}")
    p.add_argument("--results", type=Path, default=RESULTS_PATH, help="the results file that --record updates")
    p.add_argument("--json", type=Path, default=None, help="also write all raw measurements to this JSON file")
    # Internal: the JaxNav measurement run inside the jaxmarl interpreter.
    p.add_argument("--worker", choices=["jaxmarl"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--grid", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--resolution", type=float, default=0.1, help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    return p


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the defaults that depend on --quick and validate the numbers."""
    quick = args.quick
    if args.batch_sizes is None:
        args.batch_sizes = [1, 64] if quick else [1, 64, 1024, 4096]
    if args.steps is None:
        args.steps = 10 if quick else 100
    if args.jaxmarl_steps is None:
        args.jaxmarl_steps = 5 if quick else 20
    if args.repeats is None:
        args.repeats = 1 if quick else 3
    if args.min_time is None:
        args.min_time = 0.1 if quick else 0.5
    if args.numpy_seconds is None:
        args.numpy_seconds = 1.0 if quick else 5.0
    for name in ("steps", "jaxmarl_steps", "repeats"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be at least 1")
    if args.numpy_seconds <= 0:
        raise SystemExit("--numpy-seconds must be positive")
    return args


# -- machine description --------------------------------------------------------------------------

def load_note(load: str, cores: int | None) -> str | None:
    """A warning when the 1-minute load average exceeds half the cores (other work was running)."""
    try:
        one_minute = float(load.split("load average")[-1].strip(": ").split(",")[0])
    except (ValueError, IndexError):
        try:
            one_minute = float(load.split()[1])  # "loadavg 0.10 0.20 ..."
        except (ValueError, IndexError):
            return None
    if cores and one_minute > 0.5 * cores:
        return (f"**The machine was busy (1-min load {one_minute:g} on {cores} cores): these numbers are "
                f"indicative only; rerun the command on a quiet machine.**")
    return None


def jax_info() -> dict:
    """Versions and backend of the jax in this interpreter."""
    import jax
    import jaxlib

    return {"jax": jax.__version__, "jaxlib": getattr(jaxlib, "__version__", "?"),
            "backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]}


def machine_info() -> dict:
    """CPU model, core counts, Python/NumPy/jax versions and the backend of this machine."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {"cpu": cpu_model(), "logical_cores": os.cpu_count(), "usable_cores": usable,
            "python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
            **jax_info()}


# -- the JAX driver shared by ours and JaxNav -----------------------------------------------------

def summarize(batch: int, steps: int, compile_s: float, times: list[float], calls: int) -> dict:
    """Steps/s (best and median over the timed samples) of one measurement."""
    env_steps = batch * steps
    return {"batch": batch, "steps": steps, "env_steps_per_call": env_steps, "compile_s": compile_s,
            "calls_per_sample": calls, "call_s": times, "steps_per_s": env_steps / min(times),
            "steps_per_s_median": env_steps / statistics.median(times)}


def time_jax_rollout(rollout, args: tuple, batch: int, steps: int, repeats: int, seed: int,
                     min_time: float) -> dict:
    """Compile ``rollout(key, *args)`` (timed), warm it up, then take ``repeats`` timed samples.

    A sample is enough back-to-back calls (each blocked on) to last ``min_time`` seconds, so that
    sub-millisecond calls at small batch sizes are not dominated by timer and dispatch noise.
    """
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(jax.random.key(seed), *args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(jax.random.key(seed), *args))  # warm-up
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(jax.random.key(seed + 1), *args))
    calls = max(1, min(10_000, math.ceil(min_time / max(time.perf_counter() - t0, 1e-6))))
    times = []
    for r in range(repeats):
        keys = [jax.random.key(seed + 2 + r * calls + i) for i in range(calls)]
        t0 = time.perf_counter()
        for key in keys:
            out = compiled(key, *args)
            jax.block_until_ready(out)
        times.append((time.perf_counter() - t0) / calls)
    checksum = float(np.asarray(out[-1]))
    if not np.isfinite(checksum):
        raise FloatingPointError(f"non-finite checksum {checksum} at batch {batch}")
    return summarize(batch, steps, compile_s, times, calls)


def scan_rollout(step_batch, num_steps: int):
    """A function (key, state, *extra) -> (state, checksum) scanning ``num_steps`` batched random steps.

    ``step_batch(keys, state, actions, *extra) -> (obs, state, reward)``; the checksum sums rewards and
    observations so that nothing the step computes can be dropped as dead code.
    """
    import jax
    import jax.numpy as jnp

    def rollout(key, state, *extra):
        """Scan ``num_steps`` steps of uniformly random actions in [-1, 1]^2 over the whole batch."""
        batch = jax.tree_util.tree_leaves(state)[0].shape[0]

        def body(carry, _):
            """One batched step: fresh keys and actions, step, fold outputs into the checksum."""
            key, state, acc = carry
            key, k_act, k_step = jax.random.split(key, 3)
            actions = jax.random.uniform(k_act, (batch, 2), minval=-1.0, maxval=1.0)
            obs, state, reward = step_batch(jax.random.split(k_step, batch), state, actions, *extra)
            acc = acc + jnp.sum(reward) + jnp.sum(obs)
            return (key, state, acc), None

        (_, state, acc), _ = jax.lax.scan(body, (key, state, jnp.zeros((), jnp.float32)), None,
                                          length=num_steps)
        return state, acc

    return rollout


# -- ours -----------------------------------------------------------------------------------------

def paper_env():
    """``jaxnav.make("paper")`` with its configuration checked against the benchmark's description."""
    import jaxnav

    env, params = jaxnav.make("paper")
    resolution = float(params.map.resolution)
    assert env.num_beams == NUM_BEAMS and abs(float(params.lidar_range) - MAX_RANGE) < 1e-6, "not the paper lidar"
    assert abs(resolution - 0.1) < 1e-6 and params.map.shape == (250, 250), "not the 0.1 m paper map"
    return env, params


def bench_ours(batch_sizes: list[int], steps: int, repeats: int, seed: int, min_time: float) -> list[dict]:
    """Steps/s of jaxnav's paper env at each batch size."""
    import jax

    env, params = paper_env()
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def step_batch(keys, state, actions, params):
        """Batched jaxnav step with auto-reset, params shared (traced) across the batch."""
        obs, state, reward, _, _, _ = step(keys, state, actions, params)
        return obs, state, reward

    rows = []
    for batch in batch_sizes:
        log(f"ours: {batch} envs x {steps} steps")
        try:
            _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(seed), batch), params)
            row = time_jax_rollout(scan_rollout(step_batch, steps), (state, params), batch, steps, repeats, seed,
                                   min_time)
        except Exception as exc:  # keep the other measurements when one batch size fails (e.g. memory)
            log(f"ours failed at {batch} envs: {exc!r}")
            row = {"batch": batch, "steps": steps, "error": repr(exc)[:300]}
        rows.append(row)
        log(f"ours: {row.get('steps_per_s', float('nan')):,.0f} steps/s")
    return rows


# -- jaxmarl's JaxNav -----------------------------------------------------------------------------

def make_jaxmarl_env(grid: np.ndarray, resolution: float):
    """JaxNav with 1 agent, our map at ``resolution``, 36 beams, 20 m at 0.05 m, and the fixed start/goal state."""
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.jaxnav import JaxNav
    from jaxmarl.environments.jaxnav.jaxnav_env import EnvInstance

    rows = [" ".join(str(int(v)) for v in row) for row in np.asarray(grid, np.int32)]  # row 0 = y bottom
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = JaxNav(num_agents=1, act_type="Continuous", map_id="Grid-Rand-Poly-Single",
                     map_params={"map_data": rows, "cell_size": resolution},
                     lidar_num_beams=NUM_BEAMS, lidar_max_range=MAX_RANGE,
                     lidar_range_resolution=JAXMARL_RANGE_RESOLUTION, lidar_angle_factor=1.0,
                     min_v=-1.0, max_v=1.0, max_w=1.0, max_v_acc=1e6, max_w_acc=1e6,
                     dt=DT, max_steps=MAX_STEPS, goal_radius=0.5)
    map_data = jnp.asarray(env.map_obj.sample_map(jax.random.key(0)))  # its own (int32) copy of our grid
    assert map_data.shape == grid.shape and bool(jnp.all((map_data == 1) == jnp.asarray(grid, bool)))
    instance = EnvInstance(agent_pos=jnp.array([START[:2]], jnp.float32),
                           agent_theta=jnp.array([START[2]], jnp.float32),
                           goal_pos=jnp.array([TARGET[:2]], jnp.float32), map_data=map_data,
                           rew_lambda=jnp.float32(env.rew_lambda))
    _, reset_state = env.set_env_instance(instance)
    return env, reset_state


def jaxmarl_config(env) -> dict:
    """The JaxNav settings that matter for the comparison, read back from the env object."""
    m = env.map_obj
    return {"num_agents": env.num_agents, "map_id": "Grid-Rand-Poly-Single", "cell_size": float(m.cell_size),
            "map_cells": [int(m.width), int(m.height)],
            "map_metres": [float(m.width * m.cell_size), float(m.height * m.cell_size)],
            "lidar_num_beams": int(env.lidar_num_beams), "lidar_max_range": float(env.lidar_max_range),
            "lidar_range_resolution": float(env.lidar_range_resolution),
            "lidar_samples_per_beam": int(env.lidar_ranges.shape[0]),
            "lidar_angles": "linspace(-pi, pi, 36) + heading", "v_range": [env.min_v, env.max_v],
            "w_range": [-env.max_w, env.max_w], "dt": env.dt, "max_steps": env.max_steps,
            "agent_radius": env.rad, "reset": "fixed start (15, 15, pi/2), goal (5, 5) via step(reset_state=)"}


def bench_jaxmarl(grid: np.ndarray, resolution: float, batch_sizes: list[int], steps: int, repeats: int,
                  seed: int, min_time: float) -> dict:
    """Steps/s of jaxmarl's JaxNav at each batch size, with its configuration and versions."""
    import importlib.metadata

    import jax
    import jax.numpy as jnp

    warnings.filterwarnings("ignore", category=FutureWarning)  # jaxmarl's bool scatter in its lidar
    env, reset_state = make_jaxmarl_env(grid, resolution)
    agent = env.agents[0]

    def step_one(key, state, action, reset_state):
        """One JaxNav step with auto-reset to the fixed start state."""
        obs, state, reward, _, _ = env.step(key, state, {agent: action}, reset_state=reset_state)
        return obs[agent], state, reward[agent]

    step_batch = jax.vmap(step_one, in_axes=(0, 0, 0, None))
    rows = []
    for batch in batch_sizes:
        log(f"JaxNav: {batch} envs x {steps} steps")
        try:
            state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,) + jnp.shape(x)),
                                           reset_state)
            row = time_jax_rollout(scan_rollout(step_batch, steps), (state, reset_state), batch, steps,
                                   repeats, seed, min_time)
        except Exception as exc:  # keep the other measurements when one batch size fails (e.g. memory)
            log(f"JaxNav failed at {batch} envs: {exc!r}")
            row = {"batch": batch, "steps": steps, "error": repr(exc)[:300]}
        rows.append(row)
        log(f"JaxNav: {row.get('steps_per_s', float('nan')):,.0f} steps/s")
    return {"rows": rows, "config": jaxmarl_config(env), "jaxmarl": importlib.metadata.version("jaxmarl"),
            "python": sys.executable, **jax_info()}


def jaxmarl_python(args: argparse.Namespace) -> str | None:
    """The interpreter for the JaxNav part: None for in-process, else a path (see --jaxmarl-python)."""
    if args.jaxmarl_python:
        return args.jaxmarl_python
    if importlib.util.find_spec("jaxmarl") is not None:
        return None
    if os.environ.get("JAXMARL_PYTHON"):
        return os.environ["JAXMARL_PYTHON"]
    raise RuntimeError("jaxmarl is not importable here and no --jaxmarl-python / $JAXMARL_PYTHON was given; "
                       "see the docstring of benchmarks/env_throughput.py for the venv command")


def run_jaxmarl(args: argparse.Namespace, grid: np.ndarray, resolution: float) -> dict:
    """Measure JaxNav in-process or in a subprocess of the jaxmarl interpreter; errors become a result."""
    try:
        python = jaxmarl_python(args)
    except RuntimeError as exc:
        log(str(exc))
        return {"error": str(exc), "rows": []}
    if python is None:
        log("JaxNav: jaxmarl is importable, measuring in-process")
        try:
            return {"mode": "in-process", **bench_jaxmarl(grid, resolution, args.batch_sizes, args.jaxmarl_steps,
                                                          args.repeats, args.seed, args.min_time)}
        except Exception as exc:
            log(f"JaxNav failed: {exc!r}")
            return {"error": repr(exc)[:500], "rows": []}
    with tempfile.TemporaryDirectory(prefix="env_throughput_") as tmp:
        grid_path, out_path = Path(tmp) / "grid.npy", Path(tmp) / "jaxmarl.json"
        np.save(grid_path, np.asarray(grid, bool))
        cmd = [python, str(Path(__file__).resolve()), "--worker", "jaxmarl", "--grid", str(grid_path),
               "--resolution", repr(resolution), "--worker-out", str(out_path),
               "--batch-sizes", ",".join(map(str, args.batch_sizes)), "--jaxmarl-steps", str(args.jaxmarl_steps),
               "--repeats", str(args.repeats), "--seed", str(args.seed), "--min-time", repr(args.min_time)]
        log(f"JaxNav: running in a subprocess of {python}")
        try:
            proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, timeout=args.jaxmarl_timeout)
        except (OSError, subprocess.TimeoutExpired) as exc:
            log(f"JaxNav subprocess failed: {exc!r}")
            return {"error": repr(exc)[:500], "rows": [], "python": python}
        if proc.returncode != 0 or not out_path.exists():
            msg = f"JaxNav subprocess exited with status {proc.returncode}"
            log(msg)
            return {"error": msg, "rows": [], "python": python}
        return {"mode": "subprocess", **json.loads(out_path.read_text())}


def jaxmarl_worker(args: argparse.Namespace) -> int:
    """--worker jaxmarl: measure JaxNav on the given grid and write the JSON result."""
    grid = np.load(args.grid)
    result = bench_jaxmarl(grid, args.resolution, args.batch_sizes, args.jaxmarl_steps, args.repeats, args.seed,
                           args.min_time)
    args.worker_out.write_text(json.dumps(result))
    return 0


# -- the NumPy reference --------------------------------------------------------------------------

def load_numpy_reference():
    """The ``NumpyNavEnv`` class from tests/numpy_reference.py (loaded by path; tests is not a package)."""
    spec = importlib.util.spec_from_file_location("jaxnav_numpy_reference", NUMPY_REFERENCE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.NumpyNavEnv


def bench_numpy(grid: np.ndarray, resolution: float, batch_sizes: list[int], steps: int, seconds: float,
                seed: int) -> dict:
    """Steps/s of N NumpyNavEnv instances stepped in a Python loop, bounded by sweeps and seconds."""
    NumpyNavEnv = load_numpy_reference()
    proto = NumpyNavEnv(np.asarray(grid, bool), resolution=resolution, start=START, target=TARGET,
                        num_beams=NUM_BEAMS, max_range=MAX_RANGE, dt=DT, max_steps=MAX_STEPS)
    proto.reset()
    # Instances share the (read-only) grid and other big arrays; all small state is copied.
    shared = {id(v): v for v in vars(proto).values() if isinstance(v, np.ndarray) and v.size > 4096}
    rng = np.random.default_rng(seed)
    rows = []
    for batch in batch_sizes:
        log(f"NumPy: {batch} envs, up to {steps} sweeps or {seconds:g} s")
        envs = [copy.deepcopy(proto, dict(shared)) for _ in range(batch)]
        executed, resets = 0, 0
        t0 = time.perf_counter()
        deadline = t0 + seconds
        for _ in range(steps):
            actions = rng.uniform(-1.0, 1.0, size=(batch, 2))
            for env, action in zip(envs, actions):
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    env.reset()
                    resets += 1
                executed += 1
                if time.perf_counter() > deadline:
                    break
            else:
                continue
            break
        elapsed = time.perf_counter() - t0
        rows.append({"batch": batch, "env_steps": executed, "seconds": elapsed, "resets": resets,
                     "complete_sweeps": executed // batch, "steps_per_s": executed / elapsed})
        log(f"NumPy: {executed / elapsed:,.0f} steps/s ({executed} steps in {elapsed:.2f} s)")
    return {"rows": rows, "class": "tests/numpy_reference.py:NumpyNavEnv", "dtype": "float64"}


# -- reporting ------------------------------------------------------------------------------------

def _by_batch(rows: list[dict]) -> dict[int, dict]:
    """Index measurement rows by batch size."""
    return {row["batch"]: row for row in rows}


def _fmt_rate(row: dict | None, key: str = "steps_per_s") -> str:
    """A steps/s cell: thousands separators, 'failed' or '-' (not measured)."""
    if row is None:
        return "-"
    if "error" in row:
        return "failed"
    value = row[key]
    return f"{value:,.0f}" if value >= 100 else f"{value:,.1f}"


def _fmt_ratio(a: dict | None, b: dict | None) -> str:
    """The ratio of two steps/s cells, or '-' when either is missing."""
    if a is None or b is None or "error" in a or "error" in b:
        return "-"
    r = a["steps_per_s"] / b["steps_per_s"]
    return f"{r:,.0f}x" if r >= 10 else f"{r:.2f}x"


def _fmt_seconds(row: dict | None, key: str) -> str:
    """A seconds cell with two decimals, or '-'."""
    if row is None or "error" in row or key not in row:
        return "-"
    return f"{row[key]:.2f}"


def target_verdict(results: dict) -> str:
    """Whether the issue's target (ours >= 100x JaxNav steps/s at 1024 envs) was met in this run."""
    ours = _by_batch(results["ours"]).get(TARGET_BATCH)
    theirs = _by_batch(results.get("jaxmarl", {}).get("rows", [])).get(TARGET_BATCH)
    if ours is None or theirs is None or "error" in ours or "error" in theirs:
        return f"target (ours >= {TARGET_RATIO:.0f}x JaxNav at {TARGET_BATCH} envs): not measured in this run"
    ratio = ours["steps_per_s"] / theirs["steps_per_s"]
    met = "MET" if ratio >= TARGET_RATIO else "NOT MET"
    return f"target (ours >= {TARGET_RATIO:.0f}x JaxNav at {TARGET_BATCH} envs): {met} ({ratio:,.0f}x)"


def format_tables(results: dict) -> str:
    """The Markdown tables: steps/s and ratios (best call), then compile times and medians."""
    ours = _by_batch(results["ours"])
    jm = _by_batch(results.get("jaxmarl", {}).get("rows", []))
    npy = _by_batch(results.get("numpy", {}).get("rows", []))
    lines = ["| envs | ours steps/s | JaxNav steps/s | NumPy steps/s | ours / JaxNav | ours / NumPy |",
             "|---:|---:|---:|---:|---:|---:|"]
    for b in results["batch_sizes"]:
        lines.append(f"| {b} | {_fmt_rate(ours.get(b))} | {_fmt_rate(jm.get(b))} | {_fmt_rate(npy.get(b))} | "
                     f"{_fmt_ratio(ours.get(b), jm.get(b))} | {_fmt_ratio(ours.get(b), npy.get(b))} |")
    lines += ["", "| envs | ours compile s | JaxNav compile s | ours median steps/s | JaxNav median steps/s "
                  "| NumPy steps timed |",
              "|---:|---:|---:|---:|---:|---:|"]
    for b in results["batch_sizes"]:
        n = npy.get(b)
        timed = "-" if n is None else f"{n['env_steps']:,} in {n['seconds']:.1f} s"
        lines.append(f"| {b} | {_fmt_seconds(ours.get(b), 'compile_s')} | {_fmt_seconds(jm.get(b), 'compile_s')} | "
                     f"{_fmt_rate(ours.get(b), 'steps_per_s_median')} | "
                     f"{_fmt_rate(jm.get(b), 'steps_per_s_median')} | {timed} |")
    return "\n".join(lines)


def format_record(results: dict) -> str:
    """The RESULTS.md section: table, verdict, machine, load, configuration and the exact command."""
    m, a = results["machine"], results["args"]
    jm = results.get("jaxmarl", {})
    lines = [SECTION_BEGIN, "## Environment throughput (env steps/s, uniformly random actions)", ""]
    if a["quick"]:
        lines += ["**QUICK MODE (smoke test): not a measurement to quote.**", ""]
    note = load_note(results["load_before"], m["usable_cores"])
    if note:
        lines += [note, ""]
    lines += [format_tables(results), "", f"**{target_verdict(results)}.**", "",
              f"- Command: `{results['command']}`, run from the repository root ({results['date']})",
              f"- Code: commit {results['commit']}",
              f"- Machine: {m['cpu']}; {m['logical_cores']} logical cores ({m['usable_cores']} usable); "
              f"jax {m['jax']} / jaxlib {m['jaxlib']}, backend `{m['backend']}`; Python {m['python']}; "
              f"NumPy {m['numpy']}",
              f"- Load before: `{results['load_before']}`",
              f"- Load after: `{results['load_after']}`",
              "  (the machine is shared; steps/s is the best of the timed samples, the median is in the "
              "second table)",
              f"- Timing: jit(lax.scan(vmap(step))) with auto-reset, {a['steps']} steps per call for ours and "
              f"{a['jaxmarl_steps']} for JaxNav; compile (trace + lower + compile) timed separately; one "
              f"warm-up call, then {a['repeats']} timed samples, each of back-to-back calls (block_until_ready on "
              f"each) lasting at least {a['min_time']:g} s.",
              "- ours: `jaxnav.make(\"paper\")`, 25 m x 25 m at 0.1 m cells (250 x 250), 36 beams, 20 m, "
              "exact box lidar; map/params passed as traced arguments."]
    if "config" in jm:
        c = jm["config"]
        lines.append(
            f"- JaxNav: jaxmarl {jm['jaxmarl']} ({jm.get('mode')}, jax {jm.get('jax')}, backend "
            f"`{jm.get('backend')}`): {c['num_agents']} agent, `{c['map_id']}` with our paper grid at "
            f"cell_size {c['cell_size']:g} ({c['map_cells'][0]} x {c['map_cells'][1]} cells = "
            f"{c['map_metres'][0]:g} m x {c['map_metres'][1]:g} m), {c['lidar_num_beams']} beams "
            f"({c['lidar_angles']}), {c['lidar_max_range']:g} m sampled every {c['lidar_range_resolution']} m "
            f"({c['lidar_samples_per_beam']} points per beam, hit = first sample in an occupied cell), "
            f"v in {c['v_range']}, omega in {c['w_range']}, "
            f"no acceleration limit, dt {c['dt']}, {c['max_steps']} steps, {c['reset']}.")
        lines.append("  jaxmarl is not a package dependency (its gymnax pins gymnasium<1.4); it is installed "
                     "in a venv sharing the main jax: `python -m venv --system-site-packages "
                     "~/venvs/jaxmarl && ~/venvs/jaxmarl/bin/pip install jaxmarl==0.2.0`, used via "
                     "`--jaxmarl-python` (default: that venv).")
    elif "error" in jm:
        lines.append(f"- JaxNav: not measured ({jm['error']}).")
    npy = results.get("numpy")
    if npy:
        lines.append(f"- NumPy: `{npy['class']}` ({npy['dtype']}, brute-force lidar over every occupied "
                     f"cell), N instances stepped in a Python loop, at most {a['steps']} sweeps or "
                     f"{a['numpy_seconds']:g} s per batch size.")
    lines.append(SECTION_END)
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the measurements, print the tables and optionally record them."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = resolve_defaults(build_parser().parse_args(argv))
    if args.worker == "jaxmarl":
        return jaxmarl_worker(args)

    load_before = load_average()
    log(f"load before: {load_before}")
    env, params = paper_env()
    grid = np.asarray(params.map.grid, bool)
    resolution = float(params.map.resolution)
    del env, params
    results = {"command": command_line(__file__, argv),
               "commit": git_state(["jaxnav", "benchmarks/env_throughput.py", "tests/numpy_reference.py"]),
               "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "machine": machine_info(), "load_before": load_before, "batch_sizes": args.batch_sizes,
               "args": {k: v for k, v in vars(args).items() if k in (
                   "steps", "jaxmarl_steps", "repeats", "min_time", "numpy_seconds", "seed", "quick")}}
    results["ours"] = bench_ours(args.batch_sizes, args.steps, args.repeats, args.seed, args.min_time)
    if not args.skip_jaxmarl:
        results["jaxmarl"] = run_jaxmarl(args, grid, resolution)
    if not args.skip_numpy:
        results["numpy"] = bench_numpy(grid, resolution, args.batch_sizes, args.steps, args.numpy_seconds,
                                       args.seed)
    results["load_after"] = load_average()
    log(f"load after: {results['load_after']}")

    m = results["machine"]
    print(f"\nEnv steps/s, random actions - {m['cpu']}, {m['usable_cores']} cores, jax {m['jax']} "
          f"({m['backend']}); best of {args.repeats} timed samples\n")
    print(format_tables(results))
    print(f"\n{target_verdict(results)}")
    print(f"load before: {load_before}\nload after:  {results['load_after']}")
    note = load_note(load_before, m["usable_cores"])
    if note:
        print(note.strip("*"))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    if args.record:
        write_section(args.results, format_record(results), SECTION_BEGIN, SECTION_END)
        log(f"recorded in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
