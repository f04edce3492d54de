"""Screen the remedy: the SHAPED reward with different random-start probabilities, in one compiled program.

    python experiments/remedy_screen.py --out /work/runs/screen --episodes 300 --probs 0.5,1.0 --seeds 0,1

Each run is (random_start_prob, seed); the probability is a traced EnvParams field, so all runs share one
program. Writes metrics.csv (one row per run and episode, the ``reward`` column holding
``SHAPED-p<prob>``) and checkpoint.npz into --out, resumable with --resume, and prints per-run success
counts over the last 100 training episodes.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.experiment.run import write_metrics_csv
from jaxnav.sac import checkpoint
from jaxnav.experiment.runs import RunSpec, build_runs, metrics_table
from jaxnav.sac.driver import fit, load_state
from jaxnav.sac.train import SACConfig, Trainer


def main(argv=None) -> int:
    """Parse, build, train, report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--probs", default="0.5,1.0", help="comma list of random_start_prob values")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--reward", default="SHAPED")
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    probs = [float(p) for p in args.probs.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=args.resume)

    env, params = jaxnav.make("paper", reward=args.reward, random_start_prob=1.0)
    batched, keys, _ = build_runs(params, [args.reward] * 1, seeds)
    labels = [(f"{args.reward}-p{p:g}", s) for p in probs for s in seeds]
    n = len(labels)
    batched = build_runs(params, [args.reward], seeds)[0]
    batched = jax_tree_repeat(batched, len(probs))
    batched = batched.replace(random_start_prob=jnp.repeat(jnp.asarray(probs, jnp.float32), len(seeds)))
    keys = jnp.concatenate([keys] * len(probs))
    spec = RunSpec(tuple(labels))
    trainer = Trainer(SACConfig(episodes=args.episodes), env, batched)
    path = out / "checkpoint.npz"
    if args.resume and path.exists():
        states, meta = load_state(trainer, keys, path)
    else:
        states, meta = trainer.init(keys), {}

    def on_chunk(s, k):
        if k % 20 == 0:
            write_metrics_csv(out / "metrics.csv", metrics_table(s, spec))

    result = fit(trainer, states, labels=spec.names, checkpoint_path=path, checkpoint_every=25,
                 chunks_done=int(meta.get("chunks", 0)), progress=False, on_chunk=on_chunk,
                 wall_seconds_before=float(meta.get("wall_seconds", 0.0)))
    table = metrics_table(result.states, spec)
    write_metrics_csv(out / "metrics.csv", table)
    for reward, seed in spec.labels:
        mask = (table["reward"] == reward) & (table["seed"] == seed)
        ended = table["done_reason"][mask][-100:]
        counts = collections.Counter(jaxnav.DONE_REASONS[int(r)] for r in ended)
        first = np.flatnonzero(table["done_reason"][mask] == 1)
        print(f"{reward}/seed{seed}: last 100 {dict(counts)}; first target episode "
              f"{int(first[0]) + 1 if len(first) else '-'}")
    print(f"{result.env_steps:,} env steps in {result.wall_seconds:,.0f} s")
    return 0


def jax_tree_repeat(tree, times: int):
    """Tile every leaf's leading (runs) axis ``times`` times."""
    import jax

    return jax.tree_util.tree_map(lambda x: jnp.concatenate([x] * times), tree)


if __name__ == "__main__":
    raise SystemExit(main())
