"""The experiment pipeline end to end: train.py --preset smoke, then eval.py (Table 8, Eq. 17/18, Figures 9-13).

One smoke training run (module fixture: train.py in a subprocess, as a user starts it) is shared by every
test; eval.py's entry point runs once on it in this process. Refusals of missing/partial/corrupt run
directories are checked for exit code 2, a one-line message and no file written; train.py's refusal to
overwrite and --resume are checked too. The other commands run in this process (``run_main``), so what one
has traced the next reuses; a subprocess only where the test is of the process (a signal, the shell's exit
status).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from jaxnav import rollout
from jaxnav.env import DONE_REASONS
from jaxnav.experiment import cli, evaluation, figures, pipeline, restore, table8
from jaxnav.experiment.export import policy_file_name
from jaxnav.experiment.restore import load_trained
from jaxnav.experiment.rundir import (CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE, RunDirError, read_config,
                                      stored_fingerprint)
from jaxnav.experiment.build import build
from jaxnav.sac import checkpoint
from jaxnav.sac.driver import fit
from jaxnav.sac.networks import deterministic_action
from tests.shared_files import load_experiment, run_main

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
import eval as eval_cli  # noqa: E402  (the eval.py script, for in-process refusal checks)

VARIANTS = ("RFAC", "RFWAC", "RFWSR", "RFWSRAC")
STARTS = 3
EVAL_FILES = [pipeline.TABLE_FILE, pipeline.RESULTS_FILE, pipeline.TRAJECTORIES_FILE, pipeline.GIF_FILE,
              pipeline.STARTS_FIGURE_FILE, *pipeline.FIGURE_FILES.values()]


# The subprocesses use the test session's persistent compilation cache (tests/conftest.py), the one this
# process's own evaluations use, so a program is compiled once, by a subprocess or here, and the rest load it.
_CACHE_ENV: dict[str, str] = {}
# Episodes of the extended run and of the run stopped by SIGINT: both train the smoke preset's four runs, so
# one compiled chunk serves the two.
LONGER = 8


def run_script(script: str, *args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run one of the repository's scripts (or ``-c CODE``) with this interpreter and the shared cache."""
    command = [sys.executable, *([script] if script == "-c" else [str(REPO / script)]), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                          env=dict(os.environ, **_CACHE_ENV))


def listing(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` with its bytes (to prove nothing was written or changed)."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def trained(tmp_path_factory, jax_cache_env) -> Path:
    """One smoke training run (4 reward variants x 1 seed), shared by the module."""
    _CACHE_ENV.update(jax_cache_env)
    run_dir = tmp_path_factory.mktemp("train") / "smoke"
    proc = run_script("train.py", "--preset", "smoke", "--out", str(run_dir), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    return run_dir


@pytest.mark.integration
def test_train_alone_leaves_table8_figures_and_gif(trained):
    """python train.py --preset smoke --out DIR is the whole reproduction: it ends by evaluating as eval.py
    does, so DIR holds Table 8, results.json, Figures 9-13, the training-success figure and the GIF."""
    names = {p.name for p in trained.iterdir()}
    assert {"table8.md", "results.json", "trajectories.npz", "evaluation.gif", "training_success.png",
            "fig9_average_reward.png", "fig10_average_steps.png", "fig11_xy_over_time.png",
            "fig12_theta_over_time.png", "fig13_paths.png"} <= names
    assert "| RFAC |" in (trained / "table8.md").read_text()
    assert json.loads((trained / "results.json").read_text())["run_dir"] == trained.name  # no machine path


@pytest.fixture(scope="module")
def evaluated(trained, tmp_path_factory):
    """eval.py on the smoke run, outputs in a temporary --out folder, with random starts."""
    before = listing(trained)
    out = tmp_path_factory.mktemp("eval") / "out"
    proc = run_main(cli.eval_main, str(trained), "--out", str(out), "--starts", str(STARTS), "--seed", "3")
    return out, proc, before


# ----------------------------------------------------------------------------------------------
# eval.py on a good run directory
# ----------------------------------------------------------------------------------------------


@pytest.mark.integration
def test_eval_succeeds_and_writes_every_output(evaluated, trained):
    """eval.py exits 0, writes every output into --out and leaves the run directory untouched."""
    out, proc, before = evaluated
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(EVAL_FILES)
    assert listing(trained) == before  # with --out, the run directory is left untouched
    for variant in VARIANTS:
        assert f"{variant}/seed0: ended" in proc.stdout


@pytest.mark.integration
def test_pngs_are_valid_figures(evaluated):
    """Figures 9-13 and the starts figure are real, non-blank PNGs of a sane size."""
    out, _, _ = evaluated
    for name in [*pipeline.FIGURE_FILES.values(), pipeline.STARTS_FIGURE_FILE]:
        with Image.open(out / name) as im:
            im.verify()
        with Image.open(out / name) as im:
            assert im.format == "PNG"
            w, h = im.size
            assert 400 <= w <= 3000 and 300 <= h <= 3000, (name, im.size)
            pixels = np.asarray(im.convert("L"), float)
        assert pixels.std() > 5.0, f"{name} looks blank"


@pytest.mark.integration
def test_gif_has_one_frame_per_step(evaluated, trained):
    """The evaluation GIF holds one frame per recorded pose (up to 100)."""
    out, _, _ = evaluated
    steps = json.loads((out / pipeline.RESULTS_FILE).read_text())["runs"]
    longest = max(r["steps"] for r in steps)
    with Image.open(out / pipeline.GIF_FILE) as im:
        assert im.format == "GIF"
        assert im.n_frames == min(longest + 1, 100) and im.n_frames >= 5
        assert im.size[0] >= 300


@pytest.mark.integration
def test_table8_md_lists_the_variants_beside_the_paper(evaluated):
    """table8.md has a Table 8 block per variant with the paper's values, outcomes and random starts."""
    out, _, _ = evaluated
    text = (out / pipeline.TABLE_FILE).read_text()
    assert "Eq. 17" in text and "Eq. 18" in text
    for variant in VARIANTS:
        assert f"| {variant} | x |" in text
        assert f"| {variant} | 0 |" in text  # the outcome row of seed 0
        paper = table8.PAPER_TABLE8[variant]
        assert f"{paper['average_error_percent']:.2f}" in text  # the paper's AE% beside ours
    results = json.loads((out / pipeline.RESULTS_FILE).read_text())
    for r in results["runs"]:
        assert f"{r['average_error_percent']:.2f}" in text
        x, y, theta = r["final"]
        assert (f"| {r['reward']} | {r['seed']} | ({x:.2f}, {y:.2f}, {theta:.2f}) | {r['average_error_percent']:.2f} "
                f"| {r['ended']} | {r['steps']} |") in text  # Table 8 per seed
    assert "random start poses" in text and f"/{STARTS} |" in text
    for r in results["starts"]["runs"]:  # the starts that never came within 2 m, from the closest approaches
        far = sum(c > table8.NEAR_M for c in r["closest_per_start"])
        assert f"| {r['most_common_ending']} | {far}/{STARTS} |" in text
    assert "## Training episodes" in text and set(results["training"]) == set(VARIANTS)
    episodes_counted = sum(o["episodes"] for o in results["training"].values())
    assert episodes_counted == min(100, results["config"]["episodes"]) * len(VARIANTS)


@pytest.mark.integration
def test_results_json_is_consistent_with_eq17_eq18_and_the_trajectories(evaluated, trained):
    """results.json: Eq. 17/18 by hand on the final pose, which is the trajectory's pose at the last step."""
    out, _, _ = evaluated
    results = json.loads((out / pipeline.RESULTS_FILE).read_text())
    cfg = read_config(trained)
    target = np.array(results["target"])
    np.testing.assert_allclose(target, cfg.target, rtol=1e-6)
    traj = np.load(out / pipeline.TRAJECTORIES_FILE)
    assert [r["reward"] for r in results["runs"]] == list(VARIANTS)
    assert traj["poses"].shape == (4, cfg.max_steps + 1, 3) and traj["ranges"].shape == (4, cfg.max_steps + 1, 36)
    for i, r in enumerate(results["runs"]):
        final = np.array(r["final"])
        np.testing.assert_allclose(final, traj["poses"][i, r["steps"]], rtol=1e-6)
        err = np.abs(target - final) / np.abs(target) * 100  # Eq. 17, by hand
        np.testing.assert_allclose(r["error_percent"], err, rtol=1e-9)
        assert r["average_error_percent"] == pytest.approx(err.mean())  # Eq. 18
        assert r["ended"] in DONE_REASONS and r["ended"] != "running"
        assert 1 <= r["steps"] <= cfg.max_steps
        assert r["reached"] == (r["ended"] == "reached")
        assert r["episodes_trained"] == cfg.episodes
    assert set(results["variants"]) == set(VARIANTS)
    for v, st in results["variants"].items():
        assert 0.0 <= st["success_rate"] <= 1.0 and st["seeds"] == [0]
    starts = results["starts"]
    assert starts["n"] == STARTS and len(starts["poses"]) == STARTS and starts["seed"] == 3
    for r in starts["runs"]:
        assert r["n"] == STARTS and r["reached"] == sum(r["reached_per_start"])


@pytest.mark.integration
def test_scan_rollout_matches_a_step_by_step_episode(evaluated, trained):
    """The compiled, vmapped, masked rollout equals a plain Python loop over env.step_env."""
    out, _, _ = evaluated
    traj = np.load(out / pipeline.TRAJECTORIES_FILE)
    exp, states = load_trained(trained)
    step = jax.jit(exp.env.step_env)
    policy = jax.jit(lambda p, o: deterministic_action(exp.trainer.actor.apply(p, o)[0]))

    def loop(i, start=None):
        """Run ``i``'s episode step by step; returns poses, return and the last info."""
        actor_params = jax.tree_util.tree_map(lambda x: x[i], states.learner.actor_params)
        params = jax.tree_util.tree_map(lambda x: x[i], exp.trainer.inputs.env_params)
        if start is not None:
            params = params.replace(start=jnp.asarray(start, jnp.float32))
        obs, state = exp.env.reset_to(params.start, params)
        poses, total = [np.asarray(state.pose)], 0.0
        for _ in range(exp.config.max_steps):
            obs, state, reward, terminated, truncated, info = step(jax.random.PRNGKey(0), state,
                                                                    policy(actor_params, obs), params)
            poses.append(np.asarray(state.pose))
            total += float(reward)
            if bool(terminated | truncated):
                break
        return poses, total, info

    for i in (0, 3):
        poses, total, info = loop(i)
        n = len(poses) - 1
        assert int(traj["steps"][i]) == n
        assert DONE_REASONS[int(traj["done_reason"][i])] == DONE_REASONS[int(info["done_reason"])]
        np.testing.assert_allclose(traj["poses"][i, : n + 1], np.stack(poses), atol=1e-5)
        np.testing.assert_allclose(traj["poses"][i, n:], np.broadcast_to(poses[-1], traj["poses"][i, n:].shape),
                                   atol=1e-5)  # held after the end
        assert float(traj["rewards"][i].sum()) == pytest.approx(total, rel=1e-4, abs=1e-3)
    # The runs x starts rollout (nested vmap) agrees with the loop from a random start too.
    results = json.loads((out / pipeline.RESULTS_FILE).read_text())
    starts, (tx, ty, _) = results["starts"], results["target"]
    for i, k in ((1, 0), (2, STARTS - 1)):
        poses, _, info = loop(i, starts["poses"][k])
        run = starts["runs"][i]
        assert run["steps_per_start"][k] == len(poses) - 1
        assert run["ended_per_start"][k] == DONE_REASONS[int(info["done_reason"])]
        np.testing.assert_allclose(run["final_per_start"][k], poses[-1], atol=1e-4)
        closest = min(np.hypot(x - tx, y - ty) for x, y, _ in poses)
        assert run["closest_per_start"][k] == pytest.approx(closest, abs=1e-3)


# ----------------------------------------------------------------------------------------------
# Eq. 17, Eq. 18 and the paper's Table 8
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_eq17_eq18_reproduce_the_papers_table8(variant):
    """The paper's own error % and AE % follow from its final positions (rounded to 2 decimals)."""
    paper = table8.PAPER_TABLE8[variant]
    target = table8.PAPER_TARGET
    ours = table8.table8_row(target, paper["final"])
    printed = 0.005  # the percentages are printed to 2 decimals
    tol = table8.rounding_tolerance(target) + printed + 1e-9  # e.g. RFAC x: 5.2 -> 4.0 % vs printed 3.9 %
    np.testing.assert_array_less(np.abs(np.array(ours["error_percent"]) - paper["error_percent"]), tol)
    np.testing.assert_array_less(np.abs(np.array(ours["distance_error"]) - paper["distance_error"]), 0.0101)
    # Eq. 18 on the paper's printed per-axis percentages gives its printed AE% to rounding ...
    assert table8.average_error_percent(paper["error_percent"]) == pytest.approx(
        paper["average_error_percent"], abs=printed + 1e-9)
    # ... and on ours, within the propagated rounding of the final positions.
    assert abs(ours["average_error_percent"] - paper["average_error_percent"]) < tol.mean() + printed


def test_eq17_eq18_by_hand_and_edge_cases():
    """Eq. 17/18 on hand-computed numbers; a zero target value gives NaN; the SPEC tolerance on the paper's poses."""
    assert table8.error_percent([5.0, 5.0, 2.0], [5.2, 4.0, -1.0]).tolist() == pytest.approx([4.0, 20.0, 150.0])
    assert table8.average_error_percent([4.0, 20.0, 150.0]) == pytest.approx(58.0)
    assert math.isnan(table8.error_percent([0.0], [1.0])[0])  # Eq. 17 is undefined for a zero target value
    # The SPEC tolerance: the paper's RFAC and RFWAC final poses are within it, RFWSR and RFWSRAC are not.
    assert [table8.within_tolerance(table8.PAPER_TARGET, table8.PAPER_TABLE8[v]["final"]) for v in VARIANTS] == [
        True, True, False, False]


def test_variant_statistics_over_seeds():
    """Per-variant mean, std, min-max and success rate over seeds, and their markdown cells."""
    rows = [{"seed": s, "final": [f, 5.0, 4.7], "distance_error": [abs(5 - f), 0.0, 0.01],
             "error_percent": [abs(5 - f) * 20, 0.0, 0.2], "average_error_percent": abs(5 - f) * 20 / 3 + 0.07,
             "steps": 100 + s, "return": -1.0 * s, "reached": s != 2} for s, f in ((0, 5.1), (1, 5.3), (2, 6.0))]
    st = table8.variant_statistics(rows)
    assert st["final"][0]["mean"] == pytest.approx(5.466666, abs=1e-5)
    assert st["final"][0]["std"] == pytest.approx(np.std([5.1, 5.3, 6.0]))
    assert (st["final"][0]["min"], st["final"][0]["max"]) == (5.1, 6.0)
    assert st["success_rate"] == pytest.approx(2 / 3) and st["reached"] == 2
    md = table8.markdown_table8({"RFAC": st})
    assert "5.47 ± 0.39 [5.10, 6.00]" in md and "| 5.20 |" in md  # ours with spread, then the paper's


def test_training_outcomes_split_the_target_condition_by_hand():
    """Last-N training episodes per variant: endings, position box and heading counted separately, over seeds."""
    target = (5.0, 5.0, 4.7)

    def row(seed, episode, x, y, theta, ended="truncated"):
        return {"reward": "RFAC", "seed": seed, "episode": episode, "final_x": x, "final_y": y,
                "final_theta": theta, "ended": ended}

    rows = [row(0, 1, 20.0, 20.0, 0.0, "collision"),   # outside the last 2 of seed 0
            row(0, 3, 5.3, 4.6, 1.0),                   # in the box (0.3, 0.4), heading off by 3.7
            row(0, 2, 5.0, 6.0, 4.6),                   # out of the box (dy 1.0), heading within (0.1)
            row(1, 1, 5.1, 5.1, 4.65, "target"),        # both
            row(1, 2, 5.0, 5.5, 4.7)]                   # dy == 0.5: not strictly inside the box
    out = table8.training_outcomes(rows, target, tol_xy=0.5, tol_theta=0.25, last=2)
    o = out["RFAC"]
    assert (o["episodes"], o["seeds"], o["last"]) == (4, 2, 2)
    assert o["ended"] == {"truncated": 3, "target": 1}
    assert (o["in_box"], o["heading_ok"]) == (2, 3)
    distances = [0.5, 1.0, np.hypot(0.1, 0.1), 0.5]
    assert o["median_distance_m"] == pytest.approx(np.median(distances))
    assert o["median_heading_error_rad"] == pytest.approx(np.median([3.7, 0.1, 0.05, 0.0]))
    md = table8.markdown_training(out)
    assert "| RFAC | 4 (2 x 2) | truncated 3, target 1 | 2/4 (50 %) | 3/4 (75 %) |" in md


def test_moving_average_is_the_episode_manager_window():
    """The 5-episode window averages over fewer episodes at the start, like MATLAB's Episode Manager."""
    values = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 10.0]
    np.testing.assert_allclose(figures.moving_average(values, 5), [1, 1.5, 2, 2.5, 3, 4, 5.6])
    np.testing.assert_allclose(figures.moving_average(values, 1), values)


def test_figures_draw_several_seeds_and_episodes_of_different_lengths(tmp_path):
    """Figures 11-13 and the GIF on synthetic rollouts: 2 seeds per variant, episodes ending at different steps."""
    import jaxnav
    from jaxnav.experiment.runs import RunSpec

    _, params = jaxnav.make("paper")
    spec = RunSpec.product(VARIANTS, (0, 1))
    horizon = 60
    steps = np.array([20, 25, 30, 35, 40, 45, 59, 60])
    poses = np.zeros((len(spec), horizon + 1, 3))
    for i, n in enumerate(steps):
        t = np.linspace(0.0, 1.0, n + 1)[:, None]
        poses[i, : n + 1] = np.array([15.0, 15.0, np.pi / 2]) * (1 - t) + np.array([5.0 - i, 5.0 - i, 4.7]) * t
        poses[i, n + 1:] = poses[i, n]
    rollouts = evaluation.Rollouts(labels=spec.labels, poses=poses, ranges=np.full((len(spec), horizon + 1, 36), 20.0),
                                 actions=np.zeros((len(spec), horizon, 2)), rewards=np.ones((len(spec), horizon)),
                                 steps=steps, done_reason=np.array([1, 1, 1, 2, 4, 4, 3, 5]), dt=0.1)
    np.testing.assert_allclose(rollouts.final_pose[:, 0], 5.0 - np.arange(len(spec)))
    assert [len(rollouts.trajectory(i)) for i in range(len(spec))] == (steps + 1).tolist()
    assert figures._variant_label(rollouts, [0, 1]) == "RFAC (2/2 seeds reached)"  # noqa: SLF001
    figures.fig11_xy_over_time(rollouts, params.target, tmp_path / "f11.png")
    figures.fig12_theta_over_time(rollouts, params, tmp_path / "f12.png")
    figures.fig13_paths(rollouts, params, tmp_path / "f13.png")
    frames = figures.evaluation_gif(rollouts, params, tmp_path / "e.gif", max_frames=8)
    for name in ("f11.png", "f12.png", "f13.png"):
        with Image.open(tmp_path / name) as im:
            assert im.format == "PNG" and im.size[0] > 400
    with Image.open(tmp_path / "e.gif") as im:
        assert im.n_frames == frames == 8  # the first seed of each variant, up to its longest episode


@pytest.mark.integration
def test_training_curves_follow_metrics_csv(trained):
    """Figure 9/10 series are metrics.csv's columns per variant, in episode order."""
    exp, _ = load_trained(trained)
    rows = list(csv.DictReader(open(trained / METRICS_FILE)))
    from jaxnav.experiment.metrics import read_metrics_csv

    curves = figures.training_curves(read_metrics_csv(trained / METRICS_FILE), exp.spec, "steps")
    for variant in VARIANTS:
        expected = [float(r["steps"]) for r in rows if r["reward"] == variant]
        np.testing.assert_allclose(curves[variant], [expected])


def test_training_success_counts_target_endings_per_seed(monkeypatch, tmp_path):
    """The success figure's series are 1 where an episode ended on the target; the bold mean stops at the
    last episode every seed has."""
    from types import SimpleNamespace

    ended = {0: ["truncated", "reached", "reached", "collision"], 1: ["reached", "truncated"]}
    rows = [{"reward": "RFAC", "seed": s, "episode": e + 1, "ended": how} for s, hows in ended.items()
            for e, how in enumerate(hows)]
    spec = SimpleNamespace(rewards=("RFAC",), seeds=(0, 1))
    np.testing.assert_array_equal(figures.target_endings(rows, spec)["RFAC"], [[0, 1, 1, 0], [1, 0, np.nan, np.nan]])
    captured = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: captured.append(fig))
    figures.training_success(rows, spec, tmp_path / "s.png", window=2)
    lines = captured[0].axes[0].get_lines()
    np.testing.assert_allclose(lines[0].get_ydata(), [0, 0.5, 1, 0.5])  # seed 0, 2-episode window
    np.testing.assert_allclose(lines[1].get_ydata(), [1, 0.5])
    np.testing.assert_allclose(lines[2].get_ydata(), [0.5, 0.5])  # the mean, over episodes 1-2 only


def test_training_success_ticks_whole_episodes(monkeypatch, tmp_path):
    """A short run's success figure ticks whole episodes only (matplotlib's default puts 1.5, 2.5, ... on it)."""
    from types import SimpleNamespace

    rows = [{"reward": "RFAC", "seed": 0, "episode": e, "ended": "truncated"} for e in (1, 2, 3)]
    captured = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: captured.append(fig))
    figures.training_success(rows, SimpleNamespace(rewards=("RFAC",), seeds=(0,)), tmp_path / "s.png")
    ax = captured[0].axes[0]
    low, high = ax.get_xlim()
    ticks = [t for t in ax.get_xticks() if low <= t <= high]
    assert len(ticks) >= 2 and all(float(t).is_integer() for t in ticks), ticks


def test_an_eval_of_a_run_short_of_its_episodes_says_so(capsys):
    """A run evaluated before its last episode (still training, or stopped): table8.md's header and its
    footnote give the same count, and the console says so with the command that continues the run."""
    from jaxnav.experiment import cli
    from jaxnav.experiment.report import markdown_report

    results = json.loads((REPO / "docs" / "results" / "choice-empty" / "results.json").read_text())
    results["config"]["episodes"] = 300
    for r in results["runs"]:
        r["episodes_trained"] = 135
    text = markdown_report(results, results["config"]["dt"])
    header = next(line for line in text.splitlines() if line.startswith("Run directory"))
    assert "135 of 300 training episodes" in header and "300 training episodes," not in header.replace("of 300", "")
    first = results["runs"][0]
    assert f"Note: {first['reward']}/seed{first['seed']} trained 135 of 300 episodes" in text
    results["written"] = ["ev/table8.md"]
    cli._print_results(results, "runs/x")
    note = capsys.readouterr().out.strip().splitlines()[-1]
    assert note.startswith(f"note: {first['reward']}/seed{first['seed']} trained 135 of 300 episodes")
    assert note.endswith("`python train.py --out runs/x --resume`)")


def test_training_figures_mark_where_seeds_stop_contributing(monkeypatch, tmp_path):
    """With seeds at different episode counts (a run still training), Figures 9/10 mark the last episode
    every seed reached; with equal counts they do not."""
    from types import SimpleNamespace

    captured = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: captured.append(fig))
    spec = SimpleNamespace(rewards=("RFAC",), seeds=(0, 1))
    rows = [{"reward": "RFAC", "seed": s, "episode": e, "return": float(e), "steps": 10.0}
            for s, n in ((0, 12), (1, 8)) for e in range(1, n + 1)]
    figures.fig9_average_reward(rows, spec, tmp_path / "a.png")
    figures.fig10_average_steps([r for r in rows if r["episode"] <= 8], spec, tmp_path / "b.png")
    labels = [[t.get_text() for t in fig.axes[0].get_legend().get_texts()] for fig in captured]
    assert "episode 8: every seed up to here, fewer after" in labels[0]
    assert not any("every seed" in t for t in labels[1])


@pytest.mark.integration
def test_random_start_poses_are_collision_free_and_fixed(trained):
    """Random starts keep clear of obstacles, the edge and the target, and are fixed by the seed."""
    exp, _ = load_trained(trained)
    m = exp.params.map
    poses = rollout.sample_start_poses(m, 200, seed=1, clearance=0.5, margin=0.25, avoid=(5.0, 5.0))
    assert poses.shape == (200, 3)
    import jaxnav.maps as maps

    assert min(maps.clearance(m, p[:2]) for p in poses) > 0.75
    assert poses[:, :2].min() >= 0.25 and poses[:, :2].max() <= 25.0 - 0.25
    assert np.all(np.hypot(poses[:, 0] - 5.0, poses[:, 1] - 5.0) >= 1.0)
    assert np.all((poses[:, 2] >= -math.pi) & (poses[:, 2] < math.pi))
    np.testing.assert_array_equal(poses, rollout.sample_start_poses(m, 200, seed=1, avoid=(5.0, 5.0)))
    assert not np.allclose(poses, rollout.sample_start_poses(m, 200, seed=2, avoid=(5.0, 5.0)))
    occupied = np.asarray(jax.vmap(m.is_occupied)(jnp.asarray(poses[:, :2])))
    assert not occupied.any()


# ----------------------------------------------------------------------------------------------
# Refusals: exit code 2, one line, nothing written
# ----------------------------------------------------------------------------------------------


def _copy(trained: Path, tmp_path: Path) -> Path:
    """A private copy of the shared smoke run to break."""
    run = tmp_path / "run"
    shutil.copytree(trained, run)
    return run


def _break_missing(run: Path) -> None:
    """No run directory at all."""
    shutil.rmtree(run)


def _break_partial(run: Path) -> None:
    """A run directory without its checkpoint."""
    (run / CHECKPOINT_FILE).unlink()


def _break_config(run: Path) -> None:
    """A config.json that is not JSON."""
    (run / CONFIG_FILE).write_text('{"episodes": 3, "seeds": ')


def _break_unknown_field(run: Path) -> None:
    """A config.json with a field ExperimentConfig does not know."""
    data = json.loads((run / CONFIG_FILE).read_text())
    data["learning_rate_typo"] = 1.0
    (run / CONFIG_FILE).write_text(json.dumps(data))


def _break_checkpoint(run: Path) -> None:
    """A checkpoint cut in half."""
    data = (run / CHECKPOINT_FILE).read_bytes()
    (run / CHECKPOINT_FILE).write_bytes(data[: len(data) // 2])


def _break_other_config(run: Path) -> None:
    """A config.json whose networks do not match the checkpoint."""
    data = json.loads((run / CONFIG_FILE).read_text())
    data["hidden"] = "16,16"  # the checkpoint holds 32-wide networks
    (run / CONFIG_FILE).write_text(json.dumps(data))


def _break_metrics(run: Path) -> None:
    """A run directory without metrics.csv."""
    (run / METRICS_FILE).unlink()


def _break_metrics_content(run: Path) -> None:
    """A metrics.csv with a non-numeric seed."""
    (run / METRICS_FILE).write_text("reward,seed,episode,return\nRFAC,zero,1,2.0\n")


REFUSALS = {
    "missing": (_break_missing, "does not exist"),
    "partial": (_break_partial, "no checkpoint.npz"),
    "bad config.json": (_break_config, "corrupt config"),
    "unknown config field": (_break_unknown_field, "field(s) unknown here"),
    "truncated checkpoint": (_break_checkpoint, "corrupt or truncated"),
    "checkpoint of another config": (_break_other_config, "configuration"),
    "no metrics.csv": (_break_metrics, "no metrics.csv"),
    "corrupt metrics.csv": (_break_metrics_content, "corrupt metrics"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
@pytest.mark.integration
def test_eval_refuses_bad_run_dirs_and_writes_nothing(case, trained, tmp_path, capsys):
    """Each broken run directory: exit code 2, a one-line message, and no file written anywhere."""
    breaker, message = REFUSALS[case]
    run = _copy(trained, tmp_path)
    breaker(run)
    before = listing(run) if run.exists() else None
    out = tmp_path / "out"
    assert eval_cli.main([str(run), "--out", str(out), "--starts", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("eval.py: error:") and message in err, err
    assert "\n" not in err  # one line
    assert not out.exists()
    assert (listing(run) if run.exists() else None) == before
    # without --out the outputs would go into the run directory: still nothing written
    if run.exists():
        assert eval_cli.main([str(run)]) == 2
        capsys.readouterr()
        assert listing(run) == before


@pytest.mark.integration
def test_eval_reads_a_live_runs_metrics_ahead_of_its_checkpoint_but_refuses_stale_ones(trained, evaluated, tmp_path):
    """Metrics written after the checkpoint eval read (a run still training) hold extra episodes: eval
    uses the checkpoint's and gives the same results; metrics with fewer episodes are refused."""
    run = _copy(trained, tmp_path)
    rows = list(csv.DictReader(open(trained / METRICS_FILE)))
    extra = [dict(r, episode=str(int(r["episode"]) + 100)) for r in rows]
    with open(run / METRICS_FILE, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows + extra)
    ahead = restore.load_run_dir(run)[2]
    assert len(ahead) == len(rows)
    assert [(r["reward"], r["seed"], r["episode"]) for r in ahead] == [
        (r["reward"], int(r["seed"]), int(r["episode"])) for r in rows]
    with open(run / METRICS_FILE, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows[:-1])
    with pytest.raises(RunDirError, match="do not match its checkpoints"):
        restore.load_run_dir(run)
    # While a process trains the directory, a moment of disagreement is waited out: here the metrics
    # "catch up" after 0.5 s, as a live trainer's do right after its checkpoint.
    import threading

    from jaxnav._files import try_lock
    from jaxnav.experiment.locks import DIR_LOCK

    held = try_lock(run / DIR_LOCK)
    catch_up = threading.Timer(0.5, shutil.copy, (trained / METRICS_FILE, run / METRICS_FILE))
    catch_up.start()
    try:
        assert len(restore.load_run_dir(run)[2]) == len(rows)
    finally:
        catch_up.join()
        held.close()


@pytest.mark.integration
def test_eval_refusal_exit_code_from_the_shell(trained, tmp_path):
    """The real process exits with status 2 and one line on stderr."""
    run = _copy(trained, tmp_path)
    _break_checkpoint(run)
    before = listing(run)
    proc = run_script("eval.py", str(run))
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("eval.py: error:") and "corrupt or truncated" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert listing(run) == before


# ----------------------------------------------------------------------------------------------
# train.py: no silent overwrite; --resume continues a run
# ----------------------------------------------------------------------------------------------


@pytest.mark.integration
def test_train_refuses_to_overwrite_a_run_dir(trained):
    """train.py into an existing run directory exits 2 and changes nothing."""
    before = listing(trained)
    proc = run_main(cli.train_main, "--no-evaluate", "--preset", "smoke", "--out", str(trained), "--no-progress")
    assert proc.returncode == 2
    assert "already exists" in proc.stderr and "--resume" in proc.stderr
    assert listing(trained) == before


@pytest.mark.integration
def test_train_refuses_a_run_dir_another_process_is_training(trained, tmp_path):
    """While a process holds a run directory's training lock, train.py --resume there exits 2 and changes
    nothing; the lock goes with the process that held it."""
    from jaxnav._files import try_lock
    from jaxnav.experiment.locks import DIR_LOCK, training_elsewhere

    run = _copy(trained, tmp_path)
    assert not training_elsewhere(run)
    held = try_lock(run / DIR_LOCK)
    assert held is not None and training_elsewhere(run)
    before = listing(run)
    proc = run_main(cli.train_main, "--no-evaluate", "--out", str(run), "--resume", "--no-progress")
    assert proc.returncode == 75 and "being trained by another process" in proc.stderr
    assert listing(run) == before
    held.close()
    assert not training_elsewhere(run)
    proc = run_main(cli.train_main, "--no-evaluate", "--out", str(run), "--resume", "--no-progress")
    assert proc.returncode == 0 and "finished all" in proc.stdout, proc.stderr


def test_a_lock_file_goes_with_its_last_holder(tmp_path):
    """training_lock removes its lock file when it ends, however it ends; a shared lock's file stays while
    another holder has it; a process that opened the file before it was removed locks the name anew, so two
    processes never both hold it."""
    import threading

    from jaxnav._files import is_locked, release_lock, try_lock
    from jaxnav.experiment.locks import DIR_LOCK, training_lock

    path = tmp_path / DIR_LOCK
    with pytest.raises(RuntimeError):
        with training_lock(tmp_path):
            assert path.exists() and is_locked(path)
            raise RuntimeError("a refusal after the lock was taken")
    assert not path.exists() and not is_locked(path) and not path.exists()  # the probe makes no file
    a, b = try_lock(path, shared=True), try_lock(path, shared=True)
    release_lock(a, path)
    assert path.exists() and is_locked(path)
    release_lock(b, path)
    assert not path.exists()
    first = try_lock(path)
    taken = {}
    waiting = threading.Thread(target=lambda: taken.setdefault("lock", try_lock(path, wait=5.0)))
    waiting.start()  # opens the file, then waits for the lock
    time.sleep(0.3)
    release_lock(first, path)  # removes the file the waiting one opened
    waiting.join()
    assert taken["lock"] is not None and path.exists() and os.path.samestat(os.fstat(taken["lock"].fileno()),
                                                                           os.stat(path))
    assert try_lock(path, wait=0.0) is None  # held: nobody else gets it
    release_lock(taken["lock"], path)
    assert not path.exists()


@pytest.mark.integration
def test_train_resume_continues_an_interrupted_run(trained, tmp_path):
    """A run stopped after one chunk and resumed with --resume ends where the uninterrupted run ended."""
    run = tmp_path / "resumed"
    run.mkdir()
    shutil.copy(trained / CONFIG_FILE, run / CONFIG_FILE)
    # Stop after one chunk and checkpoint it, as an interrupted train.py would.
    exp = build(read_config(run))
    stopped = fit(exp.trainer, exp.trainer.init(exp.keys), labels=exp.spec.names, checkpoint_path=run / CHECKPOINT_FILE,
                  max_chunks=1, progress=False)
    chunks, episodes = stopped.chunks, int(np.asarray(stopped.states.episode).max())
    cfg = read_config(run)
    meta = checkpoint.read_meta(run / CHECKPOINT_FILE)
    assert chunks == 1 and meta["chunks"] == 1 and meta["wall_seconds"] > 0
    assert 0 < episodes < cfg.episodes
    proc = run_main(cli.train_main, "--no-evaluate", "--preset", "smoke", "--out", str(run), "--resume",
                    "--no-progress")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes_done"] == [cfg.episodes] * len(VARIANTS)
    # Totals span both calls; this_session is the resumed one alone.
    latest = summary["this_session"]
    assert summary["wall_seconds"] == pytest.approx(meta["wall_seconds"] + latest["wall_seconds"])
    assert 0 < latest["env_steps"] < summary["env_steps"]
    resumed = list(csv.DictReader(open(run / METRICS_FILE)))
    original = list(csv.DictReader(open(trained / METRICS_FILE)))
    assert len(resumed) == len(original) == cfg.episodes * len(VARIANTS)
    for a, b in zip(resumed, original):
        assert (a["reward"], a["seed"], a["episode"], a["ended"], a["steps"]) == (
            b["reward"], b["seed"], b["episode"], b["ended"], b["steps"])
        for key in ("return", "final_x", "final_y", "final_theta"):
            assert float(a[key]) == pytest.approx(float(b[key]), rel=1e-4, abs=1e-4)


@pytest.mark.integration
def test_extend_trains_a_finished_run_on_in_a_new_directory(trained, tmp_path):
    """train.py --extend RUN --episodes N --out NEW: NEW holds RUN's config with N episodes, starts from RUN's
    checkpoint (its first episodes are RUN's rows, as a longer run's are: tests/test_sac.py checks the bits),
    trains to N and leaves RUN as it was; what it cannot continue is refused before anything is written."""
    from jaxnav.experiment.config import parse_command_line
    from jaxnav.experiment.extend import start_extension

    before = (trained / CHECKPOINT_FILE).read_bytes()
    cfg = read_config(trained)
    longer = tmp_path / "longer"
    proc = run_main(cli.train_main, "--no-evaluate", "--extend", str(trained), "--episodes", str(LONGER),
                    "--out", str(longer), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert f"continues {trained} ({cfg.episodes} of {cfg.episodes} episodes done)" in proc.stdout
    stored = read_config(longer)
    assert LONGER > cfg.episodes and (stored.episodes, stored.extend) == (LONGER, str(trained))
    assert dataclasses.replace(stored, episodes=cfg.episodes, extend="", out=cfg.out, workers=cfg.workers) == cfg
    assert (trained / CHECKPOINT_FILE).read_bytes() == before
    summary = json.loads((longer / "summary.json").read_text())
    assert summary["episodes_done"] == [LONGER] * len(VARIANTS)
    assert 0 < summary["this_session"]["env_steps"] < summary["env_steps"]
    rows, first = list(csv.DictReader(open(longer / METRICS_FILE))), list(csv.DictReader(open(trained / METRICS_FILE)))
    assert [r for r in rows if int(r["episode"]) <= cfg.episodes] == first
    assert len(rows) == len(first) + (LONGER - cfg.episodes) * len(VARIANTS)

    def refused(*flags):
        parsed, explicit = parse_command_line(["--extend", str(trained), *flags])
        with pytest.raises(RunDirError) as err:
            start_extension(parsed, explicit)
        return str(err.value)

    assert "is not more than its" in refused("--episodes", str(cfg.episodes), "--out", str(tmp_path / "a"))
    assert "needs --out NEW" in refused("--episodes", "9")
    assert "gamma: run has 0.99, command line has 0.9" in refused("--episodes", "9", "--gamma", "0.9",
                                                                  "--out", str(tmp_path / "b"))
    assert "already exists and is not empty" in refused("--episodes", "9", "--out", str(longer))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    with pytest.raises(SystemExit):
        parse_command_line(["--extend", str(trained), "--resume", "--out", str(longer)])


def _stopped(pid: int) -> bool:
    """SIGSTOP ``pid``; True once /proc shows it stopped, False if it had ended first."""
    try:
        os.kill(pid, signal.SIGSTOP)
        while (state := Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) not in "TtZX":
            time.sleep(0.01)
    except (ProcessLookupError, FileNotFoundError):  # ended and already reaped
        return False
    return state in "Tt"


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="holds the process with SIGSTOP, seen in /proc")
def test_sigint_checkpoints_the_chunk_in_flight_and_resume_finishes(tmp_path):
    """Ctrl-C (SIGINT) during training: the chunk finishes, is checkpointed with metrics.csv, exit 130; --resume
    completes."""
    run = tmp_path / "sigint"
    command = [sys.executable, str(REPO / "train.py"), "--preset", "smoke", "--episodes", str(LONGER),
               "--out", str(run), "--no-progress"]
    proc = subprocess.Popen(command, cwd=REPO, env=dict(os.environ, **_CACHE_ENV), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not (run / CHECKPOINT_FILE).exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    # Held from its first checkpoint until the signal is sent, so the signal finds it training whatever the load.
    held = _stopped(proc.pid)
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGCONT)
    assert held, "training ended before it could be interrupted"
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, out + err
    assert "--resume" in err and "finishing the current chunk" in out
    chunks = checkpoint.read_meta(run / CHECKPOINT_FILE)["chunks"]
    rows = list(csv.DictReader(open(run / METRICS_FILE)))
    assert 0 < len(rows) < LONGER * len(VARIANTS)  # the metrics of the checkpointed state, not of a finished run
    proc = run_main(cli.train_main, "--no-evaluate", "--preset", "smoke", "--episodes", str(LONGER),
                    "--out", str(run), "--resume", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert checkpoint.read_meta(run / CHECKPOINT_FILE)["chunks"] > chunks
    rows = list(csv.DictReader(open(run / METRICS_FILE)))
    assert [(r["reward"], int(r["episode"])) for r in rows] == [(v, e) for v in VARIANTS for e in range(1, LONGER + 1)]


# ----------------------------------------------------------------------------------------------
# Derived runs, the classical baseline and exported policies
# ----------------------------------------------------------------------------------------------


def _copy_run(trained: Path, tmp_path: Path, rewards: str) -> Path:
    """A copy of the smoke run restricted to ``rewards`` (same seed): config, checkpoint and metrics."""
    exp, states = load_trained(trained)
    keep = [i for i, (r, _) in enumerate(exp.spec.labels) if r in rewards.split(",")]
    run = tmp_path / "sub"
    run.mkdir()
    cfg = dataclasses.replace(read_config(trained), rewards=rewards)
    (run / CONFIG_FILE).write_text(cfg.to_json())
    sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[np.asarray(keep)], jax.device_get(states))
    spec = build(cfg).spec
    assert len(spec) == len(keep)
    meta = dict(checkpoint.read_meta(trained / CHECKPOINT_FILE), config_fingerprint=stored_fingerprint(run),
                labels=[list(label) for label in spec.labels])
    checkpoint.save(run / CHECKPOINT_FILE, sub, meta)
    with open(trained / METRICS_FILE) as f:
        lines = f.readlines()
    (run / METRICS_FILE).write_text(lines[0] + "".join(row for row in lines[1:]
                                                       if row.split(",")[0] in rewards.split(",")))
    return run


@pytest.mark.integration
def test_derived_runs_match_trained_runs(trained, evaluated, tmp_path, monkeypatch):
    """RFWSR and RFWSRAC derived from RFAC and RFWAC give the results of the trained runs, and are marked.
    Evaluated with figures=False (eval.py --no-figures): the numbers alone, and no figure code runs."""
    out, proc, _ = evaluated
    assert proc.returncode == 0, proc.stderr

    def no_figures(*args):
        raise AssertionError("figures were drawn")

    monkeypatch.setattr(pipeline, "write_figures", no_figures)
    full = {(r["reward"], r["seed"]): r for r in json.loads((out / pipeline.RESULTS_FILE).read_text())["runs"]}
    run = _copy_run(trained, tmp_path, "RFAC,RFWAC")
    results = pipeline.evaluate_run_dir(run, out=tmp_path / "ev", derive=["RFWSR", "RFWSRAC"], figures=False)
    got = {(r["reward"], r["seed"]): r for r in results["runs"]}
    assert set(got) == set(full)
    for label, row in got.items():
        assert row["final"] == full[label]["final"] and row["return"] == full[label]["return"], label
        assert row["derived_from"] == {"RFWSR": "RFAC", "RFWSRAC": "RFWAC"}.get(label[0])
    assert "RFWSR (derived)" in (tmp_path / "ev" / pipeline.TABLE_FILE).read_text()
    assert sorted(p.name for p in (tmp_path / "ev").iterdir()) == sorted(
        [pipeline.TABLE_FILE, pipeline.RESULTS_FILE, pipeline.TRAJECTORIES_FILE])


def evaluate_outputs(run: Path, tmp_path: Path) -> Path:
    """eval of ``run`` into a fresh folder (its outputs' folder)."""
    out = tmp_path / "reference-eval"
    if not out.exists():
        pipeline.evaluate_run_dir(run, out=out, figures=False)
    return out


@pytest.mark.integration
def test_derivation_refused_where_the_bonus_fired(trained, tmp_path):
    """A twin run whose training reached the target cannot stand in for the bonus-free variant."""
    run = _copy_run(trained, tmp_path, "RFAC,RFWAC")
    lines = (run / METRICS_FILE).read_text().splitlines(keepends=True)
    header = lines[0].strip().split(",")
    fields = lines[1].strip().split(",")
    fields[header.index("ended")] = "reached"
    (run / METRICS_FILE).write_text(lines[0] + ",".join(fields) + "\n" + "".join(lines[2:]))
    with pytest.raises(RunDirError, match=r"cannot derive RFWSR/seed0 .*bonus fired.*python train.py "
                                                   r"--preset smoke --rewards RFWSR --out \S+-RFWSR-seed0$"):
        pipeline.evaluate_run_dir(run, out=tmp_path / "ev", derive=["RFWSR"])
    # With a run directory of the same task that trained RFWSR/seed0, that run stands in (not derived).
    results = pipeline.evaluate_run_dir(run, out=tmp_path / "ev2", derive=["RFWSR", "RFWSRAC"], supplies=[trained],
                                        figures=False)
    got = {r["reward"]: r for r in results["runs"]}
    assert got["RFWSR"]["derived_from"] is None and got["RFWSRAC"]["derived_from"] == "RFWAC"
    full = {r["reward"]: r for r in json.loads((evaluate_outputs(trained, tmp_path) / pipeline.RESULTS_FILE)
                                                .read_text())["runs"]}
    assert got["RFWSR"]["final"] == full["RFWSR"]["final"]
    (tmp_path / "b").mkdir()
    only_rfac = _copy_run(trained, tmp_path / "b", "RFAC")
    with pytest.raises(RunDirError, match="no trained variant"):
        pipeline.evaluate_run_dir(only_rfac, out=tmp_path / "ev", derive=["RFWSRAC"])


def test_derivation_refused_for_runs_that_learned_from_demonstrations():
    """Demonstrations replayed under each variant's reward hold the bonus from the first update, so no twin
    stands in for another, for a run directory or a policy file."""
    from types import SimpleNamespace

    from jaxnav.experiment.config import parse_args
    from jaxnav.experiment.derive import derive_policy, derive_runs

    cfg = parse_args(["--preset", "smoke", "--rewards", "RFAC", "--demo-starts", "2", "--demo-batch", "4"])
    exp = SimpleNamespace(config=cfg, spec=SimpleNamespace(rewards=("RFAC",), seeds=(0,)))
    with pytest.raises(RunDirError, match=r"cannot derive RFWSR: the runs learned from demonstrations \(--demo"):
        derive_runs(exp, None, [], ["RFWSR"])
    twin = SimpleNamespace(meta={"reward": "RFAC", "seed": 0, "episodes_trained": 2, "training_command": "x"})
    with pytest.raises(RunDirError, match="cannot derive RFWSR: the runs learned from demonstrations"):
        derive_policy(twin, "RFWSR", [], cfg)


@pytest.mark.integration
def test_baseline_and_policy_export(trained, evaluated, tmp_path):
    """The controller's row is in results.json and table8.md; exported policies act as the trained actors."""
    import jaxnav

    out, proc, _ = evaluated
    results = json.loads((out / pipeline.RESULTS_FILE).read_text())
    base = results["baseline"]
    assert base["reward"] == evaluation.BASELINE_NAME and base["starts"]["n"] == STARTS
    assert "go-to-pose (classical baseline)" in (out / pipeline.TABLE_FILE).read_text()
    proc = run_main(cli.eval_main, str(trained), "--no-figures", "--out", str(tmp_path / "ev"), "--export-policies",
                    str(tmp_path / "pol"))
    assert proc.returncode == 0, proc.stderr
    exp, states = load_trained(trained)
    for i, (reward, seed) in enumerate(exp.spec.labels):
        policy = jaxnav.load_policy(tmp_path / "pol" / policy_file_name("smoke", reward, seed))
        assert policy.meta["training_command"] == "python train.py --preset smoke"
        np.testing.assert_array_equal(np.asarray(policy.params.reward_weights),
                                      np.asarray(exp.trainer.inputs.env_params.reward_weights[i]))
        obs, _ = policy.env.reset(jax.random.PRNGKey(0), policy.params)
        actor_params = jax.tree_util.tree_map(lambda x: x[i], states.learner.actor_params)
        mean, _ = exp.trainer.actor.apply(actor_params, obs)
        np.testing.assert_array_equal(np.asarray(policy.act(obs)), np.asarray(deterministic_action(mean)))


@pytest.mark.integration
def test_derive_policy_gives_the_trained_variants_policy_and_refuses_where_the_bonus_fired(trained, tmp_path, capsys):
    """experiments/derive_policy.py: RFWSR derived from an exported RFAC policy file is the trained RFWSR's
    policy (same actor, RFWSR's weights), and its card row is RFAC's, marked, with outcomes measured on
    it; refused, writing nothing: a twin whose bonus fired, a variant that is no bonus twin, metrics that
    miss or repeat an episode, metrics of another run, a file whose weights are not its variant's, and
    an existing file without --force."""
    import jaxnav
    from jaxnav.experiment.derive import derive_policy
    from jaxnav.experiment.metrics import read_metrics_csv

    script = load_experiment("derive_policy")
    pol = tmp_path / "pol"
    proc = run_main(cli.eval_main, str(trained), "--no-figures", "--out", str(tmp_path / "ev"), "--starts",
                    str(STARTS), "--export-policies", str(pol), "--export-runs", "RFAC/seed0,RFWSR/seed0")
    assert proc.returncode == 0, proc.stderr
    trained_rfwsr = jaxnav.load_policy(pol / "smoke-RFWSR-seed0.npz")
    (pol / "smoke-RFWSR-seed0.npz").rename(tmp_path / "trained-RFWSR.npz")
    twin_file = str(pol / "smoke-RFAC-seed0.npz")
    assert script.main([twin_file, "RFWSR", "--run", str(trained)]) == 0
    derived = jaxnav.load_policy(pol / "smoke-RFWSR-seed0.npz")
    assert derived.meta["reward"] == "RFWSR" and derived.meta["derived_from"] == "RFAC/seed0"
    np.testing.assert_array_equal(np.asarray(derived.params.reward_weights),
                                  np.asarray(trained_rfwsr.params.reward_weights))
    jax.tree_util.tree_map(np.testing.assert_array_equal, derived.actor_params, trained_rfwsr.actor_params)
    records = {r["file"]: r for r in json.loads((pol / "policies.json").read_text())}
    row = records["smoke-RFWSR-seed0.npz"]
    assert row["twin_file"] == "smoke-RFAC-seed0.npz" and row["reward"] == "RFWSR"
    assert row["starts"] == records["smoke-RFAC-seed0.npz"]["starts"]
    assert row["paper_start"] == records["smoke-RFAC-seed0.npz"]["paper_start"]
    assert "derived from `smoke-RFAC-seed0.npz`" in (pol / "README.md").read_text()

    twin = jaxnav.load_policy(twin_file)
    rows, config = read_metrics_csv(trained / METRICS_FILE), read_config(trained)
    fired = [dict(r, ended="reached") if (r["reward"], r["episode"]) == ("RFAC", 2) else r for r in rows]
    with pytest.raises(RunDirError, match="RFAC/seed0 reached the target in episode 2"):
        derive_policy(twin, "RFWSR", fired, config)
    with pytest.raises(RunDirError, match="differ in more than the accomplishment bonus"):
        derive_policy(twin, "RFWSRAC", rows, config)
    with pytest.raises(RunDirError, match="not that run's complete record"):
        derive_policy(twin, "RFWSR", [r for r in rows if r["episode"] != 1], config)
    repeated = [dict(r, episode=1) if (r["reward"], r["episode"]) == ("RFAC", 2) else r for r in rows]
    with pytest.raises(RunDirError, match="not that run's complete record"):
        derive_policy(twin, "RFWSR", repeated, config)
    with pytest.raises(RunDirError, match="the metrics are of another run"):
        derive_policy(twin, "RFWSR", rows, dataclasses.replace(config, theta_error="wrapped"))
    relabelled = dataclasses.replace(twin, meta=dict(twin.meta, reward="RFWAC"))
    with pytest.raises(RunDirError, match="its reward weights are not that variant's"):
        derive_policy(relabelled, "RFWSRAC", rows, config)
    before = {p.name: p.read_bytes() for p in pol.iterdir()}
    for argv, why in (([twin_file, "RFWSRAC", "--run", str(trained)], "accomplishment bonus"),
                      ([twin_file, "RFWSR", "--run", str(trained)], "pass --force")):
        with pytest.raises(SystemExit) as refused:
            script.main(argv)
        assert refused.value.code == 2 and why in capsys.readouterr().err
        assert {p.name: p.read_bytes() for p in pol.iterdir()} == before
    assert script.main([twin_file, "RFWSR", "--run", str(trained), "--force"]) == 0


@pytest.mark.integration
def test_publish_run_copies_the_small_outputs_only(trained, evaluated, tmp_path):
    """experiments/publish_run.py: a finished run's config, metrics and summary, and its evaluation's
    tables, trajectories and figures (no checkpoint, no GIF); an unfinished run is refused."""
    module = load_experiment("publish_run")
    out, _, _ = evaluated
    dest = tmp_path / "docs" / "smoke"
    dest.mkdir(parents=True)
    (dest / "stale.txt").write_text("from an older run")
    written = module.publish(trained, dest, out)
    names = sorted(p.name for p in dest.iterdir())
    assert names == sorted(p.name for p in written)
    assert {CONFIG_FILE, METRICS_FILE, "summary.json", pipeline.TABLE_FILE, pipeline.RESULTS_FILE} <= set(names)
    assert CHECKPOINT_FILE not in names and pipeline.GIF_FILE not in names and "stale.txt" not in names
    assert (dest / METRICS_FILE).read_bytes() == (trained / METRICS_FILE).read_bytes()
    run = _copy(trained, tmp_path)
    (run / "summary.json").unlink()
    with pytest.raises(ValueError, match="not finished"):
        module.publish(run, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert module.publish(run, tmp_path / "x", unfinished=True)
    with pytest.raises(ValueError, match="publishing replaces it whole"):
        module.publish(run, tmp_path, unfinished=True)  # the destination holds the run itself
    assert (run / CHECKPOINT_FILE).exists()


def _published_subset(results: dict, rows: list[dict], config: dict, rewards, seeds=None):
    """A published evaluation restricted to ``rewards`` (and ``seeds``): what publish_run keeps of an eval of
    just those runs."""
    keep = lambda r: r["reward"] in rewards and (seeds is None or r["seed"] in seeds)  # noqa: E731
    starts = dict(results["starts"], runs=[r for r in results["starts"]["runs"] if keep(r)])
    sub = dict(results, runs=[r for r in results["runs"] if keep(r)], starts=starts,
               config=dict(results["config"], rewards=list(rewards)))
    return load_experiment("combine_published").Published(sub, [r for r in rows if keep(r)], config)


@pytest.mark.integration
def test_combine_published_derives_from_published_folders_as_eval_derive_does(trained, evaluated, tmp_path):
    """experiments/combine_published.py, from results.json, metrics.csv and config.json alone: RFWSR and
    RFWSRAC derived from RFAC and RFWAC reproduce the trained runs' evaluation and statistics; a run whose
    twin's bonus fired is refused with the command that trains it, or taken from a --with folder; folders of
    another task, or holding the same run, are refused; a derived evaluation episode that reaches the target
    earns the variant's bonus, not the twin's."""
    from jaxnav.experiment.metrics import read_metrics_csv

    script = load_experiment("combine_published")
    out, proc, _ = evaluated
    assert proc.returncode == 0, proc.stderr
    full = json.loads((out / pipeline.RESULTS_FILE).read_text())
    rows = read_metrics_csv(trained / METRICS_FILE)
    config = read_config(trained)
    base = _published_subset(full, rows, config, ("RFAC", "RFWAC"))
    merged, merged_rows = script.combine(base, ["RFWSR", "RFWSRAC"])
    by_label = lambda runs: {(r["reward"], r["seed"]): r for r in runs}  # noqa: E731
    want, got = by_label(full["runs"]), by_label(merged["runs"])
    assert list(got) == list(want)  # variant-major, as eval.py orders them
    for label, row in got.items():
        assert row["final"] == want[label]["final"] and row["return"] == want[label]["return"], label
        assert row["derived_from"] == {"RFWSR": "RFAC", "RFWSRAC": "RFWAC"}.get(label[0])
    for variant in VARIANTS:
        assert (merged["variants"][variant]["average_error_percent"]
                == full["variants"][variant]["average_error_percent"])
        assert merged["starts"]["variants"][variant] == full["starts"]["variants"][variant]
        assert merged["training"][variant] == full["training"][variant]
    assert len(merged_rows) == len(rows)
    written = script.write(merged, merged_rows, tmp_path / "all")
    assert {p.name for p in written} == {pipeline.RESULTS_FILE, pipeline.TABLE_FILE, pipeline.FIGURE_FILES["fig9"],
                                         pipeline.FIGURE_FILES["fig10"], pipeline.FIGURE_FILES["success"]}
    assert "RFWSR (derived)" in (tmp_path / "all" / pipeline.TABLE_FILE).read_text()

    fired = script.Published(base.results, [dict(r, ended="reached") if (r["reward"], r["episode"]) == ("RFAC", 1)
                                            else r for r in base.rows], config)
    with pytest.raises(script.RunDirError, match=r"RFWSR/seed0 \(RFAC/seed0 reached the target in episode 1\).*"
                                                 r"python train.py --preset smoke --rewards RFWSR$"):
        script.combine(fired, ["RFWSR"])
    no_rows = script.Published(base.results, [r for r in base.rows if r["reward"] != "RFAC"], config)
    with pytest.raises(script.RunDirError, match="RFAC/seed0 has 0 metrics rows for 3 episodes"):
        script.combine(no_rows, ["RFWSR"])  # not knowing whether the bonus fired is no licence to derive
    assert script.combine(base, ["RFAC"])[0]["runs"] == base.results["runs"]  # a trained variant is not derived
    supply = _published_subset(full, rows, config, ("RFWSR",))
    merged, _ = script.combine(fired, ["RFWSR", "RFWSRAC"], [supply], ["supply"])
    got = by_label(merged["runs"])
    assert got[("RFWSR", 0)]["derived_from"] is None and got[("RFWSRAC", 0)]["derived_from"] == "RFWAC"
    assert got[("RFWSR", 0)]["final"] == want[("RFWSR", 0)]["final"]
    for changed in ({"theta_error": "wrapped"}, {"max_steps": 7}):
        other_task = script.Published(supply.results, supply.rows, dataclasses.replace(config, **changed))
        with pytest.raises(script.RunDirError, match=f"supply: not the same task.*{next(iter(changed))}"):
            script.combine(fired, ["RFWSR"], [other_task], ["supply"])
    with pytest.raises(script.RunDirError, match="both hold RFAC/seed0"):
        script.combine(base, [], [base], ["again"])

    reaching = script.Published(dict(base.results, runs=[dict(r, reached=True) if r["reward"] == "RFAC" else r
                                                         for r in base.results["runs"]]), base.rows, config)
    merged, _ = script.combine(reaching, ["RFWSR"])
    assert by_label(merged["runs"])[("RFWSR", 0)]["return"] == pytest.approx(want[("RFAC", 0)]["return"] - 2000)


def test_combine_published_joins_the_seeds_of_several_folders(tmp_path):
    """Seeds published in separate folders merge into one table with statistics over all of them; the
    command line writes it, and refuses a folder that is not a published run."""
    script = load_experiment("combine_published")
    folder = Path(__file__).resolve().parents[1] / "docs" / "results" / "faithful" / "parts" / "RFAC-RFWAC"
    full = script.load_published(folder)
    parts = [_published_subset(full.results, full.rows, full.config, ("RFAC", "RFWAC"), seeds)
             for seeds in ((0, 1, 2), (3, 4))]
    merged, rows = script.combine(parts[0], [], [parts[1]], ["seeds 3-4"])
    assert ([(r["reward"], r["seed"]) for r in merged["runs"]]
            == [(r["reward"], r["seed"]) for r in full.results["runs"]])
    assert merged["variants"] == full.results["variants"] and merged["training"] == full.results["training"]
    assert merged["starts"]["variants"] == full.results["starts"]["variants"]
    assert len(rows) == len(full.rows)
    assert script.main([str(folder), "--derive", "RFWSR", "--out", str(tmp_path / "x")]) == 2  # seeds 3, 4 fired
    assert script.main([str(folder), "--out", str(tmp_path / "y")]) == 0
    assert json.loads((tmp_path / "y" / pipeline.RESULTS_FILE).read_text())["variants"] == full.results["variants"]
    assert script.main([str(tmp_path), "--out", str(tmp_path / "z")]) == 2
