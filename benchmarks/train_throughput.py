"""SAC training throughput: jaxnav's on-device loop vs the bare update (the floor), SB3 and rejax, in one run.

Everything is measured on the paper task (``jaxnav.make("paper")``: 25 m x 25 m map, 36 beams) with the
paper's SAC (SPEC section 6): 256x256 actor and twin critics, minibatch 256, one gradient step per
environment step once the buffer holds a minibatch, replay capacity as ``SACConfig().capacity``
computes it (min(1e6, 1000 episodes x 300 steps) = 300,000), Adam 1e-3, gamma 0.99, tau 1e-3.
"runs" are independent learners (reward variant x seed; 4 rewards x N/4 seeds when N is a multiple of
4, else RFAC x N seeds). The figure of merit is total environment steps per second over all runs,
each step carrying one SAC update.

* ours: ``jaxnav.sac.Trainer`` (vmapped runs, ``lax.scan`` over ``--steps`` steps per compiled chunk),
  timed over ``--chunks`` chunks after compile and after every run's buffer holds a minibatch.
* floor: the bare ``Trainer.update`` (same networks and optimisers), ``vmap``-ed over the same number
  of runs inside a ``lax.scan`` of ``--steps`` updates on random minibatches (a pool of 4 per run
  held on the device), so no env, no buffer and no bookkeeping. It runs in the same process as ours,
  its timed calls alternating with ours, so both see the same machine load.
* SB3: stable-baselines3 ``SAC("MlpPolicy")`` (torch CPU) on ``jaxnav.gymnasium_env.GymnasiumNavEnv``
  with the same sizes, batch, lr, gamma, tau, buffer, ``train_freq=1``, ``gradient_steps=1``,
  ``learning_starts=256``, ``ent_coef="auto_1.0"``, ``target_entropy=-2``. N runs are N independent
  learners: ``min(N, --sb3-procs)`` concurrent processes (default: one per usable core), each with
  ``cores // processes`` torch threads, timed over the same ``--sb3-seconds`` window (a file barrier
  starts them together); the total is the sum of their rates. More processes than cores cannot add
  throughput on a CPU, so for N > cores this is an upper bound of N concurrent SB3 learners.
* rejax: ``rejax.SAC`` 0.1.3 (pure JAX) on a gymnax adapter of ``NavEnv`` written below, with
  hidden (256, 256), batch 256, lr 1e-3 (one rate for actor, critics and temperature, rejax's only
  choice), gamma 0.99, polyak 0.999, target update every step, buffer 300,000, fill 256,
  ``num_envs=1``, ``num_epochs=1``; its ``train_iteration`` ``vmap``-ed over the runs (each with its
  own reward weights) in a ``lax.scan`` like ours; rejax's periodic evaluation is not run.
  rejax's collect step unpacks gymnax's pre-1.0 five-tuple ``step``; it lives in its own venv that
  reuses the main environment's jax/jaxlib/flax/optax (so both JAX measurements use the same XLA)
  and never changes them::

      python -m venv --system-site-packages /work/venvs/rejax
      /work/venvs/rejax/bin/pip install rejax==0.1.3 "gymnax<1.0"
      /work/venvs/rejax/bin/pip install -e . --no-deps    # jaxnav, from the repository root

  The rejax part runs in a subprocess of ``--rejax-python`` (default ``$REJAX_PYTHON``, then that venv).

Also reported: FLOPs per update (counted analytically from the layer sizes, cross-checked with XLA's
``cost_analysis()``), achieved GFLOP/s against this machine's fp32 matmul rate measured here (one
large ``jnp.dot``, and a chain of 256x256x256 products, the update's own shape), compile time
(``jit(...).lower(...).compile()``, timed), peak RSS of each measuring process
(``resource.getrusage``), XLA's temporary allocation of each compiled program, and a breakdown of
ours into pieces timed alone (update = the floor, policy + env step, buffer add + sample).

Each part runs in its own subprocess. SB3 needs the ``bench`` extra (``pip install -e .[bench]``;
it pins ``torch==2.13.0``, the CPU wheel).

Usage (from the repository root)::

    python benchmarks/train_throughput.py                # 1, 4 and 16 runs, all four implementations
    python benchmarks/train_throughput.py --record       # ... and update the train section of RESULTS.md
    python benchmarks/train_throughput.py --quick        # smoke test: 1 and 4 runs, short timings
    python benchmarks/train_throughput.py --runs 4 --skip-sb3 --skip-rejax
    python benchmarks/train_throughput.py --json out.json   # ... later: --report-from out.json --record
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import REPO, command_line, cpu_model, git_state, positive_int_list, write_section  # noqa: E402
RESULTS_PATH = REPO / "benchmarks" / "RESULTS.md"
SECTION_BEGIN = "<!-- train_throughput:begin (written by benchmarks/train_throughput.py --record) -->"
SECTION_END = "<!-- train_throughput:end -->"
DEFAULT_REJAX_PYTHON = Path("/work/venvs/rejax/bin/python")
REWARD_NAMES = ("RFAC", "RFWAC", "RFWSR", "RFWSRAC")
POOL = 4  # random minibatches per run that the floor cycles through
TARGET_RUNS = 4
TARGETS = {"floor": 0.95, "sb3": 2.0, "rejax": 1.5}  # the issue: ours / X at 4 runs
SB3_WARMUP = 32  # SB3 steps after learning_starts before its timed window opens
RESULT_PREFIX = "RESULT_JSON "


def log(msg: str) -> None:
    """Progress line on stderr, tagged with the process role."""
    print(f"[train_throughput{'/' + _ROLE if _ROLE else ''}] {msg}", file=sys.stderr, flush=True)


_ROLE = ""


# -- command line -----------------------------------------------------------------------------------

parse_runs = positive_int_list("--runs")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface (the worker flags are internal)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=parse_runs, default=None, help="parallel runs to measure (default 1,4,16; quick 1,4)")
    p.add_argument("--steps", type=int, default=None,
                   help="env steps per compiled chunk for ours and rejax, updates per call for the floor "
                        "(default 64; quick 16)")
    p.add_argument("--chunks", type=int, default=None, help="timed chunks per measurement (default 3; quick 2)")
    p.add_argument("--skip-sb3", action="store_true", help="do not measure stable-baselines3")
    p.add_argument("--skip-rejax", action="store_true", help="do not measure rejax")
    p.add_argument("--skip-pieces", action="store_true", help="do not time ours' pieces (policy + env, buffer)")
    p.add_argument("--rejax-python", default=None,
                   help=f"interpreter with rejax installed (default $REJAX_PYTHON, then {DEFAULT_REJAX_PYTHON})")
    p.add_argument("--sb3-seconds", type=float, default=None,
                   help="length of SB3's timed window (default 20; quick 4)")
    p.add_argument("--sb3-procs", type=int, default=None,
                   help="most concurrent SB3 processes (default: the usable cores)")
    p.add_argument("--sb3-threads", type=int, default=None,
                   help="torch threads per SB3 process (default cores // processes; with one process the "
                        "faster of all cores and 1)")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before a measuring subprocess is abandoned")
    p.add_argument("--quick", action="store_true", help="smoke test: runs 1,4, short chunks and windows")
    p.add_argument("--record", action="store_true",
                   help=f"write/update the train section of {RESULTS_PATH.relative_to(REPO)}")
    p.add_argument("--results", type=Path, default=RESULTS_PATH, help="the file that --record updates")
    p.add_argument("--json", type=Path, default=None, help="also write every raw measurement to this JSON file")
    p.add_argument("--report-from", type=Path, default=None,
                   help="measure nothing: print (and with --record, record) the report of a saved --json file")
    # Internal: one measurement in a subprocess.
    p.add_argument("--worker", choices=["peak", "jax", "sb3", "rejax"], default=None, help=argparse.SUPPRESS)
    p.add_argument("--worker-runs", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker-index", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--worker-threads", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--barrier", type=Path, default=None, help=argparse.SUPPRESS)
    return p


def resolve_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the --quick-dependent defaults and check the numbers."""
    q = args.quick
    if args.runs is None:
        args.runs = [1, 4] if q else [1, 4, 16]
    if args.steps is None:
        args.steps = 16 if q else 64
    if args.chunks is None:
        args.chunks = 2 if q else 3
    if args.sb3_seconds is None:
        args.sb3_seconds = 4.0 if q else 20.0
    if args.sb3_procs is None:
        args.sb3_procs = usable_cores()
    if args.steps < 1 or args.chunks < 1 or args.sb3_seconds <= 0 or args.sb3_procs < 1:
        raise SystemExit("--steps, --chunks, --sb3-procs must be >= 1 and --sb3-seconds > 0")
    return args


# -- machine ----------------------------------------------------------------------------------------

def usable_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def load_average() -> str:
    """The 1, 5 and 15 minute load averages and the time, as one line."""
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:
        return "unknown"
    return f"{time.strftime('%H:%M:%S')} load average: {one:.2f}, {five:.2f}, {fifteen:.2f}"


def one_minute_load(line: str) -> float | None:
    """The 1-minute figure of a ``load_average()`` line."""
    try:
        return float(line.split("load average:")[1].split(",")[0])
    except (IndexError, ValueError):
        return None


def peak_rss_mb() -> float:
    """This process's peak resident set size in MiB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024


def versions(*names: str) -> dict:
    """Installed versions of the named distributions (None when missing)."""
    from importlib import metadata

    out = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


# -- FLOPs ------------------------------------------------------------------------------------------

def mlp_layers(n_in: int, hidden: tuple[int, ...], heads: tuple[int, ...]) -> list[tuple[int, int]]:
    """(in, out) of every dense layer: the ReLU trunk, then each head on the last hidden layer."""
    dims = [n_in, *hidden]
    return list(zip(dims[:-1], dims[1:])) + [(dims[-1], h) for h in heads]


def analytic_update_flops(obs: int, act: int, hidden: tuple[int, ...], batch: int) -> dict:
    """Matmul FLOPs (2 per multiply-add) of one SAC update, counted from the layer sizes.

    Per sample: critic loss = actor forward on s' + 2 target critics forward + 2 critics forward and
    backward (weight gradients everywhere, input gradients below the first layer); actor loss = actor
    forward + 2 critics forward + their input gradients (down to the action) + the actor's backward.
    Bias adds, activations, the tanh-Gaussian and Adam are left out (XLA's count includes them).
    """
    actor = mlp_layers(obs, hidden, (act, act))  # mean and std heads (Figure 3)
    critic = mlp_layers(obs + act, hidden, (1,))  # Figure 4
    fwd_a = sum(i * o for i, o in actor)
    fwd_c = sum(i * o for i, o in critic)
    in_grad_a = fwd_a - actor[0][0] * actor[0][1]  # no cotangent for the observation input
    in_grad_c_no_first = fwd_c - critic[0][0] * critic[0][1]
    critic_loss = fwd_a + 2 * fwd_c + 2 * (fwd_c + fwd_c + in_grad_c_no_first)
    actor_loss = fwd_a + 2 * (fwd_c + fwd_c) + fwd_a + in_grad_a
    macs = batch * (critic_loss + actor_loss)
    return {"update_flops": 2 * macs, "critic_loss_flops": 2 * batch * critic_loss,
            "actor_loss_flops": 2 * batch * actor_loss, "act_flops": 2 * fwd_a,
            "actor_params": sum(i * o + o for i, o in actor), "critic_params": 2 * sum(i * o + o for i, o in critic)}


def xla_flops(compiled) -> float | None:
    """The 'flops' entry of a compiled program's cost analysis, where the backend provides one."""
    try:
        cost = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend or version implements it
        return None
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    if not cost or "flops" not in cost:
        return None
    return float(cost["flops"])


def memory_of(compiled) -> dict | None:
    """XLA's buffer sizes for a compiled program (arguments, outputs, temporaries), in bytes."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # noqa: BLE001
        return None
    if m is None:
        return None
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes", "temp_size_in_bytes",
            "generated_code_size_in_bytes")
    return {k: int(getattr(m, k)) for k in keys if hasattr(m, k)}


# -- JAX helpers (imported lazily: the orchestrator and the SB3 worker never need them) --------------

def aot_compile(jitted, *args):
    """Lower and compile ``jitted`` for ``args``; returns (compiled, seconds, XLA memory sizes, XLA flops)."""
    t0 = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    seconds = time.perf_counter() - t0
    return compiled, seconds, memory_of(compiled), xla_flops(compiled)


def timed(fn, *args):
    """Call ``fn(*args)``, wait for the result; returns (result, seconds)."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def run_layout(runs: int) -> tuple[list[str], list[int]]:
    """Rewards and seeds of ``runs`` runs: the four variants x runs/4 seeds, else RFAC x runs seeds."""
    if runs % len(REWARD_NAMES) == 0:
        return list(REWARD_NAMES), list(range(runs // len(REWARD_NAMES)))
    return ["RFAC"], list(range(runs))


def rate_summary(work: float, seconds: list[float]) -> dict:
    """Best and median rate of ``work`` units done in each of ``seconds``."""
    return {"seconds": seconds, "per_s": work / min(seconds), "per_s_median": work / statistics.median(seconds)}


def jax_versions() -> dict:
    """jax/jaxlib/flax/optax versions and the default backend of this interpreter."""
    import jax

    return {**versions("jax", "jaxlib", "flax", "optax"), "backend": jax.default_backend(),
            "devices": len(jax.devices())}


# -- worker: machine peak and FLOPs -----------------------------------------------------------------

def worker_peak(args: argparse.Namespace) -> dict:
    """fp32 matmul rate of this machine and XLA's FLOP count of one update, one act and one env step."""
    import jax
    import jax.numpy as jnp
    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer, sample_action

    out = {"versions": jax_versions()}
    n = 1024 if args.quick else 2048
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
    dot = jax.jit(jnp.dot)
    timed(dot, a, b)
    best = min(timed(dot, a, b)[1] for _ in range(5 if args.quick else 10))
    out["matmul_large"] = {"n": n, "gflops": 2 * n ** 3 / best / 1e9}

    def chain(x, w):
        """64 dependent (256 x 256) @ (256 x 256) products: the update's matmul shape."""
        return jax.lax.fori_loop(0, 64, lambda _, y: jnp.dot(y, w) * (1.0 / 16.0), x)

    x = jax.random.normal(jax.random.PRNGKey(2), (256, 256), jnp.float32)
    w = jax.random.normal(jax.random.PRNGKey(3), (256, 256), jnp.float32)
    small = jax.jit(chain)
    timed(small, x, w)
    best = min(timed(small, x, w)[1] for _ in range(5 if args.quick else 10))
    out["matmul_256"] = {"gflops": 64 * 2 * 256 ** 3 / best / 1e9}
    log(f"fp32 matmul: {out['matmul_large']['gflops']:.1f} GFLOP/s at {n}^3, "
        f"{out['matmul_256']['gflops']:.1f} GFLOP/s at 256^3")

    config = SACConfig()
    env, params = jaxnav.make("paper", max_steps=config.batch_size)
    batched, keys, _ = build_runs(params, ["RFAC"], [0])
    # Only the learner's shapes matter here: a one-episode config keeps the buffer small.
    trainer = Trainer(SACConfig(episodes=1, max_episode_steps=config.batch_size, hidden=config.hidden,
                                batch_size=config.batch_size), env, batched)
    state = jax.tree_util.tree_map(lambda v: v[0], trainer.init(keys))
    hyper = jax.tree_util.tree_map(lambda v: v[0], trainer.inputs.hyper)
    batch = random_batches(jax.random.PRNGKey(4), (config.batch_size,), env.observation_size, env.action_size)
    _, secs, _, flops = aot_compile(jax.jit(trainer.update), state.learner, batch, jax.random.PRNGKey(5), hyper)
    out["xla_update_flops"] = flops
    out["update_compile_s"] = secs

    def act(actor_params, obs, key):
        """The exploration action of one run (what ours computes per env step besides the update)."""
        mean, std = trainer.actor.apply(actor_params, obs)
        return sample_action(mean, std, key)[0]

    env_params = jax.tree_util.tree_map(lambda v: v[0], trainer.inputs.env_params)
    out["xla_act_flops"] = aot_compile(jax.jit(act), state.learner.actor_params, state.obs,
                                       jax.random.PRNGKey(6))[3]
    out["xla_env_step_flops"] = aot_compile(jax.jit(env.step), jax.random.PRNGKey(7), state.env_state,
                                            jnp.zeros(env.action_size), env_params)[3]
    out["analytic"] = analytic_update_flops(env.observation_size, env.action_size, tuple(config.hidden),
                                            config.batch_size)
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def random_batches(key, lead: tuple[int, ...], obs_size: int, action_size: int):
    """Random minibatches with leading shape ``lead`` (actions in [-1, 1], ~1% terminal)."""
    import jax
    import jax.numpy as jnp
    from jaxnav.sac import Transition

    k = jax.random.split(key, 5)
    return Transition(
        obs=jax.random.normal(k[0], lead + (obs_size,), jnp.float32),
        action=jnp.tanh(jax.random.normal(k[1], lead + (action_size,), jnp.float32)),
        reward=jax.random.normal(k[2], lead, jnp.float32),
        next_obs=jax.random.normal(k[3], lead + (obs_size,), jnp.float32),
        terminal=(jax.random.uniform(k[4], lead) < 0.01).astype(jnp.float32))


# -- worker: ours and the floor (same process, alternating) ------------------------------------------

def worker_jax(args: argparse.Namespace) -> dict:
    """Ours (the Trainer's compiled chunk) and the floor (bare vmapped update) for --worker-runs runs."""
    import jax
    import jax.numpy as jnp
    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer

    runs, steps, chunks = args.worker_runs, args.steps, args.chunks
    rewards, seeds = run_layout(runs)
    env, params = jaxnav.make("paper")
    batched, keys, spec = build_runs(params, rewards, seeds)
    config = SACConfig(chunk_steps=steps)
    trainer = Trainer(config, env, batched)
    out = {"runs": runs, "rewards": rewards, "seeds": seeds, "steps": steps, "chunks": chunks,
           "capacity": config.capacity, "batch_size": config.batch_size, "hidden": list(config.hidden),
           "min_fill": config.min_fill, "versions": jax_versions(), "state_bytes": trainer.estimate_bytes()}

    states, out["init_s"] = timed(trainer.init, keys)
    learner0 = jax.tree_util.tree_map(jnp.copy, states.learner)  # the floor starts from the same learner
    buffer_leaves = jax.tree_util.tree_leaves(states.buffer.data)
    out["buffer_bytes"] = sum(x.size * x.dtype.itemsize for x in buffer_leaves)
    out["largest_buffer_column_bytes"] = max(x.size * x.dtype.itemsize for x in buffer_leaves)

    # ours: compile the Trainer's own jitted chunk ahead of time, so compile time is separate.
    jitted = getattr(trainer, "_chunk", None)
    if jitted is not None and hasattr(jitted, "lower"):
        compiled, out["ours_compile_s"], out["ours_xla_memory"], _ = aot_compile(jitted, states, trainer.inputs)

        def ours_chunk(s):
            """One compiled chunk of every run (donates ``s``)."""
            return compiled(s, trainer.inputs)
    else:  # the Trainer changed shape: fall back to its public chunk, compile = first call - steady call
        ours_chunk, compiled = trainer.chunk, None
        out["ours_compile_s"], out["ours_xla_memory"] = None, None
    log(f"{runs} runs: ours compiled in {out['ours_compile_s'] or float('nan'):.1f} s")

    # Fill every buffer past a minibatch; from then on every step of every run updates.
    t0 = time.perf_counter()
    first_call = None
    filled_chunks = 0
    while True:
        states, secs = timed(ours_chunk, states)
        first_call = secs if first_call is None else first_call
        filled_chunks += 1
        if int(jnp.min(states.buffer.size)) >= config.min_fill:
            break
    states, _ = timed(ours_chunk, states)  # one all-learning chunk as warm-up
    out["fill_chunks"] = filled_chunks + 1
    out["fill_s"] = time.perf_counter() - t0
    log(f"{runs} runs: buffers filled to {int(jnp.min(states.buffer.size))} in {out['fill_s']:.1f} s")

    # floor: the bare update, vmapped over the runs, in a scan of `steps` updates.
    update = jax.vmap(trainer.update)
    hyper = trainer.inputs.hyper
    pool = random_batches(jax.random.PRNGKey(123), (POOL, runs, config.batch_size), env.observation_size,
                          env.action_size)

    def floor_chunk(learner, key, pool, hyper):
        """``steps`` bare SAC updates of every run on the pooled random minibatches."""
        def body(carry, i):
            """One vmapped update on pool entry i mod POOL."""
            learner, key = carry
            key, sub = jax.random.split(key)
            batch = jax.tree_util.tree_map(lambda x: jax.lax.dynamic_index_in_dim(x, i % POOL, 0, keepdims=False),
                                           pool)
            learner, losses = update(learner, batch, jax.random.split(sub, runs), hyper)
            return (learner, key), losses

        (learner, key), losses = jax.lax.scan(body, (learner, key), jnp.arange(steps))
        return learner, key, losses[-1]

    floor_jit = jax.jit(floor_chunk, donate_argnums=(0,))
    key = jax.random.PRNGKey(7)
    floor_c, out["floor_compile_s"], out["floor_xla_memory"], _ = aot_compile(floor_jit, learner0, key, pool, hyper)
    log(f"{runs} runs: floor compiled in {out['floor_compile_s']:.1f} s")
    learner, key, _ = jax.block_until_ready(floor_c(learner0, key, pool, hyper))  # warm-up

    steps_before = int(jnp.sum(states.total_steps))
    ours_s, floor_s = [], []
    for i in range(chunks):
        (learner, key, losses), secs = timed(floor_c, learner, key, pool, hyper)
        floor_s.append(secs)
        states, secs = timed(ours_chunk, states)
        ours_s.append(secs)
        log(f"{runs} runs: chunk {i + 1}/{chunks}: ours {runs * steps / ours_s[-1]:.1f} steps/s, "
            f"floor {runs * steps / floor_s[-1]:.1f} updates/s")
    done = int(jnp.sum(states.total_steps)) - steps_before
    if done != runs * steps * chunks:
        log(f"warning: {done} env steps in the timed chunks, expected {runs * steps * chunks} (runs finished/failed)")
    out["failed_runs"] = int(jnp.sum(states.failed))
    out["finite_floor_losses"] = bool(jnp.all(jnp.isfinite(losses)))
    out["ours"] = rate_summary(done / chunks, ours_s)
    out["floor"] = rate_summary(runs * steps, floor_s)
    if compiled is None:
        out["ours_compile_s"] = max(0.0, first_call - min(ours_s))
    if not args.skip_pieces:
        out["pieces"] = time_pieces(trainer, env, states, runs, steps, chunks)
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def time_pieces(trainer, env, states, runs: int, steps: int, chunks: int) -> dict:
    """Seconds per vmapped step of ours' two non-update pieces, each alone in a scan of ``steps``."""
    import jax
    import jax.numpy as jnp
    from jaxnav.sac import buffer_add, buffer_sample, sample_action

    cfg = trainer.config
    env_params = trainer.inputs.env_params

    def act_env(actor_params, env_state, obs, key, params):
        """Policy sample + env step (auto-reset) of one run."""
        k_act, k_env = jax.random.split(key)
        mean, std = trainer.actor.apply(actor_params, obs)
        action, _ = sample_action(mean, std, k_act)
        obs, env_state, reward, terminated, truncated, info = env.step(k_env, env_state, action, params)
        return env_state, obs, reward + info["final_obs"][0]

    def act_env_scan(actor_params, env_state, obs, key, params):
        """``steps`` policy + env steps of every run."""
        def body(carry, _):
            """One vmapped policy + env step."""
            env_state, obs, key = carry
            key, sub = jax.random.split(key)
            env_state, obs, r = jax.vmap(act_env)(actor_params, env_state, obs, jax.random.split(sub, runs), params)
            return (env_state, obs, key), r

        (env_state, obs, key), r = jax.lax.scan(body, (env_state, obs, key), None, length=steps)
        return env_state, obs, key, r.sum()

    def buffer_scan(buffer, key):
        """``steps`` buffer adds of random transitions and minibatch samples of every run."""
        def one(buffer, key):
            """Add one transition, then sample a minibatch (what ours does per step)."""
            k_t, k_s = jax.random.split(key)
            t = jax.tree_util.tree_map(lambda x: x[0], random_batches(k_t, (1,), env.observation_size,
                                                                      env.action_size))
            buffer = buffer_add(buffer, t, jnp.asarray(True))
            batch = buffer_sample(buffer, k_s, cfg.batch_size)
            return buffer, batch.reward.sum() + batch.obs.sum()

        def body(carry, _):
            """One vmapped add + sample."""
            buffer, key = carry
            key, sub = jax.random.split(key)
            buffer, s = jax.vmap(one)(buffer, jax.random.split(sub, runs))
            return (buffer, key), s

        (buffer, key), s = jax.lax.scan(body, (buffer, key), None, length=steps)
        return buffer, key, s.sum()

    out = {}
    a = (states.learner.actor_params, states.env_state, states.obs, jax.random.PRNGKey(1), env_params)
    c, out["act_env_compile_s"], _, _ = aot_compile(jax.jit(act_env_scan), *a)
    timed(c, *a)
    out["act_env"] = rate_summary(1.0, [timed(c, *a)[1] / steps for _ in range(chunks)])
    buffer = states.buffer  # the filled ring of the timed run (donated: ours is done with it)
    c, out["buffer_compile_s"], out["buffer_xla_memory"], _ = aot_compile(
        jax.jit(buffer_scan, donate_argnums=(0,)), buffer, jax.random.PRNGKey(2))
    key = jax.random.PRNGKey(2)
    (buffer, key, _), _ = timed(c, buffer, key)
    secs = []
    for _ in range(chunks):
        (buffer, key, _), s = timed(c, buffer, key)
        secs.append(s / steps)
    out["buffer"] = rate_summary(1.0, secs)
    return out


# -- worker: stable-baselines3 ---------------------------------------------------------------------

def worker_sb3(args: argparse.Namespace) -> dict:
    """One SB3 SAC learner on the gymnasium adapter, timed over the shared window."""
    import torch

    torch.set_num_threads(args.worker_threads)
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from jaxnav.gymnasium_env import GymnasiumNavEnv
    from jaxnav.sac import SACConfig

    config = SACConfig()
    rewards, seeds = run_layout(args.worker_runs)
    labels = [(r, s) for r in rewards for s in seeds]
    reward, seed = labels[args.worker_index % len(labels)]
    t0 = time.perf_counter()
    env = GymnasiumNavEnv(reward=reward)
    model = SAC("MlpPolicy", env, learning_rate=1e-3, buffer_size=config.capacity, learning_starts=config.batch_size,
                batch_size=config.batch_size, tau=1e-3, gamma=0.99, train_freq=1, gradient_steps=1,
                ent_coef="auto_1.0", target_entropy=-float(env.action_space.shape[0]),
                policy_kwargs={"net_arch": list(config.hidden)}, device="cpu", seed=seed, verbose=0)
    setup_s = time.perf_counter() - t0
    barrier, index, seconds = args.barrier, args.worker_index, args.sb3_seconds
    warm = config.batch_size + SB3_WARMUP

    class Window(BaseCallback):
        """Counts env steps (each followed by one update) inside the shared timed window, then stops."""

        def __init__(self):
            """Nothing timed yet."""
            super().__init__()
            self.start = None
            self.start_steps = 0
            self.rate = None
            self.steps = 0
            self.elapsed = 0.0

        def _on_step(self) -> bool:
            """Open the window after the warm-up (and the barrier), close it after ``seconds``."""
            if self.start is None:
                if self.num_timesteps < warm:
                    return True
                if barrier is not None:
                    (barrier / f"ready-{index}").touch()
                    deadline = time.time() + 900
                    while not (barrier / "go").exists():
                        if time.time() > deadline:
                            raise RuntimeError("SB3 barrier timed out")
                        time.sleep(0.01)
                self.start, self.start_steps = time.perf_counter(), self.num_timesteps
                return True
            self.elapsed = time.perf_counter() - self.start
            if self.elapsed >= seconds:
                self.steps = self.num_timesteps - self.start_steps
                self.rate = self.steps / self.elapsed
                return False
            return True

    window = Window()
    model.learn(total_timesteps=10 ** 9, callback=window)
    return {"reward": reward, "seed": seed, "threads": args.worker_threads, "setup_s": setup_s,
            "steps": window.steps, "seconds": window.elapsed, "per_s": window.rate,
            "updates": int(model._n_updates), "peak_rss_mb": peak_rss_mb(),
            "versions": versions("stable-baselines3", "torch", "gymnasium")}


# -- worker: rejax ---------------------------------------------------------------------------------

def worker_rejax(args: argparse.Namespace) -> dict:
    """rejax SAC on a gymnax adapter of NavEnv, train_iteration vmapped over the runs in a scan."""
    import gymnax  # noqa: F401 - rejax needs it; imported first so a missing install fails clearly
    import jax
    import jax.numpy as jnp
    import rejax
    from gymnax.environments import environment, spaces

    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig

    class GymnaxNav(environment.Environment):
        """``NavEnv`` with gymnax's pre-1.0 API: step_env returns (obs, state, reward, done, info)."""

        def __init__(self, nav, params):
            """Wrap ``nav`` with its default ``params``."""
            super().__init__()
            self.nav, self._params = nav, params

        @property
        def default_params(self):
            """The paper task's parameters."""
            return self._params

        def step_env(self, key, state, action, params):
            """One step; done = terminated or truncated (gymnax's step auto-resets on it)."""
            obs, state, reward, terminated, truncated, info = self.nav.step_env(key, state, action, params)
            return obs, state, reward, terminated | truncated, {"done_reason": info["done_reason"]}

        def reset_env(self, key, params):
            """Start at the paper's fixed start pose."""
            return self.nav.reset_env(key, params)

        def observation_space(self, params):
            """Box(46,) float32."""
            return spaces.Box(-jnp.inf, jnp.inf, (self.nav.observation_size,), jnp.float32)

        def action_space(self, params):
            """Box(2,) in [-1, 1] (v, omega)."""
            return spaces.Box(-1.0, 1.0, (self.nav.action_size,), jnp.float32)

        @property
        def num_actions(self) -> int:
            """Action dimensions."""
            return self.nav.action_size

    runs, steps, chunks = args.worker_runs, args.steps, args.chunks
    rewards, seeds = run_layout(runs)
    nav, params = jaxnav.make("paper")
    batched, keys, _ = build_runs(params, rewards, seeds)
    config = SACConfig()
    env = GymnaxNav(nav, params)
    algo = rejax.SAC.create(
        env=env, env_params=params, hidden_layer_sizes=tuple(config.hidden), batch_size=config.batch_size,
        buffer_size=config.capacity, fill_buffer=config.batch_size, learning_rate=1e-3, gamma=0.99,
        polyak=1.0 - 1e-3, target_update_freq=1, num_envs=1, num_epochs=1, total_timesteps=config.capacity,
        skip_initial_evaluation=True)

    def init(p, key):
        """rejax's initial train state of one run with env params ``p``."""
        return algo.replace(env_params=p).init_state(key)

    def chunk(ts, ps):
        """``steps`` train iterations (one env step + one update each) of every run."""
        def body(ts, _):
            """One vmapped train iteration."""
            return jax.vmap(lambda p, t: algo.replace(env_params=p).train_iteration(t))(ps, ts), None

        ts, _ = jax.lax.scan(body, ts, None, length=steps)
        return ts

    out = {"runs": runs, "rewards": rewards, "seeds": seeds, "steps": steps, "chunks": chunks,
           "versions": {**jax_versions(), **versions("rejax", "gymnax", "distrax")}}
    ts, out["init_s"] = timed(jax.jit(jax.vmap(init)), batched, keys)
    compiled, out["compile_s"], out["xla_memory"], _ = aot_compile(jax.jit(chunk, donate_argnums=(0,)), ts, batched)
    log(f"{runs} runs: rejax compiled in {out['compile_s']:.1f} s")
    t0 = time.perf_counter()
    fill = 0
    while True:
        ts, _ = timed(compiled, ts, batched)
        fill += 1
        if int(jnp.min(ts.global_step)) > algo.fill_buffer:
            break
    ts, _ = timed(compiled, ts, batched)
    out["fill_chunks"], out["fill_s"] = fill + 1, time.perf_counter() - t0
    before = int(jnp.sum(ts.global_step))
    secs = []
    for i in range(chunks):
        ts, s = timed(compiled, ts, batched)
        secs.append(s)
        log(f"{runs} runs: rejax chunk {i + 1}/{chunks}: {runs * steps / s:.1f} steps/s")
    done = int(jnp.sum(ts.global_step)) - before
    out["rejax"] = rate_summary(done / chunks, secs)
    out["peak_rss_mb"] = peak_rss_mb()
    return out


# -- orchestration ----------------------------------------------------------------------------------

def worker_command(python: str, kind: str, args: argparse.Namespace, out: Path, **extra) -> list[str]:
    """The command line of one measuring subprocess."""
    cmd = [python, str(Path(__file__).resolve()), "--worker", kind, "--worker-out", str(out),
           "--steps", str(args.steps), "--chunks", str(args.chunks), "--sb3-seconds", str(args.sb3_seconds)]
    if args.quick:
        cmd.append("--quick")
    if args.skip_pieces:
        cmd.append("--skip-pieces")
    for name, value in extra.items():
        cmd += [f"--{name.replace('_', '-')}", str(value)]
    return cmd


def run_worker(python: str, kind: str, args: argparse.Namespace, tmp: Path, **extra) -> dict:
    """Run one measurement in a subprocess; its JSON result, or {"error": ...}."""
    out = tmp / f"{kind}-{extra.get('worker_runs', 0)}-{extra.get('worker_index', 0)}.json"
    cmd = worker_command(python, kind, args, out, **extra)
    log(f"running {kind} {extra or ''}")
    try:
        proc = subprocess.run(cmd, cwd=REPO, timeout=args.timeout, stdout=sys.stderr)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {args.timeout:g} s"}
    if proc.returncode != 0 or not out.exists():
        return {"error": f"exit status {proc.returncode}"}
    return json.loads(out.read_text())


def run_sb3_group(args: argparse.Namespace, runs: int, procs: int, threads: int, tmp: Path) -> dict:
    """``procs`` concurrent SB3 learners with ``threads`` torch threads each, started together; summed rate."""
    barrier = Path(tempfile.mkdtemp(prefix=f"sb3-{runs}-{threads}-", dir=tmp))
    children = []
    for i in range(procs):
        out = barrier / f"out-{i}.json"
        cmd = worker_command(sys.executable, "sb3", args, out, worker_runs=runs, worker_index=i,
                             worker_threads=threads, barrier=barrier)
        children.append((subprocess.Popen(cmd, cwd=REPO, stdout=sys.stderr), out))
    log(f"SB3, {runs} runs: {procs} processes x {threads} torch threads; waiting for the warm-up")
    deadline = time.time() + args.timeout
    while len(list(barrier.glob("ready-*"))) < procs:
        if any(p.poll() is not None for p, _ in children) or time.time() > deadline:
            break
        time.sleep(0.05)
    (barrier / "go").touch()
    results, errors = [], []
    for p, out in children:
        try:
            code = p.wait(timeout=max(1.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            p.kill()
            code = "timeout"
        if code == 0 and out.exists():
            results.append(json.loads(out.read_text()))
        else:
            errors.append(f"process exit {code}")
    if errors or not results or any(r.get("per_s") is None for r in results):
        return {"error": "; ".join(errors) or "no timed window", "processes": results}
    rate = sum(r["per_s"] for r in results)
    log(f"SB3, {runs} runs, {procs} x {threads}: {rate:.1f} steps/s")
    return {"runs": runs, "processes_run": procs, "threads": threads, "per_s": rate, "per_process": results,
            "peak_rss_mb_max": max(r["peak_rss_mb"] for r in results), "versions": results[0]["versions"]}


def run_sb3(args: argparse.Namespace, runs: int, tmp: Path) -> dict:
    """SB3 with ``runs`` learners: ``min(runs, --sb3-procs)`` processes; with one process, the faster of
    all-cores and one torch thread (torch's thread pool can collapse on a loaded machine)."""
    cores = usable_cores()
    procs = min(runs, args.sb3_procs)
    if args.sb3_threads:
        candidates = [args.sb3_threads]
    elif procs == 1 and cores > 1:
        candidates = [cores, 1]
    else:
        candidates = [max(1, cores // procs)]
    trials = [run_sb3_group(args, runs, procs, t, tmp) for t in candidates]
    good = [t for t in trials if "error" not in t]
    if not good:
        return trials[0]
    best = dict(max(good, key=lambda t: t["per_s"]))
    best["thread_trials"] = {str(t["threads"]): t["per_s"] for t in good}
    return best


def rejax_python(args: argparse.Namespace) -> str | None:
    """The interpreter that has rejax: --rejax-python, $REJAX_PYTHON, the default venv (None if none)."""
    for candidate in (args.rejax_python, os.environ.get("REJAX_PYTHON"), str(DEFAULT_REJAX_PYTHON)):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def measure(args: argparse.Namespace, argv: list[str]) -> dict:
    """Run every part in its subprocess; the raw results."""
    results = {"command": command_line(__file__, argv), "commit": git_state(["jaxnav", "benchmarks/train_throughput.py"]),
               "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "machine": {"cpu": cpu_model(), "logical_cores": os.cpu_count(), "usable_cores": usable_cores(),
                           "python": platform.python_version(), "platform": platform.platform()},
               "load_before": load_average(),
               "args": {k: getattr(args, k) for k in ("runs", "steps", "chunks", "sb3_seconds", "sb3_procs", "quick")},
               "jax": {}, "rejax": {}, "sb3": {}}
    log(f"load before: {results['load_before']}")
    py_rejax = None if args.skip_rejax else rejax_python(args)
    if not args.skip_rejax and py_rejax is None:
        results["rejax_missing"] = (f"no rejax interpreter (tried --rejax-python, $REJAX_PYTHON, "
                                    f"{DEFAULT_REJAX_PYTHON}); see the module docstring for its venv")
        log(results["rejax_missing"])
    results["rejax_python"] = py_rejax
    with tempfile.TemporaryDirectory(prefix="train_throughput-") as tmp_name:
        tmp = Path(tmp_name)
        results["peak"] = run_worker(sys.executable, "peak", args, tmp)
        for runs in args.runs:
            results["jax"][str(runs)] = run_worker(sys.executable, "jax", args, tmp, worker_runs=runs)
            if py_rejax:
                results["rejax"][str(runs)] = run_worker(py_rejax, "rejax", args, tmp, worker_runs=runs)
        if not args.skip_sb3:
            for runs in args.runs:
                results["sb3"][str(runs)] = run_sb3(args, runs, tmp)
    results["load_after"] = load_average()
    log(f"load after: {results['load_after']}")
    return results


# -- report -----------------------------------------------------------------------------------------

def _get(d: dict | None, *path):
    """Nested lookup that yields None on any missing level or on an error record."""
    for key in path:
        if not isinstance(d, dict) or "error" in d or key not in d:
            return None
        d = d[key]
    return d


def _num(x, digits: int = 0) -> str:
    """A number with thousands separators, or an em dash."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return f"{x:,.{digits}f}"


def _ratio(a, b) -> str:
    """a / b as '1.23x', or an em dash."""
    if a is None or b is None or b == 0:
        return "—"
    return f"{a / b:.2f}x"


def analytic(results: dict) -> dict:
    """The analytic FLOP count the peak worker made from the real sizes (the paper's sizes if it failed)."""
    return _get(results.get("peak"), "analytic") or analytic_update_flops(46, 2, (256, 256), 256)


def rows(results: dict) -> list[dict]:
    """One dict per run count with every number the tables show."""
    peak = results.get("peak", {})
    flops = analytic(results)
    update_flops = _get(peak, "xla_update_flops") or flops["update_flops"]
    step_flops = update_flops + (_get(peak, "xla_act_flops") or flops["act_flops"]) + (
        _get(peak, "xla_env_step_flops") or 0.0)
    peak_gflops = _get(peak, "matmul_large", "gflops")
    out = []
    for runs in results["args"]["runs"]:
        j = results["jax"].get(str(runs), {})
        rj = results["rejax"].get(str(runs))
        sb = results["sb3"].get(str(runs))
        ours, floor = _get(j, "ours", "per_s"), _get(j, "floor", "per_s")
        row = {"runs": runs, "ours": ours, "floor": floor, "sb3": _get(sb, "per_s"), "rejax": _get(rj, "rejax", "per_s"),
               "ours_median": _get(j, "ours", "per_s_median"), "floor_median": _get(j, "floor", "per_s_median"),
               "rejax_median": _get(rj, "rejax", "per_s_median"),
               "ours_gflops": ours * step_flops / 1e9 if ours else None,
               "floor_gflops": floor * update_flops / 1e9 if floor else None, "peak_gflops": peak_gflops,
               "sb3_gflops": _get(sb, "per_s") * update_flops / 1e9 if _get(sb, "per_s") else None,
               "rejax_gflops": _get(rj, "rejax", "per_s") * update_flops / 1e9 if _get(rj, "rejax", "per_s") else None,
               "sb3_trials": _get(sb, "thread_trials"),
               "sb3_per_process": [q.get("per_s") for q in (_get(sb, "per_process") or [])],
               "ours_compile": _get(j, "ours_compile_s"), "floor_compile": _get(j, "floor_compile_s"),
               "rejax_compile": _get(rj, "compile_s"), "jax_rss": _get(j, "peak_rss_mb"),
               "rejax_rss": _get(rj, "peak_rss_mb"), "sb3_rss": _get(sb, "peak_rss_mb_max"),
               "sb3_procs": _get(sb, "processes_run"), "sb3_threads": _get(sb, "threads"),
               "ours_temp": _get(j, "ours_xla_memory", "temp_size_in_bytes"),
               "rejax_temp": _get(rj, "xla_memory", "temp_size_in_bytes"),
               "buffer_bytes": _get(j, "buffer_bytes"), "column_bytes": _get(j, "largest_buffer_column_bytes"),
               "act_env_s": _get(j, "pieces", "act_env", "seconds"), "buffer_s": _get(j, "pieces", "buffer", "seconds"),
               "errors": {k: v["error"] for k, v in (("ours/floor", j), ("rejax", rj), ("SB3", sb))
                          if isinstance(v, dict) and "error" in v}}
        out.append(row)
    return out


def verdicts(table: list[dict]) -> list[str]:
    """The issue's targets at TARGET_RUNS runs, each MET / MISSED / not measured."""
    row = next((r for r in table if r["runs"] == TARGET_RUNS), None)
    lines = []
    for name, label in (("floor", "the floor"), ("sb3", "SB3"), ("rejax", "rejax")):
        want = TARGETS[name]
        if row is None or row["ours"] is None or row[name] is None:
            lines.append(f"ours >= {want:g}x {label} at {TARGET_RUNS} runs: not measured")
            continue
        ratio = row["ours"] / row[name]
        lines.append(f"ours >= {want:g}x {label} at {TARGET_RUNS} runs: {'MET' if ratio >= want else 'MISSED'} "
                     f"({ratio:.3f}x)")
    return lines


def diagnosis(table: list[dict]) -> list[str]:
    """Measured explanations of each floor gap: XLA temporaries that hold a buffer copy, and the pieces."""
    notes = []
    for r in table:
        if r["ours"] is None or r["floor"] is None:
            continue
        ms_ours, ms_floor = r["runs"] / r["ours"] * 1e3, r["runs"] / r["floor"] * 1e3
        parts = [f"{r['runs']} runs: ours {ms_ours:.1f} ms per vmapped step vs floor {ms_floor:.1f} ms"]
        if r["act_env_s"] and r["buffer_s"]:
            act_env, buf = min(r["act_env_s"]) * 1e3, min(r["buffer_s"]) * 1e3
            parts.append(f"policy + env alone {act_env:.2f} ms, buffer add + sample alone {buf:.2f} ms, "
                         f"so floor + pieces = {ms_floor + act_env + buf:.1f} ms")
        if r["ours_temp"] is not None and r["column_bytes"]:
            copied = r["ours_temp"] >= 0.5 * r["column_bytes"]
            parts.append(f"XLA temporaries of the chunk {r['ours_temp'] / 2**20:.1f} MiB vs the largest buffer "
                         f"column {r['column_bytes'] / 2**20:.1f} MiB"
                         + (" -> the chunk keeps a copy of a replay-buffer column per step" if copied else ""))
        notes.append("; ".join(parts))
    return notes


def format_tables(results: dict) -> str:
    """The Markdown tables: throughput and ratios, then costs."""
    table = rows(results)
    lines = ["| runs | ours steps/s | floor updates/s | SB3 steps/s | rejax steps/s | ours / floor | ours / SB3 "
             "| ours / rejax |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        lines.append(f"| {r['runs']} | {_num(r['ours'], 1)} | {_num(r['floor'], 1)} | {_num(r['sb3'], 1)} | "
                     f"{_num(r['rejax'], 1)} | {_ratio(r['ours'], r['floor'])} | {_ratio(r['ours'], r['sb3'])} | "
                     f"{_ratio(r['ours'], r['rejax'])} |")
    lines += ["", "| runs | GFLOP/s (% of matmul peak) ours / floor / SB3 / rejax | compile s ours / floor / rejax | "
              "peak RSS MiB ours+floor / rejax / SB3 per process | median steps/s ours / floor / rejax | "
              "SB3 processes x threads |", "|---:|---:|---:|---:|---:|---:|"]
    for r in table:
        def pct(g):
            """GFLOP/s and its share of the large-matmul rate."""
            if g is None:
                return "—"
            return f"{g:.1f} ({100 * g / r['peak_gflops']:.0f}%)" if r["peak_gflops"] else f"{g:.1f}"
        sb3 = f"{r['sb3_procs']} x {r['sb3_threads']}" if r["sb3_procs"] else "—"
        lines.append(f"| {r['runs']} | {pct(r['ours_gflops'])} / {pct(r['floor_gflops'])} / {pct(r['sb3_gflops'])} / "
                     f"{pct(r['rejax_gflops'])} | "
                     f"{_num(r['ours_compile'], 1)} / {_num(r['floor_compile'], 1)} / {_num(r['rejax_compile'], 1)} | "
                     f"{_num(r['jax_rss'])} / {_num(r['rejax_rss'])} / {_num(r['sb3_rss'])} | "
                     f"{_num(r['ours_median'], 1)} / {_num(r['floor_median'], 1)} / {_num(r['rejax_median'], 1)} | "
                     f"{sb3} |")
    return "\n".join(lines)


def flops_lines(results: dict) -> list[str]:
    """FLOPs per update (analytic and XLA), per env step, and the machine's measured matmul rate."""
    f = analytic(results)
    peak = results.get("peak", {})
    xla = _get(peak, "xla_update_flops")
    lines = [f"FLOPs per update (batch 256, 256x256 actor and twin critics): analytic {f['update_flops'] / 1e6:.1f} "
             f"MFLOP of matmuls (critic loss {f['critic_loss_flops'] / 1e6:.1f}, actor loss "
             f"{f['actor_loss_flops'] / 1e6:.1f}); XLA cost_analysis "
             + (f"{xla / 1e6:.1f} MFLOP (analytic / XLA = {f['update_flops'] / xla:.3f})" if xla else "unavailable")
             + f"; {f['actor_params'] + f['critic_params']:,} parameters."]
    act, env_step = _get(peak, "xla_act_flops"), _get(peak, "xla_env_step_flops")
    if act is not None or env_step is not None:
        lines.append(f"Per env step ours also runs the policy ({_num(act)} FLOP, XLA) and the env step "
                     f"({_num(env_step)} FLOP, XLA); ours' GFLOP/s counts update + policy + env step.")
    big, small = _get(peak, "matmul_large"), _get(peak, "matmul_256")
    if big:
        lines.append(f"Measured fp32 matmul rate: {big['gflops']:.1f} GFLOP/s ({big['n']}^3 jnp.dot, the '% peak' "
                     f"base); {small['gflops']:.1f} GFLOP/s for a chain of 256x256x256 products.")
    return lines


def format_record(results: dict) -> str:
    """The RESULTS.md section: tables, targets, diagnosis, machine, load, settings and the command."""
    m, a = results["machine"], results["args"]
    table = rows(results)
    jv = next((_get(v, "versions") for v in results["jax"].values() if _get(v, "versions")), {}) or {}
    sb3v = next((_get(v, "versions") for v in results["sb3"].values() if _get(v, "versions")), {}) or {}
    rjv = next((_get(v, "versions") for v in results["rejax"].values() if _get(v, "versions")), {}) or {}
    lines = [SECTION_BEGIN, "## SAC training throughput (total env steps/s over all runs, one update per step)", "",
             format_tables(results), ""]
    lines += [f"**{v}**" if "MISSED" in v or "MET" in v else v for v in verdicts(table)]
    lines.append("")
    lines += [f"- {x}" for x in flops_lines(results)]
    for note in diagnosis(table):
        lines.append(f"- Floor gap, {note}.")
    for r in table:
        if r["sb3_trials"] and len(r["sb3_trials"]) > 1:
            trials = ", ".join(f"{t} torch thread(s) {v:.1f} steps/s" for t, v in r["sb3_trials"].items())
            lines.append(f"- SB3, {r['runs']} run(s), one process: {trials} (the table keeps the faster).")
        elif len(r["sb3_per_process"]) > 1:
            each = " + ".join(f"{v:.1f}" for v in r["sb3_per_process"])
            lines.append(f"- SB3, {r['runs']} runs: {each} steps/s from its {len(r['sb3_per_process'])} concurrent "
                         f"processes.")
    for r in table:
        for part, err in r["errors"].items():
            lines.append(f"- {r['runs']} runs, {part}: not measured ({err}).")
    if results.get("rejax_missing"):
        lines.append(f"- rejax: {results['rejax_missing']}.")
    lines += [
        f"- Command: `{results['command']}` (commit {results['commit']}, {results['date']})",
        f"- Machine: {m['cpu']}; {m['logical_cores']} logical cores ({m['usable_cores']} usable); Python "
        f"{m['python']}; jax {jv.get('jax')} / jaxlib {jv.get('jaxlib')} ({jv.get('backend')}, {jv.get('devices')} "
        f"device), flax {jv.get('flax')}, optax {jv.get('optax')}; torch {sb3v.get('torch')}, stable-baselines3 "
        f"{sb3v.get('stable-baselines3')}, gymnasium {sb3v.get('gymnasium')}; rejax {rjv.get('rejax')} with gymnax "
        f"{rjv.get('gymnax')} (interpreter `{results.get('rejax_python')}`, jax {rjv.get('jax')})",
        f"- Load before: `{results['load_before']}`; after: `{results['load_after']}`",
    ]
    busy = one_minute_load(results["load_before"])
    if busy is not None and busy > 0.5 * m["usable_cores"]:
        lines.append(f"  **The machine was busy (1-min load {busy:g} on {m['usable_cores']} cores): indicative "
                     f"numbers only; rerun the command on a quiet machine.**")
    lines += [
        f"- Settings: paper env and SAC (256x256, batch 256, buffer 300,000, Adam 1e-3, gamma 0.99, tau 1e-3, one "
        f"update per env step after 256 transitions); runs = 4 rewards x N/4 seeds (RFAC x N seeds when N is not a "
        f"multiple of 4); ours and rejax: {a['steps']} steps per compiled chunk, best (and median) of {a['chunks']} "
        f"timed chunks after the fill; floor: the bare `Trainer.update` vmapped over the runs, {a['steps']} per "
        f"call on random minibatches, its calls alternating with ours in one process; SB3: concurrent learners "
        f"(processes x torch threads above), one {a['sb3_seconds']:g} s window each after {SB3_WARMUP} steps past "
        f"learning_starts, rates summed (for runs > processes an upper bound of that many SB3 learners).",
        "- Compile: `jit(...).lower(...).compile()` timed; peak RSS: `ru_maxrss` of each measuring process (ours "
        "and the floor share one).",
        SECTION_END]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Dispatch a worker, or run every measurement, print the tables and optionally record them."""
    global _ROLE
    argv = sys.argv[1:] if argv is None else list(argv)
    args = resolve_defaults(build_parser().parse_args(argv))
    if args.worker:
        _ROLE = f"{args.worker}{args.worker_runs if args.worker != 'peak' else ''}"
        work = {"peak": worker_peak, "jax": worker_jax, "sb3": worker_sb3, "rejax": worker_rejax}[args.worker]
        result = work(args)
        if args.worker_out:
            args.worker_out.write_text(json.dumps(result))
        else:
            print(RESULT_PREFIX + json.dumps(result))
        return 0

    if args.report_from:
        results = json.loads(args.report_from.read_text())
    else:
        results = measure(args, argv)
    table = rows(results)
    print("\nSAC training throughput (total env steps/s, one update per env step)\n")
    print(format_tables(results))
    print()
    for line in verdicts(table) + flops_lines(results) + diagnosis(table):
        print(line)
    for r in table:
        for part, err in r["errors"].items():
            print(f"{r['runs']} runs, {part}: not measured ({err})")
    print(f"load before: {results['load_before']}\nload after:  {results['load_after']}")
    if args.json and not args.report_from:
        args.json.write_text(json.dumps(results, indent=2))
    if args.record:
        write_section(args.results, format_record(results), SECTION_BEGIN, SECTION_END)
        log(f"recorded in {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
