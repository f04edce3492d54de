"""The scripts in experiments/ behind the remedy's numbers (remedy_screen, driving_direction, training_status,
start_failures, approach, loiter_vs_reach, start_split, planner_ceiling, heading_ranges): their rows by hand and
their command lines."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav import maps
from jaxnav.experiment.study import STUDY_REWARDS
from tests.shared_files import EXPERIMENTS, load_experiment

PI = math.pi
TARGET_THETA = 3 * PI / 2


@pytest.mark.integration
def test_remedy_screen_trains_resumes_and_reports(tmp_path, jax_cache_env, capsys):
    """experiments/remedy_screen.py: one episode of one run (the script, in a subprocess), then --resume on the
    finished screen only reports, with the same deterministic outcomes; a resume with other runs and an
    unknown reward are refused (in this process, which loads the subprocess's programs from the cache)."""
    env = dict(os.environ, **jax_cache_env)
    script = EXPERIMENTS / "remedy_screen.py"
    args = ["--out", str(tmp_path / "s"), "--episodes", "1", "--rewards", "POTENTIAL", "--probs", "0.5",
            "--seeds", "0", "--starts", "2"]
    first = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=600,
                           env=env)
    assert first.returncode == 0, first.stderr[-2000:]
    assert (tmp_path / "s" / "metrics.csv").read_text().count("\n") == 2  # header + one episode
    report = [line for line in first.stdout.splitlines() if "deterministic: paper start ->" in line]
    assert len(report) == 1 and "2 random starts" in report[0]
    screen = load_experiment("remedy_screen")
    assert screen.main([*args, "--resume"]) == 0
    assert [line for line in capsys.readouterr().out.splitlines() if "deterministic" in line] == report
    with pytest.raises(SystemExit) as other:
        screen.main([*args, "--resume", "--variants", "POTENTIAL:0.5:0"])
    assert other.value.code == 2 and "was trained with the runs" in capsys.readouterr().err
    with pytest.raises(SystemExit) as refused:
        screen.main([*args[:-10], "--out", str(tmp_path / "t"), "--rewards", "NOPE"])
    assert refused.value.code == 2 and "unknown reward variant" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def test_driving_direction_rows_by_hand():
    """experiments/driving_direction.py: the mean early v, the heading on first entering 2 m of the
    target and the unwrapped turn left there, from an eval.py trajectories record."""
    module = load_experiment("driving_direction")
    poses = np.zeros((1, 4, 3))
    poses[0, :, 0] = [9.0, 7.5, 6.5, 5.2]  # 4 m, 2.5 m, 1.5 m, 0.2 m from the target along x
    poses[0, :, 1] = 5.0
    poses[0, :, 2] = [1.0, 0.9, 0.8, 4.6]
    record = {"labels": np.array(["RFAC/seed0"]), "steps": np.array([3]), "poses": poses,
              "actions": np.array([[[-1.0, 0.0], [-0.5, 0.0], [0.0, 3.8]]]), "done_reason": np.array([1])}
    (row,) = module.direction_rows(record, (5.0, 5.0, TARGET_THETA))
    assert row["policy"] == "RFAC/seed0" and row["ended"] == "reached"
    np.testing.assert_allclose(row["mean_v_early"], -0.5)
    np.testing.assert_allclose([row["heading_at_2m"], row["turn_left_at_2m"], row["final_heading"]],
                               [0.8, TARGET_THETA - 0.8, 4.6])
    assert "| RFAC/seed0 | -0.50 | 0.80 | +3.91 | 4.60 | reached |" in module.markdown([row])


def test_training_status_counts_target_endings_by_hand():
    """experiments/training_status.py: per run its episodes, target endings, the first one and those of
    the last 100 and their mean steps, and the env steps, from metrics rows alone."""
    module = load_experiment("training_status")
    ended = ["truncated"] * 3 + ["reached"] + ["collision"] * 100 + ["reached"]
    rows = [{"reward": "RFAC", "seed": 3, "episode": i + 1, "ended": e, "steps": 10 + (i == 104)}
            for i, e in enumerate(ended)]
    rows += [{"reward": "RFWAC", "seed": 0, "episode": 1, "ended": "truncated", "steps": 300}]
    status = module.status_rows(rows)
    assert status == [
        {"run": "RFAC/seed3", "episodes": 105, "reached": 2, "first": 4, "reached_last": 1, "steps_last": 10.01,
         "env_steps": 1051},
        {"run": "RFWAC/seed0", "episodes": 1, "reached": 0, "first": None, "reached_last": 0, "steps_last": 300.0,
         "env_steps": 300}]
    text = module.markdown(status)
    assert text.startswith("1,351 env steps, episodes 1-105")
    # After --workers a run is in metrics.csv and in its worker's file: counted once, from the fuller one.
    assert module.status_rows(module.latest_rows([rows, rows[:50], rows[-1:]])) == status
    assert "| RFAC/seed3 | 105 | 2 | 4 | 1 | 10.0 |" in text and "| RFWAC/seed0 | 1 | 0 | - | 0 | 300.0 |" in text


def test_start_failures_classifies_by_hand():
    """experiments/start_failures.py: a start behind wall A is blocked, one in the open is clear; an
    episode inside Table 4's tolerances but facing -pi/2 counts as 2pi off, one whose closest approach is
    over 2 m as never near; the controller gets its own row ('-' near-counts where it has no closest approach)."""
    script = load_experiment("start_failures")
    target = [5.0, 5.0, TARGET_THETA]
    poses = [[15.0, 21.0, -PI / 2], [8.0, 8.0, 0.0]]
    blocked = script.blocked_starts(maps.load("paper"), poses, target)
    assert blocked.tolist() == [True, False]
    assert script.outcome([5.1, 4.9, -PI / 2], "truncated", target) == "wrapped"
    assert script.outcome([5.1, 4.9, 1.0], "truncated", target) == "other"
    assert script.outcome([5.1, 4.9, TARGET_THETA], "reached", target) == "reached"
    assert script.outcome([5.1, 4.9, TARGET_THETA + 0.1], "truncated", target) == "other"  # not 2pi off
    assert script.outcome([8.0, 8.0, -PI / 2], "truncated", target) == "other"  # far from the target
    assert script.outcome([5.1, 5.6, -PI / 2], "truncated", target) == "other"  # outside the 0.5 m box
    assert script.outcome([5.1, 4.9, -PI / 2], "collision", target) == "other"
    run = {"reward": "RFAC", "final_per_start": [[5.0, 5.0, -PI / 2], [5.0, 5.0, TARGET_THETA]],
           "ended_per_start": ["truncated", "reached"], "closest_per_start": [0.1, 0.0]}
    far_run = dict(run, final_per_start=[[9, 9, 0], [9, 9, 0]], ended_per_start=["collision", "truncated"],
                   closest_per_start=[2.01, 1.99])
    baseline = {k: v for k, v in run.items() if k != "closest_per_start"}
    results = {"target": target, "starts": {"runs": [run, far_run]},
               "baseline": {"starts": dict(baseline, reward="go-to-pose")}}
    split = script.by_line(blocked)
    rows = script.failure_rows(results, split)
    assert [r["policy"] for r in rows] == ["RFAC", "go-to-pose (controller)"]
    assert rows[0]["line to the target blocked"] == {"n": 2, "reached": 0, "wrapped": 1, "far": 1}
    assert rows[0]["line clear"] == {"n": 2, "reached": 1, "wrapped": 0, "far": 0}
    assert rows[1]["line to the target blocked"]["far"] is None
    table = script.markdown(rows, split)
    assert "line to the target blocked (1 starts)" in table and "line clear (1 starts)" in table
    assert "| RFAC | 2 | 0/2 | 1 | 1 | 1/2 | 0 | 0 |" in table
    assert "| go-to-pose (controller) | 1 | 0/1 | 1 | - | 1/1 | 0 | - |" in table


def test_start_failures_splits_by_path_length():
    """experiments/start_failures.py: a start's path length is the field's obstacle-free length to the
    target: along an open line it is the distance, east of wall B it is longer than the straight line
    (round the wall's end); starts from 20 m on count as far."""
    script = load_experiment("start_failures")
    target = [5.0, 5.0, TARGET_THETA]
    poses = [[15.0, 5.0, 0.0], [21.0, 9.0, PI], [5.0, 24.5, 0.0]]
    lengths = script.path_lengths(maps.load("paper"), poses, target)
    assert lengths[0] == pytest.approx(10.0, abs=0.1)
    assert lengths[1] > math.hypot(16.0, 4.0) + 2.0  # wall B from (19, 5) to (19, 14) lies across the line
    assert lengths[2] == pytest.approx(19.5, abs=0.1)
    split = script.by_path(np.append(lengths, 20.0))
    assert list(split) == ["path to the target >= 20 m", "shorter"]
    assert split["path to the target >= 20 m"].tolist() == [False, True, False, True]


def test_approach_sorts_episodes_by_how_near_they_came_by_hand():
    """experiments/approach.py: reached, entered the 0.5 m box without reaching (ending there 2pi off the
    unwrapped target heading counted apart), within 2 m but not the box, never within 2 m (with the
    median closest approach, those that crashed and those that drove under 3 m counted apart); poses after
    an episode's end are ignored."""
    script = load_experiment("approach")
    target = np.array([5.0, 5.0, TARGET_THETA])
    def path(*poses):
        return np.array([list(p) for p in poses] + [[5.0, 5.0, 0.0]])  # the last pose lies past the end
    far = (9, 9, 0.0)
    out = {"poses": np.stack([path(far, (5.1, 5.0, 0)), path(far, (5.3, 5.4, TARGET_THETA - 2 * np.pi)),
                              path(far, (5.3, 5.4, 0.0)), path(far, (6.5, 5.0, 0)), path(far, (8.0, 5.0, 0)),
                              path((12, 5, 0), (10.0, 5.0, 0)), path((12, 5, 0), (10.0, 5.0, 0))]),
           "steps": np.array([1, 1, 1, 1, 1, 1, 0]),
           "ended": ["reached", "truncated", "truncated", "collision", "truncated", "off_map", "truncated"]}
    row = script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25)
    assert (row["reached"], row["box"], row["near"], row["far"]) == (1, 2, 1, 3)
    # Stalled: truncated after 0 m; not the one that drove 4.1 m, nor the off-map crash after 2 m.
    assert (row["wrapped"], row["stalled"]) == (1, 1)
    assert sorted(row["far_closest"]) == pytest.approx([3.0, 5.0, 7.0])
    assert row["ended_early"] == 1  # the off-map crash; the truncated ones ran out of time
    assert "| p | 7 | 1 | 2 (1) | 1 | 3 (5.0) | 1 | 1 |" in script.markdown([row])
    # Through the box facing the heading wrapped, but ending outside it: in the box, not ended 2pi off.
    wrapped = TARGET_THETA - 2 * np.pi
    through = {"poses": path(far, (5.1, 5.1, wrapped), (6.0, 6.0, wrapped))[None], "steps": np.array([2]),
               "ended": ["truncated"]}
    row = script.approach_row("q", through, target, tol_xy=0.5, tol_theta=0.25)
    assert (row["box"], row["wrapped"]) == (1, 0)


def test_approach_judges_longer_episodes_at_the_budget_by_hand():
    """approach.py with episodes run past the budget: one that reached the pose at step 4 of a 3-step budget
    counts as truncated where it stood at step 3 (in the box here, not reached) and is listed as late with
    its 4 steps; one that ended within the budget keeps its outcome; the late column appears only when the
    episodes ran longer than the budget."""
    script = load_experiment("approach")
    target = np.array([5.0, 5.0, TARGET_THETA])
    far = (9, 9, 0.0)
    box = (5.2, 5.2, 0.0)
    poses = np.stack([[far, far, box, box, (5.0, 5.0, TARGET_THETA)], [far, (5.0, 5.0, TARGET_THETA)] + [far] * 3])
    out = {"poses": poses, "steps": np.array([4, 1]), "ended": ["reached", "reached"]}
    row = script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25, budget=3)
    assert (row["reached"], row["box"], row["late"]) == (1, 1, [4])
    assert script.approach_row("p", out, target, tol_xy=0.5, tol_theta=0.25)["reached"] == 2
    assert script.markdown([row], budget=3, max_steps=10).splitlines()[2].endswith("| 1 (4) |")
    other = script.approach_row("q", {**out, "ended": ["truncated", "collision"]}, target, 0.5, 0.25, budget=3)
    assert script.together([row, other]) == 1 and script.together([other]) == 0
    assert script.paired(row, other) == ("p against the q: 1 against 0 of 2; 1 reached by the first alone, "
                                         "0 by the second alone (exact McNemar p = 1)")
    assert "after step" not in script.markdown([row], budget=3, max_steps=3)
    files = [Path("a/p.npz"), Path("b/p.npz"), Path("b/q.npz")]
    assert [script.label(f, files) for f in files] == ["a/p.npz", "b/p.npz", "q.npz"]


@pytest.mark.integration
def test_approach_main_on_a_committed_policy(capsys, tmp_path):
    """approach.py's command line on a committed policy file: one row per file and the controller's, whose
    four counts add up to the starts, and the same counts with longer episodes (and a figure) for the file
    and a copy, the copy paired with the first; a bad file is a one-line usage error."""
    from tests.shared_files import POLICIES

    script = load_experiment("approach")
    assert script.main([str(POLICIES / "RFAC-seed3.npz"), "--starts", "3"]) == 0
    rows = [line.split("|")[1:-1] for line in capsys.readouterr().out.splitlines()[2:4]]
    assert [r[0].strip() for r in rows] == ["RFAC-seed3.npz", "go-to-pose controller"]
    for r in rows:
        assert r[1].strip() == "3" and sum(int(c.split()[0]) for c in r[2:6]) == 3  # the four outcomes
    figure = tmp_path / "outcomes.png"
    shutil.copy(POLICIES / "RFAC-seed3.npz", tmp_path)
    assert script.main([str(POLICIES / "RFAC-seed3.npz"), str(tmp_path / "RFAC-seed3.npz"), "--starts", "3",
                        "--max-steps", "400", "--figure", str(figure)]) == 0
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = capsys.readouterr().out.splitlines()
    assert "reached after step 300, within 400" in lines[0]
    # Judged at the same budget.
    assert [line.split("|")[3] for line in lines[2:5]] == [rows[0][2], rows[0][2], rows[1][2]]
    assert lines[-1] == f"wrote {figure}"
    reached = rows[0][2].strip()
    assert lines[-2] == (f"{tmp_path.name}/RFAC-seed3.npz against the policies/RFAC-seed3.npz: {reached} against "
                         f"{reached} "
                         f"of 3; 0 reached by the first alone, 0 by the second alone (exact McNemar p = 1)")
    assert lines[-4].startswith(f"policies/RFAC-seed3.npz against the go-to-pose controller: {reached} against "
                                f"{rows[1][2].strip()} of 3; ")
    assert lines[-5].endswith("starts reached by at least one of the rows; "
                              f"{rows[0][2].strip()} by at least one of the policies")
    with pytest.raises(SystemExit):
        script.main([str(POLICIES / "README.md")])
    assert "README.md" in capsys.readouterr().err


@pytest.mark.integration
def test_loiter_vs_reach_scores_path_progress_too():
    """experiments/loiter_vs_reach.py gives its scripted episodes the path-distance field, so PATH is scored
    on its own term: from the paper start, where the line to the target is clear, the path progress of the
    controller's episode equals its straight-line progress (a params without the field would score 0)."""
    from jaxnav.controller import GoToPose

    script = load_experiment("loiter_vs_reach")
    comps, reason = script.components(GoToPose())
    total = dict(zip(jaxnav.REWARD_COMPONENTS, comps.sum(axis=0)))
    assert reason == "reached"
    assert total["path_progress"] == pytest.approx(total["progress"], abs=0.1) and total["progress"] > 13


def test_start_split_tells_the_paper_start_from_random_starts_by_the_return(tmp_path):
    """experiments/start_split.py: under POTENTIAL an episode's return is fixed by its start and end, so of
    three simulated episodes (the controller from the paper start, reaching the target; it from a random
    start, truncated; a collision from another) only the first is counted as from the paper start; the
    paper's rewards, whose terms depend on the whole path, are refused."""
    from jaxnav.controller import GoToPose
    from jaxnav.experiment.config import PRESETS, ExperimentConfig

    script = load_experiment("start_split")
    cfg = ExperimentConfig(**dict(PRESETS["shaped-frame"], seeds=(0,), out=str(tmp_path)))
    env, params = jaxnav.make("paper", reward=STUDY_REWARDS["POTENTIAL"], target_frame=True, min_linear_velocity=0.0)
    controller = GoToPose(min_linear_velocity=0.0, target_frame=True)

    step, reset_to = jax.jit(env.step_env), jax.jit(env.reset_to)

    def episode(start, steps, act=jax.jit(controller.act)):
        p = params.replace(start=jnp.asarray(start, jnp.float32))
        obs, state = reset_to(p.start, p)
        total, reason = 0.0, "truncated"
        for _ in range(steps):
            obs, state, reward, terminated, truncated, info = step(None, state, act(obs), p)
            total += float(reward)
            if terminated:
                reason = jaxnav.DONE_REASONS[int(info["done_reason"])]
                break
        return total, reason, np.asarray(state.pose)

    runs = [episode(params.start, 300), episode([20.0, 8.0, 0.5], 40), episode([12.0, 17.0, PI / 2], 40,
                                                                             lambda obs: jnp.array([1.0, 0.0]))]
    assert [r[1] for r in runs] == ["reached", "truncated", "collision"]
    header = ("reward,seed,episode,return,steps,ended,final_x,final_y,final_theta,critic_loss,actor_loss,alpha_loss,"
              "alpha")
    lines = [header] + [f"POTENTIAL,0,{i + 1},{ret:.4f},1,{ended},{x:.6f},{y:.6f},{t:.6f},nan,nan,nan,1"
                        for i, (ret, ended, (x, y, t)) in enumerate(runs)]
    (tmp_path / "metrics.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "config.json").write_text(cfg.to_json())
    rows = script.split(tmp_path, window=2)
    assert [(r["episodes"], r["paper"], r["random"]) for r in rows] == [((1, 2), (1, 1), (1, 0)),
                                                                        ((3, 3), (0, 0), (1, 0))]
    assert "| POTENTIAL/seed0 | 1-2 | 1/1 | 0/1 (0-79 %) |" in script.markdown(rows)
    with pytest.raises(ValueError, match="RFAC weighs avoid"):
        script.check_reward("RFAC")


@pytest.mark.integration
def test_planner_ceiling_and_heading_ranges_with_the_time_to_go_planner(capsys, tmp_path):
    """planner_ceiling.py and heading_ranges.py with a coarse time-to-go planner on three of eval.py's starts:
    the ceiling's JSON holds the value function's own estimate per start, each row's outcomes add up to the
    starts, the figure is written, and the planner's row in heading_ranges is named after it; a bad setting and
    a figure without a time-to-go planner are usage errors."""
    import json

    ceiling = load_experiment("planner_ceiling")
    out = tmp_path / "ceiling.json"
    figure = tmp_path / "ttg.png"
    assert ceiling.main(["--starts", "3", "--settings", "time-to-go:1x0.5", "--headings", "wrapped",
                         "--max-steps", "300", "--batch", "3", "--out", str(out), "--figure", str(figure)]) == 0
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run = json.loads(out.read_text())["runs"][0]
    assert run["label"] == "time-to-go planner on 1 m x 0.5 rad cells" and len(run["predicted_steps"]) == 3
    assert run["within_300"]["reached"] + sum(run["within_300"][c] for c in ceiling.CAUSES) == 3
    assert run["predicted_within_300"] == sum(v <= 300 for v in run["predicted_steps"])
    assert "| time-to-go planner on 1 m x 0.5 rad cells | wrapped |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        ceiling.main(["--settings", "ttg"])
    assert "SAMPLESxHORIZON" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        ceiling.main(["--settings", "8x4", "--figure", str(figure)])
    assert "--figure draws a time-to-go planner's value function" in capsys.readouterr().err

    ranges = load_experiment("heading_ranges")
    out = tmp_path / "ranges.json"
    assert ranges.main(["--starts", "3", "--planner-starts", "3", "--planner", "time-to-go:1x0.5", "--policies", "",
                        "--headings", "high", "--batch", "3", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    planner = [r for r in rows if r["kind"] == "planner"]
    assert [r["name"] for r in planner] == ["time-to-go planner on 1 m x 0.5 rad cells"]
    assert planner[0]["all"]["n"] == 3 and planner[0]["all"]["reached"] == sum(planner[0]["reached_per_start"])
    assert "| time-to-go planner on 1 m x 0.5 rad cells (knows the map) | remedy-seed0 |" in capsys.readouterr().out
