"""The measuring processes of benchmarks/train_throughput.py: ours, the floor (bare update), SB3 and rejax."""

from __future__ import annotations

import argparse
import statistics
import time

from _common import QUICK_SAC, log, peak_rss_mb, versions
from _train_flops import aot_compile, analytic_update_flops, memory_of, timed
from _turns import Turn

RESULT_PREFIX = "RESULT_JSON "


REWARD_NAMES = ("RFAC", "RFWAC", "RFWSR", "RFWSRAC")


SB3_WARMUP = 32  # SB3 steps after learning_starts before its timed window opens


POOL = 4  # random minibatches per run that the floor cycles through


def run_layout(runs: int) -> tuple[list[str], list[int]]:
    """Rewards and seeds of ``runs`` runs: the four variants x runs/4 seeds, else RFAC x runs seeds."""
    if runs % len(REWARD_NAMES) == 0:
        return list(REWARD_NAMES), list(range(runs // len(REWARD_NAMES)))
    return ["RFAC"], list(range(runs))


def rate_summary(work: float, seconds: list[float]) -> dict:
    """Best and median rate of ``work`` units done in each of ``seconds``."""
    return {"seconds": seconds, "per_s": work / min(seconds), "per_s_median": work / statistics.median(seconds)}


def sac_config(args: argparse.Namespace, **fields):
    """The paper's SACConfig (``QUICK_SAC``'s tiny one under ``--quick``) with ``fields`` set."""
    from jaxnav.sac import SACConfig

    return SACConfig(**{**(QUICK_SAC if args.quick else {}), **fields})


def turn_of(args: argparse.Namespace, name: str) -> Turn:
    """This process's side of the parent's turns (no turns without ``--turns``)."""
    return Turn(args.turns, args.turn_name or name, args.worker_index, args.timeout)


def jax_versions() -> dict:
    """jax/jaxlib/flax/optax versions and the default backend of this interpreter."""
    import jax

    return {**versions("jax", "jaxlib", "flax", "optax"), "backend": jax.default_backend(),
            "devices": len(jax.devices())}


def worker_peak(args: argparse.Namespace) -> dict:
    """fp32 matmul rate of this machine and XLA's FLOP count of one update, one act and one env step."""
    import jax
    import jax.numpy as jnp
    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer, sample_action

    out = {"versions": jax_versions()}
    n = 256 if args.quick else 2048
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

    config = sac_config(args)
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
    out["sizes"] = {"hidden": list(config.hidden), "batch_size": config.batch_size}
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


def floor_chunk(trainer, runs: int, steps: int):
    """The floor: ``(learner, key, pool, hyper) -> (learner, key, losses)``, ``steps`` bare vmapped updates.

    Step i trains every run on pool entry i mod ``len(pool)``, so no sampling or env work is timed.
    """
    import jax
    import jax.numpy as jnp

    update = jax.vmap(trainer.update)

    def chunk(learner, key, pool, hyper):
        """``steps`` updates of every run; the losses of each step."""
        def body(carry, i):
            """One vmapped update on pool entry i mod the pool's size."""
            learner, key = carry
            key, sub = jax.random.split(key)
            size = jax.tree_util.tree_leaves(pool)[0].shape[0]
            batch = jax.tree_util.tree_map(lambda x: jax.lax.dynamic_index_in_dim(x, i % size, 0, keepdims=False),
                                           pool)
            learner, losses = update(learner, batch, jax.random.split(sub, runs), hyper)
            return (learner, key), losses

        (learner, key), losses = jax.lax.scan(body, (learner, key), jnp.arange(steps))
        return learner, key, losses

    return chunk


def worker_jax(args: argparse.Namespace) -> dict:
    """Ours (the Trainer's compiled chunk) and the floor (bare vmapped update) for --worker-runs runs."""
    import jax
    import jax.numpy as jnp
    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import Trainer

    runs, steps, chunks = args.worker_runs, args.steps, args.chunks
    rewards, seeds = run_layout(runs)
    env, params = jaxnav.make("paper")
    batched, keys, spec = build_runs(params, rewards, seeds)
    config = sac_config(args, chunk_steps=steps)
    trainer = Trainer(config, env, batched)
    turn = turn_of(args, "jax")
    out = {"runs": runs, "rewards": rewards, "seeds": seeds, "steps": steps, "chunks": chunks,
           "capacity": config.capacity, "batch_size": config.batch_size, "hidden": list(config.hidden),
           "min_fill": config.min_fill, "versions": jax_versions(), "state_bytes": trainer.estimate_bytes()}

    states, out["init_s"] = timed(trainer.init, keys)
    learner0 = jax.tree_util.tree_map(jnp.copy, states.learner)  # the floor starts from the same learner
    buffer_leaves = jax.tree_util.tree_leaves(states.buffer.data)
    out["buffer_bytes"] = sum(x.size * x.dtype.itemsize for x in buffer_leaves)
    out["largest_buffer_column_bytes"] = max(x.size * x.dtype.itemsize for x in buffer_leaves)

    # ours: the Trainer's own chunk, compiled ahead of time through its public API (so compile time is apart
    # and a changed chunk signature cannot leave this benchmark behind); XLA's sizes from that executable.
    out["ours_compile_s"] = trainer.compile(states)
    out["ours_xla_memory"] = memory_of(getattr(trainer, "_compiled", None))

    def ours_chunk(s):
        """One compiled chunk of ``steps`` env steps of every run (donates ``s``)."""
        return trainer.chunk(s)

    log(f"{runs} runs: ours compiled in {out['ours_compile_s']:.1f} s")

    # Fill every buffer past a minibatch; from then on every step of every run updates.
    t0 = time.perf_counter()
    filled_chunks = 0
    while True:
        states, _ = timed(ours_chunk, states)
        filled_chunks += 1
        if int(jnp.min(states.buffer.size)) >= config.min_fill:
            break
    states, _ = timed(ours_chunk, states)  # one all-learning chunk as warm-up
    out["fill_chunks"] = filled_chunks + 1
    out["fill_s"] = time.perf_counter() - t0
    log(f"{runs} runs: buffers filled to {int(jnp.min(states.buffer.size))} in {out['fill_s']:.1f} s")

    # floor: the bare update, vmapped over the runs, in a scan of `steps` updates.
    hyper = trainer.inputs.hyper
    pool = random_batches(jax.random.PRNGKey(123), (POOL, runs, config.batch_size), env.observation_size,
                          env.action_size)
    floor_jit = jax.jit(floor_chunk(trainer, runs, steps), donate_argnums=(0,))
    key = jax.random.PRNGKey(7)
    floor_c, out["floor_compile_s"], out["floor_xla_memory"], _ = aot_compile(floor_jit, learner0, key, pool, hyper)
    log(f"{runs} runs: floor compiled in {out['floor_compile_s']:.1f} s")
    learner, key, _ = jax.block_until_ready(floor_c(learner0, key, pool, hyper))  # warm-up
    turn.end(0)

    steps_before = int(jnp.sum(states.total_steps))
    ours_s, floor_s = [], []
    for i in range(chunks):
        turn.begin(i + 1)
        (learner, key, losses), secs = timed(floor_c, learner, key, pool, hyper)
        floor_s.append(secs)
        states, secs = timed(ours_chunk, states)
        ours_s.append(secs)
        turn.end(i + 1)
        log(f"{runs} runs: chunk {i + 1}/{chunks}: ours {runs * steps / ours_s[-1]:.1f} steps/s, "
            f"floor {runs * steps / floor_s[-1]:.1f} updates/s")
    done = int(jnp.sum(states.total_steps)) - steps_before
    if done != runs * steps * chunks:
        log(f"warning: {done} env steps in the timed chunks, expected {runs * steps * chunks} (runs finished/failed)")
    out["failed_runs"] = int(jnp.sum(states.failed))
    out["finite_floor_losses"] = bool(jnp.all(jnp.isfinite(losses)))
    out["ours"] = rate_summary(done / chunks, ours_s)
    out["floor"] = rate_summary(runs * steps, floor_s)
    if not args.skip_pieces:
        turn.begin(chunks + 1)
        out["pieces"] = time_pieces(trainer, env, states, runs, steps, chunks)
        turn.end(chunks + 1)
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


def worker_sb3(args: argparse.Namespace) -> dict:
    """One SB3 SAC learner on the gymnasium adapter, timed over ``--chunks`` windows, each on its turn."""
    import torch

    torch.set_num_threads(args.worker_threads)
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from jaxnav.gymnasium_env import GymnasiumNavEnv

    config = sac_config(args)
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
    turn, seconds, windows = turn_of(args, "sb3"), args.sb3_seconds, args.chunks
    warm = config.batch_size + SB3_WARMUP

    class Windows(BaseCallback):
        """Counts env steps (each followed by one update) in ``windows`` timed windows, each of ``seconds`` and
        opened on its turn; learning stops after the last."""

        def __init__(self):
            """Nothing timed yet."""
            super().__init__()
            self.window = 0  # the window open (0 during the warm-up)
            self.start = self.start_steps = None
            self.steps, self.seconds = [], []

        def _open(self) -> None:
            """Wait for the next window's turn and start its clock."""
            self.window += 1
            turn.begin(self.window)
            self.start, self.start_steps = time.perf_counter(), self.num_timesteps

        def _on_step(self) -> bool:
            """Open the first window after the warm-up, close each after ``seconds``."""
            if self.window == 0:
                if self.num_timesteps < warm:
                    return True
                turn.end(0)
                self._open()
                return True
            elapsed = time.perf_counter() - self.start
            if elapsed < seconds:
                return True
            self.steps.append(self.num_timesteps - self.start_steps)
            self.seconds.append(elapsed)
            turn.end(self.window)
            if self.window == windows:
                return False
            self._open()
            return True

    cb = Windows()
    model.learn(total_timesteps=10 ** 9, callback=cb)
    rates = [n / s for n, s in zip(cb.steps, cb.seconds)]
    return {"reward": reward, "seed": seed, "threads": args.worker_threads, "setup_s": setup_s,
            "steps": cb.steps, "seconds": cb.seconds, "rates": rates, "per_s": max(rates),
            "updates": int(model._n_updates), "peak_rss_mb": peak_rss_mb(),
            "versions": versions("stable-baselines3", "torch", "gymnasium")}


def worker_rejax(args: argparse.Namespace) -> dict:
    """rejax SAC on jaxnav's gymnax adapter (jaxnav.gymnax), train_iteration vmapped over the runs in a scan."""
    import gymnax  # noqa: F401 - rejax needs it; imported first so a missing install fails clearly
    import jax
    import jax.numpy as jnp
    import rejax

    import jaxnav
    from jaxnav.experiment.runs import build_runs
    from jaxnav.gymnax import GymnaxNavEnv

    runs, steps, chunks = args.worker_runs, args.steps, args.chunks
    rewards, seeds = run_layout(runs)
    nav, params = jaxnav.make("paper")
    batched, keys, _ = build_runs(params, rewards, seeds)
    config = sac_config(args)
    env = GymnaxNavEnv(nav, params)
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
    turn = turn_of(args, "rejax")
    turn.end(0)
    before = int(jnp.sum(ts.global_step))
    secs = []
    for i in range(chunks):
        turn.begin(i + 1)
        ts, s = timed(compiled, ts, batched)
        secs.append(s)
        turn.end(i + 1)
        log(f"{runs} runs: rejax chunk {i + 1}/{chunks}: {runs * steps / s:.1f} steps/s")
    done = int(jnp.sum(ts.global_step)) - before
    out["rejax"] = rate_summary(done / chunks, secs)
    out["peak_rss_mb"] = peak_rss_mb()
    return out
