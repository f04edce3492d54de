"""Training episodes from the paper start and from random starts, told apart by their returns (shaping rewards).

    python experiments/start_split.py runs/remedy-path --window 100

A run with ``random_start_prob`` > 0 starts some training episodes at random poses, and metrics.csv does
not record which. Some rewards are made only of terms that are differences of a potential, plus the
bonus P and the failure penalty F: POTENTIAL, PATH, SHAPED (SPEC section 9). Under those, an episode's
return is fixed by where it started and where it ended:

    R = sum_k w_k (f_k(end) - f_k(start)) + w_P P + w_F F

So an episode counts as from the paper start when its recorded return equals the return this predicts
for the paper start and its recorded final pose, within ``TOLERANCE``. A random start would have to
share the paper start's potential to within that tolerance, which is rare.

For each run and each window of episodes the script prints:
- the episodes of each kind, and how many of them ended on the target;
- for the random starts, the 95 % Wilson interval.

Rewards with any other term (the paper's four) are refused. The input is a run directory or a
published folder: ``config.json`` and ``metrics.csv``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from jaxnav.env import DONE_REASONS  # noqa: E402
from jaxnav.experiment.build import make_env  # noqa: E402
from jaxnav.experiment.metrics import read_metrics_csv  # noqa: E402
from jaxnav.experiment.rundir import METRICS_FILE, RunDirError, read_config  # noqa: E402
from jaxnav.experiment.stats import wilson_interval  # noqa: E402
from jaxnav.experiment.study import named_weights  # noqa: E402
from jaxnav.rewards import REWARD_COMPONENTS, reward_components  # noqa: E402

# The terms that are differences of a potential (rewards.REWARD_TERMS), and the two paid once at the end.
POTENTIAL_TERMS = ("progress", "heading_progress", "approach_heading", "path_progress")
END_TERMS = {"accomplish": "reached", "failure": "failed"}
TOLERANCE = 0.05  # return units: float32 sums of a 300-step episode agree with the prediction to ~1e-3
FAILURES = tuple(r for r in DONE_REASONS if r not in ("running", "reached", "truncated"))  # the failure term's endings


def check_reward(reward: str) -> np.ndarray:
    """The reward's weight vector; ValueError when it weighs a term that is not a potential difference or P/F."""
    weights = named_weights(reward)
    other = [t for t, w in zip(REWARD_COMPONENTS, weights) if w and t not in POTENTIAL_TERMS and t not in END_TERMS]
    if other:
        raise ValueError(f"{reward} weighs {', '.join(other)}, so its return depends on the whole path, not only on "
                         "where the episode started and ended; its starts cannot be told apart this way")
    return weights


def predicted_returns(env, params, weights, start, finals, reached, failed) -> np.ndarray:
    """Per episode ending at ``finals`` (n, 3): the return under ``weights`` had it begun at ``start``."""
    start = jnp.asarray(start, jnp.float32)
    zero = jnp.zeros(())
    returns = []
    for final, p, f in zip(jnp.asarray(finals, jnp.float32), reached, failed):
        # One step from the start straight to the end: each potential difference telescopes to this.
        terms = env.step_terms(start, final, params, before=env.observation_terms(start, start, params),
                               after=env.observation_terms(final, start, params), min_range=zero, v=zero,
                               omega=zero, reached=jnp.asarray(bool(p)), failed=jnp.asarray(bool(f)))
        returns.append(float(np.dot(np.asarray(weights, np.float64), np.asarray(reward_components(terms), np.float64))))
    return np.asarray(returns)


def split(run_dir, window: int = 100) -> list[dict]:
    """Per run and window: episodes from the paper start and from random starts, and how many reached."""
    cfg = read_config(run_dir)
    rows = read_metrics_csv(Path(run_dir) / METRICS_FILE)
    env, params = make_env(cfg)
    out = []
    for reward in cfg.rewards:
        weights = check_reward(reward)
        for seed in cfg.seeds:
            mine = [r for r in rows if r["reward"] == reward and r["seed"] == seed]
            if not mine:
                continue
            finals = np.array([[r["final_x"], r["final_y"], r["final_theta"]] for r in mine])
            reached = np.array([r["ended"] == "reached" for r in mine])
            failed = np.array([r["ended"] in FAILURES for r in mine])
            predicted = predicted_returns(env, params, weights, params.start, finals, reached, failed)
            paper = np.abs(predicted - np.array([r["return"] for r in mine])) < TOLERANCE
            episodes = np.array([r["episode"] for r in mine])
            for lo in range(0, int(episodes.max()), window):
                inside = (episodes > lo) & (episodes <= lo + window)
                row = {"reward": reward, "seed": seed, "episodes": (lo + 1, min(lo + window, int(episodes.max())))}
                for kind, mask in (("paper", inside & paper), ("random", inside & ~paper)):
                    row[kind] = (int(mask.sum()), int((mask & reached).sum()))
                out.append(row)
    return out


def markdown(rows: list[dict]) -> str:
    """The windows as a markdown table."""
    lines = ["| run | episodes | from the paper start: reached / episodes | from random starts: reached / episodes "
             "(95 % Wilson) |", "|---|---|---|---|"]
    for r in rows:
        (pn, pk), (rn, rk) = r["paper"], r["random"]
        lo, hi = wilson_interval(rk, rn)
        interval = f" ({100 * lo:.0f}-{100 * hi:.0f} %)" if rn else ""
        lines.append(f"| {r['reward']}/seed{r['seed']} | {r['episodes'][0]}-{r['episodes'][1]} | {pk}/{pn} "
                     f"| {rk}/{rn}{interval} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Print the table for each run directory or published folder given."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path, help="run directories or published folders "
                                                               "(config.json and metrics.csv)")
    parser.add_argument("--window", type=int, default=100, help="episodes per row (default 100)")
    args = parser.parse_args(argv)
    if args.window < 1:
        parser.error(f"--window must be at least 1, got {args.window}")
    for d in args.run_dirs:
        try:
            rows = split(d, args.window)
        except (RunDirError, ValueError, OSError) as err:
            parser.error(f"{d}: {err}")
        print(f"{d}:\n\n{markdown(rows)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
