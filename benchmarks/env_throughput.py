"""Environment throughput: jaxnav vs jaxmarl's JaxNav vs the plain NumPy reference, in one run.

What is measured: environment steps per second with uniformly random actions, at several numbers of
parallel environments (default 1, 64, 1024, 4096).

* ours: ``jaxnav.make("paper")`` (25 m x 25 m, 0.1 m cells, 36 beams, 20 m range), ``jit`` of a
  ``lax.scan`` over ``--steps`` steps of ``vmap(env.step)`` (auto-reset included); the map and params
  are passed as traced arguments, the way a trainer uses them.
* JaxNav, our task: ``jaxmarl.environments.jaxnav.JaxNav`` configured as close to ours as it allows: 1 agent,
  our paper map as its ``Grid-Rand-Poly-Single`` map at ``cell_size=0.1`` (250 x 250 cells = 25 m), 36
  beams over the full circle, 20 m range sampled every 0.05 m (``lidar_range_resolution``, 400 points
  per beam), v and omega in [-1, 1] with no acceleration limit, dt 0.1 s, 300 steps, and the fixed
  start (15, 15, pi/2) / goal (5, 5) given to ``step`` as ``reset_state`` (its own random reset assumes
  1 m cells). Same jit/scan/vmap driver, ``--jaxmarl-steps`` steps per call.
* JaxNav, its defaults: ``JaxNav()`` as its users get it (2 robots per env on a random 11 x 11 map of 1 m
  cells, 200 beams of 6 m, its acceleration limits, 500 steps, its own random reset); the same driver, with
  every robot's action random. Its column counts robot steps (env steps x 2), ours being one robot per env.
* NumPy: ``tests/numpy_reference.py: NumpyNavEnv`` on the same grid; N environments are a Python loop
  over N instances (reset on terminated/truncated); each batch size runs for at most ``--steps`` sweeps
  and at most ``--numpy-seconds`` seconds, and the steps actually executed are counted.

Each JAX measurement compiles first (trace + lower + compile, timed separately), runs once to warm up,
then ``--repeats`` timed samples, each of enough back-to-back calls (``block_until_ready`` on each)
to last ``--min-time`` seconds; the table reports the best sample (least disturbed by other processes
on a shared machine) and the median. Ours runs in this process, each JaxNav configuration in a process of its
own, and they take turns (``_turns.py``): for each batch size, each one's set-up, then ``--repeats`` rounds of
one timed sample each while the others sleep, so each ratio comes from one run with ours and JaxNav alternated.

jaxmarl is not a dependency of the package: jaxmarl 0.2.0 needs gymnax, which pins other gymnasium and jax
ranges than jaxnav's. It lives in a venv that reuses the main environment's jax/jaxlib/flax (same XLA build for
both measurements), made by ``python benchmarks/make_peer_venvs.py``; the interpreter is found as
``benchmarks/_peers.py`` says (``--jaxmarl-python``, ``$JAXMARL_PYTHON``, that venv, or this interpreter if it
has jaxmarl). Without one JaxNav is skipped, saying why.

Usage::

    python benchmarks/env_throughput.py                 # full run, prints the tables
    python benchmarks/env_throughput.py --record        # ... and updates benchmarks/RESULTS.md
    python benchmarks/env_throughput.py --quick         # smoke test of the script (tiny batches, seconds)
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
from _common import (REFUSED, REPO, LoadWatch, add_record_flags, command_line, cpu_model,  # noqa: E402
                     finish_record, git_state, peer_env, positive_int_list, refuse_busy_start,
                     refuse_quick_record, write_section)
from _peers import peer_python  # noqa: E402
from _turns import Turn, Turns  # noqa: E402
RESULTS_PATH = REPO / "benchmarks" / "RESULTS.md"
NUMPY_REFERENCE = REPO / "tests" / "numpy_reference.py"
SECTION_BEGIN = "<!-- env_throughput:begin (written by benchmarks/env_throughput.py --record) -->"
SECTION_END = "<!-- env_throughput:end -->"
TARGET_RATIO, TARGET_BATCH = 100.0, 1024  # the goal: ours >= 100x JaxNav (at our task's settings) at 1024 envs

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
                   help="comma-separated numbers of parallel envs (default 1,64,1024,4096; quick: 1,8)")
    p.add_argument("--steps", type=int, default=None,
                   help="scan length for ours, and the max sweeps for NumPy (default 100; quick: 4)")
    p.add_argument("--jaxmarl-steps", type=int, default=None,
                   help="scan length for JaxNav, which is ~100x slower (default 20; quick: 2)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed samples per measurement after the warm-up (default 3; quick: 2)")
    p.add_argument("--min-time", type=float, default=None,
                   help="a JAX timed sample repeats the call until it lasts this many seconds (default 0.5; "
                        "quick: 0.02)")
    p.add_argument("--numpy-seconds", type=float, default=None,
                   help="time budget per batch size for the NumPy loop (default 5; quick: 0.2)")
    p.add_argument("--seed", type=int, default=0, help="random seed for the actions")
    p.add_argument("--skip-jaxmarl", action="store_true", help="do not measure jaxmarl's JaxNav")
    p.add_argument("--skip-numpy", action="store_true", help="do not measure the NumPy reference")
    p.add_argument("--jaxmarl-python", default=None,
                   help="interpreter with jaxmarl installed (default: $JAXMARL_PYTHON, the venv of "
                        "benchmarks/make_peer_venvs.py, or this one if it has jaxmarl); JaxNav runs in its "
                        "subprocesses")
    p.add_argument("--jaxmarl-timeout", type=float, default=3600.0,
                   help="seconds before the JaxNav subprocess is abandoned (default 3600)")
    p.add_argument("--quick", action="store_true", help="smoke test of the script: tiny batches, few steps, seconds")
    add_record_flags(p, f"the env-throughput section of {RESULTS_PATH.relative_to(REPO)}")
    p.add_argument("--results", type=Path, default=RESULTS_PATH, help="the results file that --record updates")
    p.add_argument("--json", type=Path, default=None, help="also write all raw measurements to this JSON file")
    # Internal: the JaxNav measurement run inside the jaxmarl interpreter.
    p.add_argument("--worker", choices=["jaxmarl"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--grid", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--resolution", type=float, default=0.1, help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--jaxmarl-config", choices=["task", "defaults"], default="task", help=argparse.SUPPRESS)
    p.add_argument("--turns", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--turn-name", default=None, help=argparse.SUPPRESS)
    return p


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the defaults that depend on --quick and validate the numbers."""
    quick = args.quick
    if args.batch_sizes is None:
        args.batch_sizes = [1, 8] if quick else [1, 64, 1024, 4096]
    if args.steps is None:
        args.steps = 4 if quick else 100
    if args.jaxmarl_steps is None:
        args.jaxmarl_steps = 2 if quick else 20
    if args.repeats is None:
        args.repeats = 2 if quick else 3
    if args.min_time is None:
        args.min_time = 0.02 if quick else 0.5
    if args.numpy_seconds is None:
        args.numpy_seconds = 0.2 if quick else 5.0
    for name in ("steps", "jaxmarl_steps", "repeats"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be at least 1")
    if args.numpy_seconds <= 0:
        raise SystemExit("--numpy-seconds must be positive")
    return args


# -- machine description --------------------------------------------------------------------------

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


class Rollouts:
    """One implementation's timed rollouts, batch size by batch size: ``setup`` compiles (timed) and warms up a
    batch size, each ``sample`` times one sample of it, ``row`` sums it up. A sample is enough back-to-back
    calls (each blocked on) to last ``min_time`` seconds, so that sub-millisecond calls at small batch sizes are
    not dominated by timer and dispatch noise. A failed batch size (e.g. out of memory) becomes an error row."""

    def __init__(self, name: str, build, steps: int, seed: int, min_time: float):
        """``build(batch) -> (rollout, args)``, ``rollout(key, *args)`` scanning ``steps`` steps of the batch."""
        self.name, self.build, self.steps, self.seed, self.min_time = name, build, steps, seed, min_time

    def setup(self, batch: int) -> None:
        """Compile and warm up ``batch`` environments; size a sample."""
        import jax

        self.batch, self.times, self.error = batch, [], None
        log(f"{self.name}: {batch} envs x {self.steps} steps")
        try:
            rollout, args = self.build(batch)
            t0 = time.perf_counter()
            self.compiled = jax.jit(rollout).lower(jax.random.key(self.seed), *args).compile()
            self.compile_s = time.perf_counter() - t0
            self.args = args
            jax.block_until_ready(self.compiled(jax.random.key(self.seed), *args))  # warm-up
            t0 = time.perf_counter()
            jax.block_until_ready(self.compiled(jax.random.key(self.seed + 1), *args))
            self.calls = max(1, min(10_000, math.ceil(self.min_time / max(time.perf_counter() - t0, 1e-6))))
        except Exception as exc:  # keep the other measurements when one batch size fails (e.g. memory)
            log(f"{self.name} failed at {batch} envs: {exc!r}")
            self.error = repr(exc)[:300]

    def sample(self, r: int) -> None:
        """Time sample ``r`` (nothing after a failed set-up)."""
        import jax

        if self.error:
            return
        keys = [jax.random.key(self.seed + 2 + r * self.calls + i) for i in range(self.calls)]
        t0 = time.perf_counter()
        for key in keys:
            out = self.compiled(key, *self.args)
            jax.block_until_ready(out)
        self.times.append((time.perf_counter() - t0) / self.calls)
        checksum = float(np.asarray(out[-1]))
        if not np.isfinite(checksum):
            self.error = f"non-finite checksum {checksum} at batch {self.batch}"

    def row(self) -> dict:
        """Steps/s of this batch size (best and median sample), or its error."""
        if self.error:
            return {"batch": self.batch, "steps": self.steps, "error": self.error}
        row = summarize(self.batch, self.steps, self.compile_s, self.times, self.calls)
        log(f"{self.name}: {row['steps_per_s']:,.0f} steps/s")
        return row


def scan_rollout(step_batch, num_steps: int, action_shape: tuple[int, ...] = (2,)):
    """A function (key, state, *extra) -> (state, checksum) scanning ``num_steps`` batched random steps.

    ``step_batch(keys, state, actions, *extra) -> (obs, state, reward)`` with actions (batch, *action_shape); the
    checksum sums rewards and observations so that nothing the step computes can be dropped as dead code.
    """
    import jax
    import jax.numpy as jnp

    def rollout(key, state, *extra):
        """Scan ``num_steps`` steps of uniformly random actions in [-1, 1] over the whole batch."""
        batch = jax.tree_util.tree_leaves(state)[0].shape[0]

        def body(carry, _):
            """One batched step: fresh keys and actions, step, fold outputs into the checksum."""
            key, state, acc = carry
            key, k_act, k_step = jax.random.split(key, 3)
            actions = jax.random.uniform(k_act, (batch, *action_shape), minval=-1.0, maxval=1.0)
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


def ours_rollouts(steps: int, seed: int, min_time: float) -> Rollouts:
    """jaxnav's paper env: batched step with auto-reset, the params shared (traced) across the batch."""
    import jax

    env, params = paper_env()
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def step_batch(keys, state, actions, params):
        """Batched jaxnav step with auto-reset."""
        obs, state, reward, _, _, _ = step(keys, state, actions, params)
        return obs, state, reward

    def build(batch):
        """The rollout and its arguments at ``batch`` envs."""
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(seed), batch), params)
        return scan_rollout(step_batch, steps), (state, params)

    return Rollouts("ours", build, steps, seed, min_time)


# -- jaxmarl's JaxNav -----------------------------------------------------------------------------

JAXMARL_CONFIGS = {  # how the table names each JaxNav configuration
    "task": "JaxNav, our task",
    "defaults": "JaxNav, its defaults",
}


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


def jaxmarl_config(env, which: str) -> dict:
    """The JaxNav settings that matter for the comparison, read back from the env object."""
    m = env.map_obj
    return {"which": which, "num_agents": env.num_agents, "map": type(m).__name__, "cell_size": float(m.cell_size),
            "map_cells": [int(m.width), int(m.height)],
            "map_metres": [float(m.width * m.cell_size), float(m.height * m.cell_size)],
            "lidar_num_beams": int(env.lidar_num_beams), "lidar_max_range": float(env.lidar_max_range),
            "lidar_range_resolution": float(env.lidar_range_resolution),
            "lidar_samples_per_beam": int(env.lidar_ranges.shape[0]),
            "v_range": [float(env.min_v), float(env.max_v)], "w_range": [-float(env.max_w), float(env.max_w)],
            "acc_limits": [float(env.max_v_acc), float(env.max_w_acc)], "dt": float(env.dt),
            "max_steps": int(env.max_steps), "agent_radius": float(env.rad),
            "reset": ("fixed start (15, 15, pi/2), goal (5, 5) via step(reset_state=)" if which == "task" else
                      "its own: a new random map, starts and goals (step's auto-reset)")}


def jaxmarl_rollouts(which: str, grid: np.ndarray, resolution: float, steps: int, seed: int,
                     min_time: float) -> tuple[Rollouts, dict]:
    """JaxNav as configured for ``which`` ("task": ours, as close as it allows; "defaults": ``JaxNav()``, its
    own map generator and reset) and its settings."""
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.jaxnav import JaxNav

    warnings.filterwarnings("ignore", category=FutureWarning)  # jaxmarl's bool scatter in its lidar
    if which == "task":
        env, reset_state = make_jaxmarl_env(grid, resolution)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env, reset_state = JaxNav(), None
    agents = env.agents

    def step_one(key, state, actions, reset_state):
        """One JaxNav step of every agent with auto-reset (to the fixed start state for our task)."""
        obs, state, reward, _, _ = env.step(key, state, {a: actions[i] for i, a in enumerate(agents)},
                                            reset_state=reset_state)
        return (jnp.stack([obs[a] for a in agents]), state, sum(reward[a] for a in agents))

    step_batch = jax.vmap(step_one, in_axes=(0, 0, 0, None))

    def build(batch):
        """The rollout and its arguments at ``batch`` envs (our task: all at the fixed start; defaults: reset)."""
        if reset_state is not None:
            state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x), (batch,) + jnp.shape(x)),
                                           reset_state)
        else:
            _, state = jax.vmap(env.reset)(jax.random.split(jax.random.key(seed), batch))
        return scan_rollout(step_batch, steps, (len(agents), 2)), (state, reset_state)

    return Rollouts(JAXMARL_CONFIGS[which], build, steps, seed, min_time), jaxmarl_config(env, which)


def jaxmarl_worker(args: argparse.Namespace) -> int:
    """--worker jaxmarl: JaxNav (``--jaxmarl-config``) at every batch size, taking the parent's turns: each batch
    size's set-up, then one turn per timed sample; writes the JSON result."""
    import importlib.metadata

    turn = Turn(args.turns, args.turn_name or args.jaxmarl_config, timeout=args.jaxmarl_timeout)
    phase = 0
    turn.begin(phase)
    grid = np.load(args.grid)
    bench, config = jaxmarl_rollouts(args.jaxmarl_config, grid, args.resolution, args.jaxmarl_steps, args.seed,
                                     args.min_time)
    rows = []
    for batch in args.batch_sizes:
        if phase:
            turn.begin(phase)
        bench.setup(batch)
        turn.end(phase)
        phase += 1
        for r in range(args.repeats):
            turn.begin(phase)
            bench.sample(r)
            turn.end(phase)
            phase += 1
        rows.append(bench.row())
    args.worker_out.write_text(json.dumps({"rows": rows, "config": config,
                                           "jaxmarl": importlib.metadata.version("jaxmarl"),
                                           "python": sys.executable, **jax_info()}))
    return 0


def start_jaxmarl(args: argparse.Namespace, grid: np.ndarray, resolution: float, tmp: Path) -> dict:
    """Start one JaxNav process per configuration, waiting for turns; {config: (process, out)}, or the reason
    JaxNav is skipped."""
    python, how = peer_python("jaxmarl", args.jaxmarl_python)
    if python is None:
        return {"skipped": how}
    log(f"JaxNav: {python} ({how})")
    np.save(tmp / "grid.npy", np.asarray(grid, bool))
    procs = {}
    for which in JAXMARL_CONFIGS:
        out = tmp / f"jaxmarl-{which}.json"
        cmd = [python, str(Path(__file__).resolve()), "--worker", "jaxmarl", "--jaxmarl-config", which,
               "--grid", str(tmp / "grid.npy"), "--resolution", repr(resolution), "--worker-out", str(out),
               "--batch-sizes", ",".join(map(str, args.batch_sizes)), "--jaxmarl-steps", str(args.jaxmarl_steps),
               "--repeats", str(args.repeats), "--seed", str(args.seed), "--min-time", repr(args.min_time),
               "--jaxmarl-timeout", str(args.jaxmarl_timeout), "--turns", str(tmp / "turns"), "--turn-name", which]
        procs[which] = (subprocess.Popen(cmd, env=peer_env(), stdout=subprocess.DEVNULL), out)
    return {"procs": procs, "python": python}


def finish_jaxmarl(started: dict, failed: dict[str, str]) -> dict:
    """Each JaxNav configuration's results (or error), once its process is done."""
    if "skipped" in started:
        return {"skipped": started["skipped"]}
    out = {}
    for which, (proc, path) in started["procs"].items():
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = "timeout"
        if which in failed or code != 0 or not path.exists():
            out[which] = {"error": failed.get(which, f"its process exited with status {code}"), "rows": []}
        else:
            out[which] = json.loads(path.read_text())
    return out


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


def _per_robot(row: dict | None, agents: int) -> dict | None:
    """A JaxNav row in robot steps/s (env steps/s x agents per env), comparable with ours' one robot per env."""
    if row is None or "error" in row:
        return row
    return {**row, "steps_per_s": row["steps_per_s"] * agents, "steps_per_s_median": row["steps_per_s_median"] * agents}


def jaxnav_rows(results: dict, which: str) -> dict[int, dict]:
    """JaxNav's rows of configuration ``which`` by batch size, in robot steps/s."""
    jm = results.get("jaxmarl", {}).get(which, {})
    agents = jm.get("config", {}).get("num_agents", 1)
    return {b: _per_robot(r, agents) for b, r in _by_batch(jm.get("rows", [])).items()}


def target_verdict(results: dict) -> str:
    """Whether the goal (ours >= 100x JaxNav steps/s at 1024 envs, JaxNav at our task) was met in this run."""
    ours = _by_batch(results["ours"]).get(TARGET_BATCH)
    theirs = jaxnav_rows(results, "task").get(TARGET_BATCH)
    goal = f"target (ours >= {TARGET_RATIO:.0f}x {JAXMARL_CONFIGS['task']} at {TARGET_BATCH} envs)"
    if ours is None or theirs is None or "error" in ours or "error" in theirs:
        return f"{goal}: not measured in this run"
    ratio = ours["steps_per_s"] / theirs["steps_per_s"]
    return f"{goal}: {'MET' if ratio >= TARGET_RATIO else 'NOT MET'} ({ratio:,.0f}x)"


def format_tables(results: dict) -> str:
    """The Markdown tables: steps/s and ratios (best sample), then compile times and medians."""
    ours = _by_batch(results["ours"])
    task, defaults = jaxnav_rows(results, "task"), jaxnav_rows(results, "defaults")
    npy = _by_batch(results.get("numpy", {}).get("rows", []))
    agents = results.get("jaxmarl", {}).get("defaults", {}).get("config", {}).get("num_agents")
    per = f" ({agents} robots per env)" if agents else ""
    lines = [f"| envs | ours steps/s | {JAXMARL_CONFIGS['task']}: steps/s | {JAXMARL_CONFIGS['defaults']}: robot "
             f"steps/s{per} | NumPy steps/s | ours / JaxNav, our task | ours / JaxNav, its defaults (per robot "
             "step) | ours / NumPy |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for b in results["batch_sizes"]:
        o = ours.get(b)
        lines.append(f"| {b} | {_fmt_rate(o)} | {_fmt_rate(task.get(b))} | {_fmt_rate(defaults.get(b))} | "
                     f"{_fmt_rate(npy.get(b))} | {_fmt_ratio(o, task.get(b))} | {_fmt_ratio(o, defaults.get(b))} | "
                     f"{_fmt_ratio(o, npy.get(b))} |")
    lines += ["", "| envs | compile s ours / JaxNav, our task / JaxNav, its defaults | median steps/s ours / JaxNav, "
                  "our task / JaxNav, its defaults (robot steps) | NumPy steps timed |",
              "|---:|---:|---:|---:|"]
    for b in results["batch_sizes"]:
        n = npy.get(b)
        timed = "-" if n is None else f"{n['env_steps']:,} in {n['seconds']:.1f} s"
        rows3 = (ours.get(b), task.get(b), defaults.get(b))
        lines.append(f"| {b} | {' / '.join(_fmt_seconds(r, 'compile_s') for r in rows3)} | "
                     f"{' / '.join(_fmt_rate(r, 'steps_per_s_median') for r in rows3)} | {timed} |")
    return "\n".join(lines)


def jaxnav_lines(results: dict) -> list[str]:
    """What each JaxNav configuration is, or why it was not measured."""
    jm = results.get("jaxmarl", {})
    if "skipped" in jm:
        return [f"JaxNav: skipped ({jm['skipped']})"]
    lines = []
    for which, name in JAXMARL_CONFIGS.items():
        r = jm.get(which, {})
        if "config" not in r:
            lines.append(f"{name}: not measured ({r.get('error', 'no result')})")
            continue
        c = r["config"]
        lines.append(
            f"{name}: jaxmarl {r['jaxmarl']} (jax {r.get('jax')}, backend `{r.get('backend')}`): {c['num_agents']} "
            f"agent(s), map `{c['map']}` of {c['map_cells'][0]} x {c['map_cells'][1]} cells of {c['cell_size']:g} m "
            f"({c['map_metres'][0]:g} m x {c['map_metres'][1]:g} m), {c['lidar_num_beams']} beams, "
            f"{c['lidar_max_range']:g} m sampled every {c['lidar_range_resolution']} m ({c['lidar_samples_per_beam']} "
            f"points per beam), v in {c['v_range']}, omega in {c['w_range']}, acceleration limits {c['acc_limits']}, "
            f"dt {c['dt']}, {c['max_steps']} steps, reset: {c['reset']}.")
    return lines


def format_record(results: dict, marks: list[str] = ()) -> str:
    """The RESULTS.md section: table, verdict, machine, load, configuration and the exact command; ``marks`` (a
    recording under load says so) under its heading."""
    m, a = results["machine"], results["args"]
    w = results.get("load_watch") or {}
    lines = [SECTION_BEGIN, "## Environment throughput (env steps/s, uniformly random actions)", "", *marks]
    lines += [format_tables(results), "", f"**{target_verdict(results)}.**", "",
              f"- Command: `{results['command']}`, run from the repository root ({results['date']})",
              f"- Code: commit {results['commit']}",
              f"- Machine: {m['cpu']}; {m['logical_cores']} logical cores ({m['usable_cores']} usable); "
              f"jax {m['jax']} / jaxlib {m['jaxlib']}, backend `{m['backend']}`; Python {m['python']}; "
              f"NumPy {m['numpy']}",
              f"- Load before: `{results['load_before']}`",
              f"- Load after: `{results['load_after']}`"
              + (f"; other work {w['others']:.2f} cores during the run" if w.get("others") is not None else ""),
              f"- Timing: jit(lax.scan(vmap(step))) with auto-reset, {a['steps']} steps per call for ours and "
              f"{a['jaxmarl_steps']} for JaxNav; compile (trace + lower + compile) timed separately; one "
              f"warm-up call, then {a['repeats']} timed samples, each of back-to-back calls (block_until_ready on "
              f"each) lasting at least {a['min_time']:g} s; steps/s is the best sample, the median is in the second "
              "table. Ours and each JaxNav (its own process) take turns: each one's set-up of a batch size, then "
              "its samples in rounds, one implementation at a time.",
              "- ours: `jaxnav.make(\"paper\")`, 25 m x 25 m at 0.1 m cells (250 x 250), 36 beams, 20 m, "
              "exact box lidar; map/params passed as traced arguments."]
    lines += [f"- {x}" for x in jaxnav_lines(results)]
    if "skipped" not in results.get("jaxmarl", {"skipped": ""}):
        lines.append("  jaxmarl is not a package dependency (its gymnax pins other gymnasium and jax ranges); it "
                     "runs from its own venv sharing the main jax, made by `python benchmarks/make_peer_venvs.py`. "
                     "Its defaults put 2 robots in each env: that column counts robot steps, ours 1 robot per env.")
    npy = results.get("numpy")
    if npy:
        lines.append(f"- NumPy: `{npy['class']}` ({npy['dtype']}, brute-force lidar over every occupied "
                     f"cell), N instances stepped in a Python loop, at most {a['steps']} sweeps or "
                     f"{a['numpy_seconds']:g} s per batch size.")
    lines.append(SECTION_END)
    return "\n".join(lines) + "\n"


def measure_jax(args: argparse.Namespace, grid: np.ndarray, resolution: float, tmp: Path) -> tuple[list, dict]:
    """Ours (in this process) and each JaxNav configuration (a process of its own) at every batch size, taking
    turns: each one's set-up, then ``--repeats`` rounds of one timed sample each."""
    ours = ours_rollouts(args.steps, args.seed, args.min_time)
    started = {"skipped": "--skip-jaxmarl"} if args.skip_jaxmarl else start_jaxmarl(args, grid, resolution, tmp)
    peers = started.get("procs", {})
    turns, failed, phase, rows = Turns(tmp / "turns", args.jaxmarl_timeout), {}, 0, []

    def peer_turn() -> None:
        """Each JaxNav configuration's turn of this phase."""
        for which, (proc, _) in peers.items():
            if which not in failed and not turns.grant(which, phase, [proc]):
                failed[which] = f"its process stopped at turn {phase}"
                proc.kill()

    for batch in args.batch_sizes:
        ours.setup(batch)
        peer_turn()
        phase += 1
        for r in range(args.repeats):
            ours.sample(r)
            peer_turn()
            phase += 1
        rows.append(ours.row())
    return rows, finish_jaxmarl(started, failed)


def main(argv: list[str] | None = None) -> int:
    """Run the measurements, print the tables and optionally record them."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = resolve_defaults(parser.parse_args(argv))
    if args.worker == "jaxmarl":
        return jaxmarl_worker(args)
    refuse_quick_record(parser, args)
    watch = LoadWatch()
    refuse_busy_start(args, watch)
    load_before = watch.before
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
    with tempfile.TemporaryDirectory(prefix="env_throughput_") as tmp:
        results["ours"], results["jaxmarl"] = measure_jax(args, grid, resolution, Path(tmp))
    if not args.skip_numpy:
        results["numpy"] = bench_numpy(grid, resolution, args.batch_sizes, args.steps, args.numpy_seconds,
                                       args.seed)
    watch.stop()
    results["load_after"], results["load_watch"] = watch.after, watch.as_dict()
    log(f"load after: {results['load_after']}")

    m = results["machine"]
    print(f"\nEnv steps/s, random actions - {m['cpu']}, {m['usable_cores']} cores, jax {m['jax']} "
          f"({m['backend']}); best of {args.repeats} timed samples\n")
    print(format_tables(results))
    print(f"\n{target_verdict(results)}")
    for line in jaxnav_lines(results):
        print(line)
    if args.skip_numpy:
        print("NumPy: skipped (--skip-numpy)")
    print(watch.summary())
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    marks = finish_record(args, watch)
    if marks is None:
        return REFUSED
    if args.record:
        write_section(args.results, format_record(results, marks), SECTION_BEGIN, SECTION_END)
        log(f"recorded in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
