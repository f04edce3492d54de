"""Deterministic evaluation of trained runs (paper section 4.2, SPEC section 7) and the ``eval.py`` pipeline.

Each run's policy drives one episode from the start pose with the deterministic action tanh(mean); the
episode is one jit-compiled ``lax.scan`` of ``max_steps`` steps with a done mask (the pose is held once
the episode ends), vmapped over the runs axis (reward variants x seeds). The trajectory of poses, lidar
scans, actions and rewards is recorded. Optionally each policy also drives episodes from random
collision-free start poses, to show whether it generalises or memorised one route.

``evaluate_run_dir`` validates the run directory completely before anything is computed, builds every
output in a temporary folder and only then moves the files into place, so a refused run directory
leaves no file behind.
"""

from __future__ import annotations

import collections
import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import maps
from jaxnav.controller import GoToPose
from jaxnav.env import DONE_REASONS, REACHED
from jaxnav.experiment import table8
from jaxnav.experiment.run import METRICS_FILE, Experiment, RunDirError, load_trained, training_elsewhere
from jaxnav.sac.networks import deterministic_action

# Output files written by ``evaluate_run_dir`` (the starts figure only with ``starts > 0``).
TABLE_FILE = "table8.md"
RESULTS_FILE = "results.json"
TRAJECTORIES_FILE = "trajectories.npz"
FIGURE_FILES = {
    "fig9": "fig9_average_reward.png",
    "fig10": "fig10_average_steps.png",
    "fig11": "fig11_xy_over_time.png",
    "fig12": "fig12_theta_over_time.png",
    "fig13": "fig13_paths.png",
    "success": "training_success.png",  # not the paper's: target endings per seed over training
}
GIF_FILE = "evaluation.gif"
STARTS_FIGURE_FILE = "starts_paths.png"

# The classical floor evaluated beside the learned policies (jaxnav.controller.GoToPose).
BASELINE_NAME = "go-to-pose"


@dataclass
class Rollouts:
    """Recorded deterministic episodes, one per run (leading axis), time axis of ``max_steps + 1`` poses."""

    labels: tuple[tuple[str, int], ...]
    poses: np.ndarray  # (R, T + 1, 3): the start pose, then the pose after each step (held after the end)
    ranges: np.ndarray  # (R, T + 1, B) lidar scan at each pose
    actions: np.ndarray  # (R, T, 2) applied (v, omega); zero after the end
    rewards: np.ndarray  # (R, T); zero after the end
    steps: np.ndarray  # (R,) steps taken until the episode ended
    done_reason: np.ndarray  # (R,) index into DONE_REASONS
    dt: float

    @property
    def final_pose(self) -> np.ndarray:
        """(R, 3) pose at the end of each episode."""
        return self.poses[np.arange(len(self.steps)), self.steps]

    @property
    def episode_return(self) -> np.ndarray:
        """(R,) undiscounted return of each episode."""
        return self.rewards.sum(axis=-1)

    def trajectory(self, i: int) -> np.ndarray:
        """(steps + 1, 3) poses of run ``i`` up to the end of its episode."""
        return self.poses[i, : int(self.steps[i]) + 1]


def make_episode(env, act, max_steps: int, record: bool = True, record_ranges: bool = True):
    """A pure function ``(policy_params, env_params, start_pose) -> dict`` running one deterministic episode.

    ``act(policy_params, obs) -> action`` is the policy (a learned actor's tanh(mean), or a controller
    that ignores its params). The episode is a ``lax.scan`` of ``max_steps`` steps; once it has ended
    (terminated or truncated) the state is frozen and rewards are masked, so every episode has the same
    static length. The episode begins at ``start_pose``, from which D_ti (Eq. 6) is measured. With
    ``record=False`` only the outcome (final pose, steps, how it ended) is returned; with
    ``record_ranges=False`` the trajectory is kept without its lidar scans.
    """
    key = jax.random.PRNGKey(0)  # step_env is deterministic; the key is unused

    def episode(policy_params, params, start_pose):
        """One deterministic episode of one policy from ``start_pose``."""
        params = params.replace(start=jnp.asarray(start_pose, jnp.float32))
        obs, state = env.reset_to(params.start, params)

        def body(carry, _):
            """One masked step: after the episode has ended the state is held and nothing accumulates."""
            obs, state, done, reason, steps = carry
            obs_n, state_n, reward, terminated, truncated, info = env.step_env(
                key, state, act(policy_params, obs), params)
            alive = ~done
            obs = jnp.where(alive, obs_n, obs)
            state = jax.tree_util.tree_map(lambda n, o: jnp.where(alive, n, o), state_n, state)
            ended = alive & (terminated | truncated)
            reason = jnp.where(ended, info["done_reason"], reason)
            steps = steps + alive.astype(jnp.int32)
            done = done | terminated | truncated
            out = (state.pose, state.ranges if record_ranges else None,
                   jnp.where(alive, info["applied_action"], 0.0), jnp.where(alive, reward, 0.0)) if record else None
            return (obs, state, done, reason, steps), out

        init = (obs, state, jnp.zeros((), bool), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
        (_, last, _, reason, steps), out = jax.lax.scan(body, init, None, length=max_steps)
        result = {"final_pose": last.pose, "steps": steps, "done_reason": reason}
        if record:
            poses, ranges, actions, rewards = out
            result.update(poses=jnp.concatenate([params.start[None], poses]), actions=actions, rewards=rewards)
            if record_ranges:
                result["ranges"] = jnp.concatenate([env.scan(params.start, params)[None], ranges])
        return result

    return episode


def episodes_from(env, act, policy_params, params, starts, record: bool = False) -> dict:
    """Deterministic episodes of ``act`` from each start pose of ``starts`` (n, 3), vmapped and compiled once,
    as numpy: ``final_pose``, ``steps``, ``ended`` (names from ``DONE_REASONS``) and, with ``record``, the
    trajectories without their lidar scans (``poses``, ``actions``, ``rewards``)."""
    episode = make_episode(env, act, int(params.max_steps), record=record, record_ranges=False)
    out = jax.device_get(jax.jit(jax.vmap(episode, in_axes=(None, None, 0)))(
        policy_params, params, jnp.asarray(starts, jnp.float32)))
    result = {name: np.asarray(value) for name, value in out.items()}
    result["ended"] = [DONE_REASONS[int(r)] for r in result.pop("done_reason")]
    return result


def actor_policy(actor):
    """``act(actor_params, obs)``: the deterministic action tanh(mean) of a trained actor (SPEC 6)."""
    def act(actor_params, obs):
        """tanh of the actor's mean."""
        mean, _ = actor.apply(actor_params, obs)
        return deterministic_action(mean)

    return act


def controller_policy(controller):
    """``act(_, obs)`` for a controller with ``act(obs)``, such as ``jaxnav.controller.GoToPose``."""
    def act(_params, obs):
        """The controller's action; it has no parameters."""
        return controller.act(obs)

    return act


def batched_env_params(exp: Experiment):
    """The per-run environment parameters the runs trained with (reward weights differ along axis 0)."""
    return jax.device_get(exp.trainer.inputs.env_params)


def rollouts_from(out: dict, labels, dt: float) -> Rollouts:
    """Rollouts from a vmapped ``make_episode(record=True)`` output."""
    out = jax.device_get(out)
    return Rollouts(labels=tuple(labels), poses=np.asarray(out["poses"], np.float64),
                    ranges=np.asarray(out["ranges"], np.float64), actions=np.asarray(out["actions"], np.float64),
                    rewards=np.asarray(out["rewards"], np.float64), steps=np.asarray(out["steps"], np.int64),
                    done_reason=np.asarray(out["done_reason"], np.int64), dt=float(dt))


def evaluate(exp: Experiment, states) -> Rollouts:
    """One deterministic episode per run from the configured start pose, vmapped over runs (SPEC 7)."""
    params = batched_env_params(exp)
    actor_params = jax.device_get(states.learner.actor_params)
    episode = make_episode(exp.env, actor_policy(exp.trainer.actor), exp.config.max_steps, record=True)
    out = jax.jit(jax.vmap(episode))(actor_params, params, params.start)
    return rollouts_from(out, exp.spec.labels, exp.config.dt)


def baseline_controller(exp: Experiment) -> GoToPose:
    """The go-to-pose controller for the robot and observation the runs trained (it commands a forward-only
    robot too)."""
    return GoToPose.for_env(exp.env, exp.params)


def evaluate_controller(exp: Experiment, controller, start_poses: np.ndarray | None = None):
    """The controller's episode from the configured start under the first run's reward (a Rollouts of one),
    and its outcomes from ``start_poses`` in ``evaluate_starts``' layout (None when there are none)."""
    params = jax.tree_util.tree_map(lambda x: x[0], batched_env_params(exp))
    act = controller_policy(controller)
    episode = make_episode(exp.env, act, exp.config.max_steps, record=True)
    out = jax.jit(jax.vmap(episode, in_axes=(None, None, 0)))(None, params, params.start[None])
    rollout = rollouts_from(out, [(BASELINE_NAME, 0)], exp.config.dt)
    if start_poses is None or len(start_poses) == 0:
        return rollout, None
    one_run = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], params)
    return rollout, episodes_per_run(exp.env, act, exp.config.max_steps, None, one_run, start_poses, policy_axis=None)


def sample_start_poses(occupancy_map, n: int, seed: int = 0, clearance: float = 0.5, margin: float = 0.25,
                       avoid=None, avoid_radius: float = 1.0, max_tries: int = 1000) -> np.ndarray:
    """``n`` random start poses (x, y, theta), uniform over the map with theta uniform in [-pi, pi).

    A pose is rejected when it is within ``clearance + margin`` of an occupied cell, within ``margin`` of
    the map's edge (leaving the map ends an episode), or within ``avoid_radius`` of the ``avoid`` point
    (the target, which would make the episode trivial). The generator is seeded, so the poses are fixed.
    """
    if n < 0:
        raise ValueError(f"the number of start poses must be >= 0, got {n}")
    rng = np.random.default_rng(seed)
    origin = np.asarray(occupancy_map.origin, float)
    extent = np.asarray(occupancy_map.extent, float)
    low, high = origin + margin, origin + extent - margin
    poses = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > max_tries * max(n, 1):
            raise ValueError(f"found only {len(poses)} of {n} collision-free start poses on this map")
        xy = rng.uniform(low, high)
        theta = rng.uniform(-math.pi, math.pi)
        if maps.clearance(occupancy_map, xy) <= clearance + margin:
            continue
        if avoid is not None and math.hypot(xy[0] - avoid[0], xy[1] - avoid[1]) < avoid_radius:
            continue
        poses.append([xy[0], xy[1], theta])
    return np.asarray(poses, np.float64).reshape(n, 3)


def random_starts_for(params, n: int, seed: int = 0, margin: float = 0.25) -> np.ndarray:
    """eval.py's ``n`` random start poses for a task (its ``--starts``, ``--seed`` and ``--margin``):
    ``sample_start_poses`` on its map, clear of obstacles by its collision distance plus ``margin``, away
    from its target."""
    return sample_start_poses(params.map, n, seed=seed, clearance=float(params.collision_distance), margin=margin,
                              avoid=np.asarray(params.target, float)[:2])


def evaluate_starts(exp: Experiment, states, start_poses: np.ndarray) -> dict:
    """Deterministic episodes of every run from every pose in ``start_poses`` (vmapped over runs x starts)."""
    return episodes_per_run(exp.env, actor_policy(exp.trainer.actor), exp.config.max_steps,
                            jax.device_get(states.learner.actor_params), batched_env_params(exp), start_poses)


def episodes_per_run(env, act, max_steps: int, policy_params, params, start_poses, policy_axis=0) -> dict:
    """Outcomes of ``act`` from every start pose for every run of ``params`` (leading runs axis): paths
    (x, y), final poses, steps, endings and the closest approach to the target (m), each (runs, starts,
    ...), as numpy. ``policy_axis`` is 0 for per-run parameters, None for one set shared by all runs (a
    controller's)."""
    episode = make_episode(env, act, max_steps, record=True, record_ranges=False)

    def per_run(policy_p, run_params, poses):
        """Every start pose for one run (inner vmap); paths keep x, y only."""
        out = jax.vmap(episode, in_axes=(None, None, 0))(policy_p, run_params, poses)
        paths = out["poses"][..., :2]
        closest = jnp.linalg.norm(paths - run_params.target[:2], axis=-1).min(axis=-1)
        return {"paths": paths, "final_pose": out["final_pose"], "steps": out["steps"],
                "done_reason": out["done_reason"], "closest": closest}

    run_all = jax.jit(jax.vmap(per_run, in_axes=(policy_axis, 0, None)))
    out = jax.device_get(run_all(policy_params, params, jnp.asarray(start_poses, jnp.float32)))
    return {k: np.asarray(v) for k, v in out.items()}


# ----------------------------------------------------------------------------------------------
# Validation and the whole pipeline
# ----------------------------------------------------------------------------------------------


def load_run_dir(run_dir, attempts: int = 3) -> tuple[Experiment, object, list[dict]]:
    """Load and validate everything eval needs (config, checkpoints, metrics); RunDirError with one line otherwise.

    The metrics rows of each run come from the metrics file written with the checkpoint its state came
    from (``metrics.csv``, or a worker's ``metrics-w<k>of<n>.csv``), and must cover every episode that
    checkpoint holds (later rows, which a run still training may have appended, are left out).
    """
    run_dir = Path(run_dir)
    for attempt in range(attempts):
        try:
            return _load_run_dir_once(run_dir)
        except RunDirError:
            # A live run writes its checkpoint, then its metrics: read in between, they disagree for a moment.
            if attempt == attempts - 1 or not training_elsewhere(run_dir):
                raise
            time.sleep(2.0)


def _load_run_dir_once(run_dir: Path) -> tuple[Experiment, object, list[dict]]:
    try:
        exp, states, rows = load_trained(run_dir, with_rows=True)
    except RunDirError as err:
        raise RunDirError(_one_line(err)) from None
    except (ValueError, TypeError, KeyError) as err:  # a config.json or metrics file whose values cannot be read
        raise RunDirError(f"{run_dir}: cannot rebuild the run ({_one_line(err)})") from None
    done = np.minimum(np.asarray(states.episode), exp.config.episodes)
    # A run that is still training may write its next checkpoint and metrics after this process read the
    # checkpoint: the metrics are then ahead of it. Rows are only ever appended, so the checkpoint's
    # episodes are the first rows of each run.
    held = {label: int(n) for label, n in zip(exp.spec.labels, done)}
    rows = [r for r in rows if r["episode"] <= held.get((r["reward"], r["seed"]), 0)]
    counts = collections.Counter((r["reward"], r["seed"]) for r in rows)
    short = [f"{r}/seed{s} {counts[(r, s)]} of {int(n)}" for (r, s), n in zip(exp.spec.labels, done)
             if counts[(r, s)] != int(n)]
    if short:
        raise RunDirError(f"{run_dir}: its metrics do not match its checkpoints (episodes in {METRICS_FILE} of those "
                          f"in the checkpoint: {', '.join(short)}); the file was cut, emptied or is stale. "
                          f"`jaxnav-train --out {run_dir} --resume` rewrites it from the checkpoint")
    return exp, states, rows


def _one_line(err) -> str:
    """An exception's message on one line."""
    return " ".join(str(err).split())


def run_record(exp: Experiment, rollouts: Rollouts, i: int, episodes_done: int, failed: bool) -> dict:
    """Results of run ``i``: Table 8 measures, how the episode ended, and whether the target was reached."""
    reward, seed = rollouts.labels[i]
    target = np.asarray(exp.params.target, float)
    final = rollouts.final_pose[i]
    row = table8.table8_row(target, final)
    reason = int(rollouts.done_reason[i])
    row.update(reward=reward, seed=int(seed), ended=DONE_REASONS[reason], steps=int(rollouts.steps[i]),
               time_s=float(rollouts.steps[i] * rollouts.dt), **{"return": float(rollouts.episode_return[i])},
               reached=reason == REACHED,
               final_within_tolerance=table8.within_tolerance(
                   target, final, float(exp.params.goal_tolerance_xy), float(exp.params.goal_tolerance_theta)),
               episodes_trained=int(episodes_done), training_diverged=bool(failed))
    return row


def starts_runs(labels, out: dict) -> list[dict]:
    """Per-run outcomes from random start poses (``out`` in ``evaluate_starts``' layout, runs first)."""
    runs = []
    for i, (reward, s) in enumerate(labels):
        reasons = out["done_reason"][i]
        reached = reasons == REACHED
        counts = collections.Counter(DONE_REASONS[int(r)] for r in reasons)
        runs.append({"reward": reward, "seed": int(s), "n": int(len(reasons)), "reached": int(reached.sum()),
                     "success_rate": float(reached.mean()) if len(reasons) else float("nan"),
                     "success_interval": table8.wilson_interval(int(reached.sum()), int(len(reasons))),
                     "endings": dict(counts), "most_common_ending": counts.most_common(1)[0][0] if counts else "–",
                     "reached_per_start": reached.tolist(),
                     "ended_per_start": [DONE_REASONS[int(r)] for r in reasons],
                     "steps_per_start": out["steps"][i].tolist(),
                     "final_per_start": np.round(out["final_pose"][i].astype(float), 6).tolist(),
                     "closest_per_start": np.round(out["closest"][i].astype(float), 4).tolist()})
    return runs


def starts_summary(exp: Experiment, poses: np.ndarray, out: dict, seed: int, margin: float) -> dict:
    """Success rate from random start poses per run and per variant (mean and spread over seeds, and the
    pooled rate over seeds x starts with its 95 % Wilson interval)."""
    runs = starts_runs(exp.spec.labels, out)
    return {"n": int(len(poses)), "seed": int(seed), "margin": float(margin),
            "poses": poses.tolist(), "runs": runs, "variants": starts_variants(runs, exp.spec.rewards)}


def starts_variants(runs: list[dict], rewards) -> dict:
    """Per variant, from per-run random-start records: the success rate's spread over seeds, and the pooled
    rate over seeds x starts with its 95 % Wilson interval."""
    variants = {}
    for variant in rewards:
        mine = [r for r in runs if r["reward"] == variant]
        k, n = sum(r["reached"] for r in mine), sum(r["n"] for r in mine)
        variants[variant] = {"success_rate": table8.spread([r["success_rate"] for r in mine]),
                             "pooled": {"reached": k, "n": n, "interval": table8.wilson_interval(k, n)}}
    return variants


def baseline_record(exp: Experiment, rollout: Rollouts, start_out: dict | None) -> dict:
    """The classical controller's results: its episode from the start pose, and from the random starts."""
    record = run_record(exp, rollout, 0, 0, False)
    record.pop("episodes_trained")
    record.pop("training_diverged")
    record.update(reward=BASELINE_NAME, controller=repr(baseline_controller(exp)))
    if start_out is not None:
        record["starts"] = starts_runs([(BASELINE_NAME, 0)], start_out)[0]
    return record


def evaluate_run_dir(run_dir, out=None, starts: int = 0, seed: int = 0, margin: float = 0.25,
                     export_policies=None, export_runs=None, derive=(), supplies=(), export_name=None) -> dict:
    """The whole of ``eval.py``: validate, evaluate, write Table 8, results.json, Figures 9-13 and the GIF.

    Everything is validated and built before the first file is written; the outputs are produced in a
    temporary folder and moved into ``out`` (default: ``run_dir``) at the end. Returns the results dict.
    """
    from jaxnav.experiment import figures  # matplotlib only once the inputs are known to be good

    run_dir = Path(run_dir)
    out = run_dir if out is None else Path(out)
    if starts < 0:
        raise ValueError(f"--starts must be >= 0, got {starts}")
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: --out exists and is not a directory")
    exp, states, rows = load_run_dir(run_dir)
    from jaxnav.experiment.derive import derive_runs

    others = [load_run_dir(d) for d in supplies]
    exp, states, rows, derived = derive_runs(exp, states, rows, derive, others)

    if export_policies is not None:
        from jaxnav.experiment.policy import read_policy_records

        read_policy_records(export_policies)  # a bad records file is refused before anything is written
    if export_runs is not None:
        unknown = [f"{r}/seed{k}" for r, k in export_runs if (r, k) not in exp.spec.labels]
        if unknown:
            raise ValueError(f"--export-runs: {', '.join(unknown)} not in {run_dir} (its runs: "
                             f"{', '.join(f'{r}/seed{k}' for r, k in exp.spec.labels)})")
    rollouts = evaluate(exp, states)
    first_target = table8.first_target_episodes(rows)
    episodes_done = np.asarray(states.episode)
    failed = np.asarray(states.failed)
    runs = [run_record(exp, rollouts, i, episodes_done[i], failed[i]) for i in range(len(exp.spec))]
    for r in runs:
        r["first_target_episode"] = first_target.get((r["reward"], r["seed"]))
        r["derived_from"] = derived.get((r["reward"], r["seed"]))
    per_variant = {v: table8.variant_statistics([r for r in runs if r["reward"] == v]) for v in exp.spec.rewards}
    cfg = exp.config
    results = {
        "run_dir": str(run_dir),
        "config": {"preset": cfg.preset, "episodes": cfg.episodes, "rewards": exp.spec.rewards,
                   "seeds": list(exp.spec.seeds), "map": cfg.map, "max_steps": cfg.max_steps, "dt": cfg.dt},
        "start": np.asarray(exp.params.start, float).tolist(),
        "target": np.asarray(exp.params.target, float).tolist(),
        "tolerance": {"xy_m": float(exp.params.goal_tolerance_xy), "theta_rad": float(exp.params.goal_tolerance_theta)},
        "equations": {"error_percent": "Eq. 17: |tv - av| / |tv| x 100", "average_error_percent":
                      "Eq. 18: (Ex% + Ey% + Etheta%) / 3"},
        "runs": runs,
        "variants": per_variant,
        "paper_table8": table8.PAPER_TABLE8,
        "training": table8.training_outcomes(rows, exp.params.target, float(exp.params.goal_tolerance_xy),
                                             float(exp.params.goal_tolerance_theta)),
    }
    start_poses = start_out = None
    if starts > 0:
        start_poses = random_starts_for(exp.params, starts, seed=seed, margin=margin)
        start_out = evaluate_starts(exp, states, start_poses)
        results["starts"] = starts_summary(exp, start_poses, start_out, seed, margin)
    baseline_rollout, baseline_starts = evaluate_controller(exp, baseline_controller(exp), start_poses)
    results["baseline"] = baseline_record(exp, baseline_rollout, baseline_starts)

    tmp = Path(tempfile.mkdtemp(prefix="jaxnav-eval-"))
    try:
        (tmp / RESULTS_FILE).write_text(json.dumps(_jsonable(results), indent=2, allow_nan=True))
        (tmp / TABLE_FILE).write_text(markdown_report(results, rollouts.dt))
        np.savez_compressed(tmp / TRAJECTORIES_FILE, poses=rollouts.poses, ranges=rollouts.ranges,
                            actions=rollouts.actions, rewards=rollouts.rewards, steps=rollouts.steps,
                            done_reason=rollouts.done_reason,
                            labels=np.asarray([f"{r}/seed{s}" for r, s in rollouts.labels]))
        figures.fig9_average_reward(rows, exp.spec, tmp / FIGURE_FILES["fig9"])
        figures.fig10_average_steps(rows, exp.spec, tmp / FIGURE_FILES["fig10"], max_steps=cfg.max_steps)
        figures.fig11_xy_over_time(rollouts, exp.params.target, tmp / FIGURE_FILES["fig11"])
        figures.fig12_theta_over_time(rollouts, exp.params, tmp / FIGURE_FILES["fig12"])
        figures.fig13_paths(rollouts, exp.params, tmp / FIGURE_FILES["fig13"])
        figures.training_success(rows, exp.spec, tmp / FIGURE_FILES["success"])
        figures.evaluation_gif(rollouts, exp.params, tmp / GIF_FILE)
        if start_out is not None:
            figures.starts_paths(exp.spec, start_poses, start_out, exp.params, tmp / STARTS_FIGURE_FILE)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for path in sorted(tmp.iterdir()):
            shutil.move(str(path), str(out / path.name))
            written.append(str(out / path.name))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if export_policies is not None:
        written += export_with_card(exp, states, results, export_policies, export_runs, export_name)
    results["out"] = str(out)
    results["written"] = written
    return results


def export_with_card(exp, states, results: dict, out_dir, labels=None, name=None) -> list[str]:
    """Write the policy files of ``labels`` (default: every run; files named after ``name``, default the
    preset) and their rows in ``DIR/README.md``."""
    from jaxnav.experiment.policy import export_run_policies, write_policy_card

    command = training_command(exp.config)
    files = export_run_policies(exp, states, out_dir, labels, name=name, meta={
        "source_run": results["run_dir"], "training_command": command, "trained_with": "jaxnav " + str(exp.config.preset)})
    by_run = {(r["reward"], r["seed"]): r for r in results["runs"]}
    starts = {(r["reward"], r["seed"]): r for r in results.get("starts", {}).get("runs", [])}
    controller = results["baseline"].get("starts")
    entries = []
    chosen = [(r, int(k)) for r, k in exp.spec.labels if labels is None or (r, k) in labels]
    for path, label in zip(files, chosen):  # export_run_policies keeps the runs' order
        run = by_run[label]
        entry = {"file": path.name, "reward": run["reward"], "seed": run["seed"],
                 "episodes_trained": run["episodes_trained"], "training_command": command,
                 "source_run": results["run_dir"],
                 "paper_start": {"reached": bool(run["reached"]), "ended": run["ended"], "steps": run["steps"]}}
        s = starts.get((run["reward"], run["seed"]))
        if s is not None:
            entry["starts"] = {"reached": s["reached"], "n": s["n"], "interval": list(s["success_interval"]),
                               "seed": results["starts"]["seed"], "margin": results["starts"]["margin"]}
            entry["controller_starts"] = {"reached": controller["reached"], "n": controller["n"],
                                          "interval": list(controller["success_interval"])}
        entries.append(entry)
    return [str(p) for p in files] + [str(p) for p in write_policy_card(out_dir, entries)]


def derived_note(runs) -> str:
    """The sentence naming the rows derived rather than trained (empty when there are none)."""
    derived = sorted({(r["reward"], r["derived_from"]) for r in runs if r.get("derived_from")})
    if not derived:
        return ""
    pairs = ", ".join(f"{v} from {twin}" for v, twin in derived)
    return (f" Rows marked (derived) were not trained: {pairs}, seed by seed; the two differ only in the "
            "accomplishment weight and the trained run's bonus never fired, so the runs are bit-identical "
            "(jaxnav.experiment.derive).")


def training_command(cfg) -> str:
    """The train.py command line that reproduces a run's configuration (non-default fields only)."""
    from dataclasses import fields

    from jaxnav.experiment.config import PRESETS, ExperimentConfig, command_flag

    base = ExperimentConfig(**PRESETS.get(cfg.preset, {}))
    # An extended run (train.py --extend) holds the bits of a straight run with its config, so its command
    # is that run's, not the path of the run it continued.
    skip = {"preset", "out", "resume", "progress", "extend"}
    flags = [f"--preset {cfg.preset}"] if cfg.preset != "paper" else []
    for f in fields(ExperimentConfig):
        value = getattr(cfg, f.name)
        if f.name not in skip and value != getattr(base, f.name):
            flags.append(command_flag(f.name, value))
    return " ".join(["python train.py", *flags])


def _jsonable(tree):
    """Tuples to lists and NaN kept as JSON NaN; numpy scalars to Python."""
    if isinstance(tree, dict):
        return {str(k): _jsonable(v) for k, v in tree.items()}
    if isinstance(tree, (list, tuple)):
        return [_jsonable(v) for v in tree]
    if isinstance(tree, np.generic):
        return tree.item()
    return tree


def markdown_report(results: dict, dt: float) -> str:
    """The ``table8.md`` report: Table 8 beside the paper's, outcomes, success rates and random starts."""
    cfg = results["config"]
    seeds = cfg["seeds"]
    target = results["target"]
    tol = results["tolerance"]
    lines = [
        "# Table 8: result of the simulation (deterministic evaluation)",
        "",
        f"Run directory `{results['run_dir']}`: preset `{cfg['preset']}`, {cfg['episodes']} training episodes, "
        f"map `{cfg['map']}`, seed(s) {', '.join(map(str, seeds))}. One deterministic episode (action tanh(mean)) "
        f"per run from the start pose ({', '.join(f'{v:.2f}' for v in results['start'])}) to the target "
        f"({', '.join(f'{v:.2f}' for v in target)}), at most {cfg['max_steps']} steps of {dt:g} s.",
        "",
        "Distance error = |tv - av| per axis; error % = |tv - av| / |tv| x 100 (Eq. 17); "
        "AE % = (Ex % + Ey % + Eθ %) / 3 (Eq. 18). The paper's values are its Table 8 (one run per variant).",
    ]
    if len(seeds) > 1:
        lines += ["", f"With {len(seeds)} seeds each cell reads mean ± std [min, max] over seeds."]
    lines += ["", table8.markdown_table8(results["variants"]), "",
              "## Each run: Table 8 per seed, and how its evaluation episode ended", "",
              table8.markdown_outcomes(results["runs"], dt, results.get("baseline")), "",
              f"Target reached = the episode ended on the target-pose condition of Table 4 "
              f"(|dx| < {tol['xy_m']} m, |dy| < {tol['xy_m']} m, |dθ| < {tol['theta_rad']} rad)."
              + derived_note(results["runs"]), "",
              "## Success rate per reward variant", "",
              table8.markdown_success(results["variants"])]
    undertrained = [r for r in results["runs"] if r["episodes_trained"] < cfg["episodes"] or r["training_diverged"]]
    if undertrained:
        lines += ["", "Note: " + "; ".join(
            f"{r['reward']}/seed{r['seed']} trained {r['episodes_trained']} of {cfg['episodes']} episodes"
            + (" (training diverged)" if r["training_diverged"] else "") for r in undertrained) + "."]
    if results.get("training"):
        last = next(iter(results["training"].values()))["last"]
        lines += ["", "## Training episodes: where they ended", "",
                  f"The last {last} training episodes of each run (metrics.csv), with the two halves of the Table 4 "
                  "target condition counted separately: a policy that parks on the target position but never "
                  "turns to the target heading is in the box and not within the heading.", "",
                  table8.markdown_training(results["training"], tol["xy_m"], tol["theta_rad"])]
    if "starts" in results:
        s = results["starts"]
        lines += ["", "## Generalisation: random start poses", "",
                  f"{s['n']} start poses drawn uniformly on the map (seed {s['seed']}), theta uniform in [-π, π), "
                  f"rejecting poses within the collision distance + {s['margin']} m of an obstacle, within "
                  f"{s['margin']} m of the map edge, or within 1 m of the target; same target as above.", "",
                  table8.markdown_starts(s, results.get("baseline"))]
    return "\n".join(lines) + "\n"


__all__ = ["Rollouts", "make_episode", "episodes_from", "actor_policy", "controller_policy", "random_starts_for", "evaluate", "sample_start_poses", "evaluate_starts", "starts_variants", "load_run_dir",
           "evaluate_run_dir", "export_with_card", "markdown_report", "FIGURE_FILES", "GIF_FILE", "TABLE_FILE", "RESULTS_FILE",
           "TRAJECTORIES_FILE", "STARTS_FIGURE_FILE"]
