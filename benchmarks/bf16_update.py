"""Would a bf16 compute dtype pay? The bare SAC update with bf16 matmul inputs against float32.

    python benchmarks/bf16_update.py                  # runs 1,2,4,16, prints a table
    python benchmarks/bf16_update.py --record         # also writes the section into benchmarks/RESULTS.md
    python benchmarks/bf16_update.py --quick          # smoke test of the script: a tiny SAC, seconds

Each layer's matmul takes bf16 inputs and accumulates in f32 (``preferred_element_type``); parameters,
optimizer state and every other op stay f32. The gradient is a ``custom_vjp``: the cotangent is cast to
bf16 and the weight gradient x^T g takes an explicitly materialised transpose, since the CPU's bf16 dot
path (YNNPACK, the one that uses AMX) refuses a transposed left operand and XLA would fold a plain
``.T`` into the dot. jaxnav keeps no ``compute_dtype`` option: this script is where the measured
answer comes from (benchmarks/RESULTS.md, "A bf16 compute dtype"). Both variants are compiled in one
process, pinned to one core with single-threaded XLA (the layout of ``train.py --workers``), and their
timed chunks alternate, so load changes hit both alike.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

from _common import (QUICK_SAC, LoadWatch, add_record_flags, command_line, cpu_model, git_state, positive_int_list,
                     refuse_busy_start, refuse_quick_record, report_section)

BEGIN, END = "<!-- bf16:begin -->", "<!-- bf16:end -->"
TARGET = 1.3  # keep the option only at >= 1.3x the f32 update floor


def bf16_dense_patch():
    """A ``flax.linen`` stand-in whose ``Dense`` computes bf16 x bf16 -> f32 matmuls with the custom gradient."""
    import flax.linen as nn
    import jax
    import jax.numpy as jnp

    bf16, f32 = jnp.bfloat16, jnp.float32

    def dot(x, w, contract_x, contract_w):
        return jax.lax.dot_general(x, w, (((contract_x,), (contract_w,)), ((), ())), preferred_element_type=f32)

    @jax.custom_vjp
    def matmul(x, w):
        return dot(x.astype(bf16), w.astype(bf16), x.ndim - 1, 0)

    def forward(x, w):
        xb, wb = x.astype(bf16), w.astype(bf16)
        return dot(xb, wb, x.ndim - 1, 0), (xb, wb)

    def backward(res, g):
        xb, wb = res
        gb = g.astype(bf16)
        dx = dot(gb, wb, g.ndim - 1, 1)
        x2, g2 = xb.reshape(-1, xb.shape[-1]), gb.reshape(-1, gb.shape[-1])
        xt = jax.lax.optimization_barrier(jnp.transpose(x2))  # a real transpose, not one folded into the dot
        return dx, dot(xt, g2, 1, 0)

    matmul.defvjp(forward, backward)

    def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
        return matmul(lhs, rhs)  # Dense contracts the last axis of the input with the kernel's first

    class Linen:
        def __getattr__(self, name):
            return functools.partial(nn.Dense, dot_general=dot_general) if name == "Dense" else getattr(nn, name)

    return Linen()


def update_chunk(runs: int, steps: int, bf16: bool, quick: bool = False):
    """A compiled chunk of ``steps`` vmapped bare updates over ``runs`` paper runs, its learner and inputs."""
    import jax
    import jaxnav
    from _train_workers import POOL, floor_chunk, random_batches, run_layout
    from jaxnav.experiment.runs import build_runs
    from jaxnav.sac import SACConfig, Trainer, networks

    original = networks.nn
    if bf16:
        networks.nn = bf16_dense_patch()
    try:
        env, params = jaxnav.make("paper")
        batched, keys, _ = build_runs(params, *run_layout(runs))
        trainer = Trainer(SACConfig(chunk_steps=steps, **(QUICK_SAC if quick else {})), env, batched)
        learner = trainer.init(keys).learner
        hyper = trainer.inputs.hyper
        pool = random_batches(jax.random.PRNGKey(123), (POOL, runs, trainer.config.batch_size),
                              env.observation_size, env.action_size)
        chunk = jax.jit(functools.partial(floor_chunk(trainer, runs, steps), pool=pool, hyper=hyper))
        compiled = chunk.lower(learner, jax.random.PRNGKey(0)).compile()
    finally:
        networks.nn = original
    return compiled, learner


def measure(runs: int, steps: int, chunks: int, quick: bool = False) -> dict:
    """Best and median updates/s of both variants, alternating chunks, and their first-chunk losses."""
    import jax
    import numpy as np

    out = {}
    variants = {name: update_chunk(runs, steps, name == "bf16", quick) for name in ("f32", "bf16")}
    state = {}
    for name, (compiled, learner) in variants.items():
        learner, key, losses = jax.block_until_ready(compiled(learner, jax.random.PRNGKey(0)))  # warm-up
        state[name] = (learner, key)
        out[name] = {"seconds": [], "first_losses": np.asarray(losses[0]).tolist(),
                     "finite": bool(np.all(np.isfinite(np.asarray(losses))))}
    for _ in range(chunks):
        for name, (compiled, _) in variants.items():
            tic = time.perf_counter()
            learner, key, losses = jax.block_until_ready(compiled(*state[name]))
            out[name]["seconds"].append(time.perf_counter() - tic)
            state[name] = (learner, key)
            out[name]["finite"] &= bool(np.all(np.isfinite(np.asarray(losses))))
    for name in variants:
        secs = out[name]["seconds"]
        out[name]["best"] = runs * steps / min(secs)
        out[name]["median"] = runs * steps / float(np.median(secs))
    return out


def main(argv=None) -> int:
    """Measure each run count, print the table, optionally record it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=positive_int_list("--runs"), default=None,
                        help="vmapped runs to measure, comma list (default 1,2,4,16; quick 2)")
    parser.add_argument("--updates", type=int, default=None,
                        help="updates per timed chunk over all runs (default 800; quick 8)")
    parser.add_argument("--chunks", type=int, default=None, help="timed chunks per variant (default 5; quick 1)")
    parser.add_argument("--core", type=int, default=None,
                        help="the core to pin to (default: the first usable one); name a quiet one")
    parser.add_argument("--quick", action="store_true",
                        help="smoke test of the script: 2 runs of a tiny SAC (_common.QUICK_SAC), one short chunk")
    add_record_flags(parser)
    args = parser.parse_args(argv)
    refuse_quick_record(parser, args)
    args.runs = args.runs or ([2] if args.quick else [1, 2, 4, 16])
    args.updates = args.updates or (8 if args.quick else 800)
    args.chunks = args.chunks or (1 if args.quick else 5)
    from jaxnav.experiment.workers import SINGLE_THREAD_XLA

    if os.environ.get("XLA_FLAGS") != SINGLE_THREAD_XLA:  # the worker layout: one core, one XLA thread
        os.environ["XLA_FLAGS"] = SINGLE_THREAD_XLA
        os.execv(sys.executable, [sys.executable, *sys.argv])
    usable = sorted(os.sched_getaffinity(0))
    if args.core is not None and args.core not in usable:
        parser.error(f"--core {args.core} is not one of the usable cores {usable}")
    core = usable[0] if args.core is None else args.core
    os.sched_setaffinity(0, {core})
    watch = LoadWatch()
    refuse_busy_start(args, watch)
    rows = []
    for runs in args.runs:  # the losses are only checked to be finite: bf16 changes the arithmetic
        steps = max(args.updates // runs, 4 if args.quick else 25)
        m = measure(runs, steps, args.chunks, args.quick)
        ratio, ratio_median = m["bf16"]["best"] / m["f32"]["best"], m["bf16"]["median"] / m["f32"]["median"]
        rows.append((runs, steps, m, ratio, ratio_median))
        print(f"{runs} runs: f32 {m['f32']['best']:.1f} (median {m['f32']['median']:.1f}), "
              f"bf16 {m['bf16']['best']:.1f} "
              f"(median {m['bf16']['median']:.1f}) updates/s: {ratio:.2f}x (median {ratio_median:.2f}x); "
              f"finite {m['f32']['finite'] and m['bf16']['finite']}", flush=True)
    watch.stop()
    sizes = (f"widths {'x'.join(map(str, QUICK_SAC['hidden']))}, batch {QUICK_SAC['batch_size']}" if args.quick else
             "paper widths, batch 256")
    load = os.getloadavg()[0]
    held = all(min(r[3], r[4]) >= TARGET for r in rows)
    lines = [BEGIN, "## A bf16 compute dtype", "",
             f"`{command_line(__file__, argv if argv is not None else sys.argv[1:])}` on {cpu_model()}, pinned to "
             f"core {core} with single-threaded XLA, load {load:.1f} when done, "
             f"jaxnav {git_state(['jaxnav', 'benchmarks'])}. "
             f"The bare SAC update ({sizes}) vmapped over the runs; bf16 matmul inputs with f32 "
             "accumulation, parameters and optimizer (the script's docstring gives the construction); the two "
             "variants' timed chunks alternate in one process.", "",
             "| runs | updates per chunk | f32 updates/s (median) | bf16 updates/s (median) | bf16 / f32 (median) "
             "| losses finite |",
             "|---:|---:|---:|---:|---:|---|"]
    for runs, steps, m, ratio, ratio_median in rows:
        lines.append(f"| {runs} | {runs * steps} | {m['f32']['best']:.1f} ({m['f32']['median']:.1f}) | "
                     f"{m['bf16']['best']:.1f} ({m['bf16']['median']:.1f}) | {ratio:.2f}x ({ratio_median:.2f}x) | "
                     f"{'yes' if m['f32']['finite'] and m['bf16']['finite'] else 'no'} |")
    lines += ["", f"**bf16 >= {TARGET}x the f32 floor at every run count, best and median: "
                  f"{'HELD' if held else 'NOT HELD'}.**", "", f"Load before: `{watch.before}`; after: `{watch.after}`"
              + (f"; other work {watch.others:.2f} cores during the run" if watch.others is not None else ""), "",
              END]
    return report_section(lines, args, watch)


if __name__ == "__main__":
    raise SystemExit(main())
