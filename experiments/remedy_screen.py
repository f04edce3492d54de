"""Screen the remedy: the SHAPED reward with different random-start probabilities, in one compiled program.

    python experiments/remedy_screen.py --out runs/screen --episodes 300 --rewards SHAPED --probs 0.5,1.0 --seeds 0

Each run is (reward variant, random_start_prob, seed); the probability and the weights are traced
EnvParams fields, so all runs share one program. Writes metrics.csv (one row per run and episode, the
``reward`` column holding ``<variant>-p<prob>``) and checkpoint.npz into --out, resumable with --resume,
and prints per-run success counts over the last 100 training episodes.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.experiment.config import parse_rewards
from jaxnav.experiment.run import write_metrics_csv
from jaxnav.experiment.runs import RunSpec, build_runs, metrics_table
from jaxnav.sac.driver import TrainingInterrupted, fit, load_state
from jaxnav.sac.train import SACConfig, Trainer


def main(argv=None) -> int:
    """Parse, build, train, report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--probs", default="0.5,1.0", help="comma list of random_start_prob values")
    parser.add_argument("--seeds", default="0,1", help="comma list of seeds (0 is seed 0)")
    parser.add_argument("--rewards", default="SHAPED", help="comma list of reward variants")
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    probs = [float(p) for p in args.probs.split(",")]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    try:
        rewards = list(parse_rewards(args.rewards))
    except ValueError as err:
        parser.error(str(err))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=args.resume)

    env, params = jaxnav.make("paper", random_start_prob=1.0)
    labels = [(f"{r}-p{p:g}", s) for r in rewards for p in probs for s in seeds]
    base, keys, _ = build_runs(params, [r for r in rewards for _ in probs], seeds)
    batched = base.replace(random_start_prob=jnp.asarray([p for _ in rewards for p in probs for _ in seeds],
                                                         jnp.float32))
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

    try:
        result = fit(trainer, states, labels=spec.names, checkpoint_path=path, checkpoint_every=25,
                     chunks_done=int(meta.get("chunks", 0)), progress=False, on_chunk=on_chunk,
                     wall_seconds_before=float(meta.get("wall_seconds", 0.0)))
    except TrainingInterrupted as stopped:
        write_metrics_csv(out / "metrics.csv", metrics_table(stopped.states, spec))
        print(f"interrupted after chunk {stopped.chunks}; checkpointed, continue with --resume")
        return 130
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


if __name__ == "__main__":
    raise SystemExit(main())
