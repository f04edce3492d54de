"""Screen the remedy: the SHAPED reward with different random-start probabilities, in one compiled program.

    python experiments/remedy_screen.py --out runs/screen --episodes 300 --rewards SHAPED --probs 0.5,1.0 --seeds 0
    python experiments/remedy_screen.py --out runs/screen6 --episodes 300 --seeds 0 \
        --variants POTENTIAL:0.5:0,TURNING:0.5:-1,TURNING:0.5:0,RFWAC:0:0

Each run is (reward variant, random_start_prob, min_linear_velocity, seed); all three are traced
EnvParams fields, so all runs share one program. Writes metrics.csv (one row per run and episode, the
``reward`` column holding ``<variant>-p<prob>``, then ``-v<min_v>`` for a robot limited to v >= min_v) and
checkpoint.npz into --out, resumable with --resume,
and prints per-run success counts over the last 100 training episodes, then each run's deterministic
episodes (tanh of the mean) from the paper start and from ``--starts`` seeded random collision-free starts
(the generalisation test of docs/SPEC.md section 7). A finished screen with ``--resume`` only reports.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxnav
from jaxnav.env import SCALAR_RANGES
from jaxnav.experiment.config import parse_rewards
from jaxnav.experiment.metrics import write_metrics_csv
from jaxnav.experiment.runs import RunSpec, build_runs, metrics_table
from jaxnav.policy import actor_policy
from jaxnav.rollout import episodes_per_run, sample_start_poses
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
    parser.add_argument("--variants", default="",
                        help="comma list of REWARD:PROB:MIN_V runs (reward variant, random_start_prob, "
                             "min_linear_velocity) instead of the --rewards x --probs grid, e.g. TURNING:0.5:0")
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--starts", type=int, default=50, help="random start poses of the final evaluation (0: none)")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    try:
        variants = parse_variants(args.variants) if args.variants else [
            (r, float(p), -1.0) for r in parse_rewards(args.rewards) for p in args.probs.split(",")]
    except ValueError as err:
        parser.error(str(err))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=args.resume)

    env, params = jaxnav.make("paper", random_start_prob=1.0)
    labels = [(variant_label(*v), s) for v in variants for s in seeds]
    base, keys, _ = build_runs(params, [r for r, _, _ in variants], seeds)
    per_run = [v for v in variants for _ in seeds]
    batched = base.replace(random_start_prob=jnp.asarray([p for _, p, _ in per_run], jnp.float32),
                           min_linear_velocity=jnp.asarray([m for _, _, m in per_run], jnp.float32))
    spec = RunSpec(tuple(labels))
    trainer = Trainer(SACConfig(episodes=args.episodes), env, batched)
    path = out / "checkpoint.npz"
    if args.resume and path.exists():
        states, meta = load_state(trainer, keys, path)
        if meta.get("labels", [list(x) for x in labels]) != [list(x) for x in labels]:
            parser.error(f"{path} was trained with the runs {meta['labels']}, not {[list(x) for x in labels]}; "
                         f"resume with that screen's --rewards/--probs/--variants and --seeds")
    else:
        states, meta = trainer.init(keys), {}

    def on_chunk(s, k):
        if k % 20 == 0:
            write_metrics_csv(out / "metrics.csv", metrics_table(s, spec))

    try:
        result = fit(trainer, states, labels=spec.names, checkpoint_path=path, checkpoint_every=25,
                     chunks_done=int(meta.get("chunks", 0)), progress=False, on_chunk=on_chunk,
                     meta={"labels": [list(x) for x in labels]},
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
    report_deterministic(trainer, result.states, batched, spec, args.starts)
    return 0


def parse_variants(text: str) -> list[tuple[str, float, float]]:
    """``REWARD:PROB:MIN_V,...`` as (reward, random_start_prob, min_linear_velocity) triples, checked."""
    variants = []
    for item in filter(None, (part.strip() for part in text.split(","))):
        fields = item.split(":")
        if len(fields) != 3:
            raise ValueError(f"--variants: {item!r} is not REWARD:PROB:MIN_V")
        (reward,), prob, min_v = parse_rewards(fields[0]), float(fields[1]), float(fields[2])
        (p_low, p_high, _) = SCALAR_RANGES["random_start_prob"]
        (v_low, v_high, _) = SCALAR_RANGES["min_linear_velocity"]
        if not (p_low <= prob <= p_high and v_low <= min_v <= v_high):
            raise ValueError(f"--variants: {item!r} needs PROB in [{p_low:g}, {p_high:g}] and MIN_V in "
                             f"[{v_low:g}, {v_high:g}]")
        variants.append((reward, prob, min_v))
    if not variants:
        raise ValueError("--variants names no run")
    return variants


def variant_label(reward: str, prob: float, min_v: float) -> str:
    """The metrics ``reward`` column of a run: ``<variant>-p<prob>``, with ``-v<min_v>`` unless it is -1."""
    return f"{reward}-p{prob:g}" + ("" if min_v == -1.0 else f"-v{min_v:g}")


def report_deterministic(trainer, states, batched, spec, n_starts: int) -> None:
    """Each run's deterministic episode from the paper start, and its outcomes from seeded random starts."""
    params = jax.tree_util.tree_map(lambda x: x[0], batched)
    starts = np.asarray(params.start, np.float64)[None]
    if n_starts:
        starts = np.concatenate([starts, sample_start_poses(params.map, n_starts, seed=0,
                                                            avoid=np.asarray(params.target)[:2])])
    out = episodes_per_run(trainer.env, actor_policy(trainer.actor), trainer.config.max_episode_steps,
                           jax.device_get(states.learner.actor_params), batched, starts)
    for i, (reward, seed) in enumerate(spec.labels):
        endings = [jaxnav.DONE_REASONS[int(r)] for r in out["done_reason"][i]]
        line = (f"{reward}/seed{seed} deterministic: paper start -> {endings[0]} "
                f"(final pose {np.round(np.asarray(out['final_pose'][i, 0], np.float64), 2).tolist()})")
        if n_starts:
            line += f"; {n_starts} random starts: {dict(collections.Counter(endings[1:]))}"
        print(line)


if __name__ == "__main__":
    raise SystemExit(main())
