"""The published results (docs/results): every folder's numbers regenerate from its own data.

A folder holds what a training run and its evaluation leave (config.json, metrics.csv, summary.json,
results.json, table8.md); a configuration trained in several run directories keeps each in ``parts/`` and is
joined by experiments/combine_published.py. The checkpoints stay behind, so a policy's evaluation cannot be
rerun here; what the data determines is regenerated through the package's own functions and compared with
what is recorded: Table 8 and the report from results.json, the training outcomes and first target episodes
from metrics.csv, a joined folder from its parts, the random start poses from the sampler, and the
go-to-pose controller's episodes, which need no checkpoint.
"""

from __future__ import annotations

import json
import lzma
import math
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# The package's functions that write the published numbers, imported in one place.
from jaxnav.controller import GoToPose
from jaxnav.experiment.build import make_env
from jaxnav.experiment.config import parse_args, training_command
from jaxnav.experiment.derive import _same_task as same_task
from jaxnav.experiment.metrics import read_metrics_csv
from jaxnav.experiment.report import markdown_report
from jaxnav.experiment.results import starts_variants
from jaxnav.experiment.rundir import read_config
from jaxnav.experiment.stats import wilson_interval
from jaxnav.experiment.table8 import (PAPER_TABLE8, first_target_episodes, table8_row, training_outcomes,
                                      variant_statistics, within_tolerance)
from jaxnav.rollout import controller_policy, episodes_from, make_episode, random_starts_for
from tests.shared_files import load_experiment

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
README = RESULTS / "README.md"
DOCS_LIMIT = 10 * 10 ** 6  # bytes of tracked files under docs/
FIGURES_PER_FOLDER = 3


@dataclass(frozen=True)
class Published:
    """A published configuration: its folder, the parts it joins (none: trained in one directory) and the
    variants it derives from their bonus twins."""

    name: str
    parts: tuple[str, ...] = ()
    derive: tuple[str, ...] = ()

    @property
    def folder(self) -> Path:
        """Its folder under docs/results."""
        return RESULTS / self.name

    @property
    def trained(self) -> list[Path]:
        """The folders that hold a run directory's files: the parts, or the folder itself."""
        return [self.folder / "parts" / p for p in self.parts] or [self.folder]


SEEDS = tuple(f"seed{s}" for s in range(5))
PUBLISHED = (
    Published("paper"),
    Published("faithful", ("RFAC-RFWAC", "RFWSR-RFWSRAC-seed3", "RFWSR-RFWSRAC-seed4"), ("RFWSR", "RFWSRAC")),
    Published("choice-episode"),
    Published("choice-wrapped", ("seed0", "seed1")),
    Published("choice-empty", ("seed0", "seed1-RFAC", "seed1-RFWAC")),
    Published("remedy", SEEDS),
    Published("remedy-1000", SEEDS),
)
JOINED = [p for p in PUBLISHED if p.parts]
EVALUATED = [p for p in PUBLISHED if (p.folder / "results.json").is_file()]
TRAINED = [(p, d) for p in PUBLISHED for d in p.trained if (d / "metrics.csv").is_file()]
# Every results.json, a folder's and each of its parts'.
ALL_RESULTS = [p.folder for p in EVALUATED] + [d for p in JOINED for d in p.trained]


def _id(path: Path) -> str:
    return str(path.relative_to(RESULTS))


def _json(path: Path):
    return json.loads(path.read_text())


def _roundtrip(tree):
    """A value as results.json would hold it (tuples to lists, numpy scalars to floats)."""
    return json.loads(json.dumps(tree, allow_nan=True, default=float))


def _close(a, b, tol=1e-9) -> bool:
    """Equal trees, floats within ``tol`` (NaN equal to NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=tol, abs_tol=tol)
    return a == b


def test_the_folders_are_the_published_configurations_and_the_readme_lists_each():
    """docs/results holds the published folders and screens/ only; README.md has a row per folder."""
    screens = ["screens"] if SCREENS else []
    assert sorted(d.name for d in RESULTS.iterdir() if d.is_dir()) == sorted([p.name for p in PUBLISHED] + screens)
    listed = re.findall(r"^\| \[`([^`]+)/`\]\(([^)]+)\)", README.read_text(), re.M)
    assert [name for name, _ in listed] == [p.name for p in PUBLISHED]
    for name, link in listed:
        assert (RESULTS / link).is_file(), link
    for p in JOINED:
        assert sorted(d.name for d in (p.folder / "parts").iterdir()) == sorted(p.parts)


@pytest.mark.parametrize("published", JOINED, ids=lambda p: p.name)
def test_a_joined_folder_is_its_parts_combined(published):
    """combine_published.py on the parts gives the folder's results.json exactly, and its report table8.md."""
    script = load_experiment("combine_published")
    parts = [script.load_published(d) for d in published.trained]
    merged, rows = script.combine(parts[0], published.derive, parts[1:], [_id(d) for d in published.trained[1:]])
    assert _roundtrip(merged) == _json(published.folder / "results.json")
    results = _json(published.folder / "results.json")
    expected_runs = {(r, s) for r in results["config"]["rewards"] for s in results["config"]["seeds"]}
    assert {(r["reward"], int(r["seed"])) for r in rows} == expected_runs  # derived runs carry their twin's rows


@pytest.mark.parametrize("folder", [p.folder for p in EVALUATED], ids=_id)
def test_table8_is_the_report_of_results_json(folder):
    """table8.md is eval.py's report of the folder's results.json, character for character."""
    results = _json(folder / "results.json")
    assert markdown_report(results, results["config"]["dt"]) == (folder / "table8.md").read_text()


@pytest.mark.parametrize("folder", ALL_RESULTS, ids=_id)
def test_table8_rows_and_rates_regenerate_from_the_final_poses(folder):
    """Each run's Table 8 row (distance error, Eq. 17, Eq. 18) and tolerance test follow from its final pose;
    the per-variant statistics, the random-start rates and their Wilson intervals from the per-run records;
    the paper's columns are the package's copy of its Table 8."""
    results = _json(folder / "results.json")
    target, tol = results["target"], results["tolerance"]
    for run in [*results["runs"], results["baseline"]]:
        row = table8_row(target, run["final"])
        for key in ("distance_error", "error_percent", "average_error_percent"):
            assert _close(_roundtrip(row[key]), run[key]), (run["reward"], key)
        assert run["final_within_tolerance"] == within_tolerance(target, run["final"], tol["xy_m"], tol["theta_rad"])
    rewards = results["config"]["rewards"]
    for variant in rewards:
        runs = [r for r in results["runs"] if r["reward"] == variant]
        assert _close(_roundtrip(variant_statistics(runs)), results["variants"][variant]), variant
    assert results["paper_table8"] == _roundtrip(PAPER_TABLE8)
    starts = results.get("starts")
    if starts:
        for run in [*starts["runs"], results["baseline"]["starts"]]:
            assert run["reached"] == sum(run["reached_per_start"]) and run["n"] == len(starts["poses"])
            assert _close(run["success_interval"], wilson_interval(run["reached"], run["n"]))
        assert _close(_roundtrip(starts_variants(starts["runs"], rewards)), starts["variants"])


@pytest.mark.parametrize("published,folder", TRAINED, ids=lambda x: x.name if isinstance(x, Published) else _id(x))
def test_training_outcomes_regenerate_from_metrics(published, folder):
    """metrics.csv gives results.json's training outcomes (the last 100 episodes of each run), each run's
    first training episode on the target and its episode count; summary.json's env steps are its steps."""
    results, rows = _json(folder / "results.json"), read_metrics_csv(folder / "metrics.csv")
    tol = results["tolerance"]
    assert _close(_roundtrip(training_outcomes(rows, results["target"], tol["xy_m"], tol["theta_rad"])),
                  results["training"])
    first = first_target_episodes(rows)
    for run in results["runs"]:
        label = (run["reward"], int(run["seed"]))
        assert run["first_target_episode"] == first[label], label
        assert run["episodes_trained"] == sum(1 for r in rows if (r["reward"], int(r["seed"])) == label)
    summary = _json(folder / "summary.json")
    assert summary["env_steps"] == sum(int(r["steps"]) for r in rows)
    assert summary["runs"] == [f"{r['reward']}/seed{r['seed']}" for r in results["runs"]]


@pytest.mark.parametrize("published,folder", TRAINED, ids=lambda x: x.name if isinstance(x, Published) else _id(x))
def test_config_is_the_evaluated_task_and_the_readme_gives_its_command(published, folder):
    """results.json was evaluated on config.json's task; README.md names the run directory and gives the
    training command that train.py derives from the config, and the run directory is relative."""
    cfg, results = read_config(folder), _json(folder / "results.json")
    for key, value in results["config"].items():
        assert _roundtrip(getattr(cfg, key)) == value, key
    assert not Path(results["run_dir"]).is_absolute() and not Path(cfg.out).is_absolute()
    rows = [line for line in README.read_text().splitlines() if line.startswith(f"| `{results['run_dir']}` |")]
    assert len(rows) == 1, results["run_dir"]
    assert f"`{_id(folder)}/`" in rows[0] and f"`{training_command(cfg)}`" in rows[0]


def test_the_paper_folder_is_the_paper_preset_and_its_table_regenerates():
    """paper/ trained the paper preset's task; each Table 8 row of table8.md follows from its final pose, and
    its paper columns are the package's copy of the paper's Table 8."""
    cfg = read_config(RESULTS / "paper")
    assert same_task(cfg, parse_args(["--seeds", "1"])) == []
    cells, variant = {}, None
    for line in (RESULTS / "paper" / "table8.md").read_text().splitlines():
        m = re.match(r"^\| (RFAC|RFWAC|RFWSR|RFWSRAC)? *\| (x|y|theta) \| (.*) \|$", line)
        if m:
            variant = m.group(1) or variant
            cells.setdefault(variant, []).append([c.strip() for c in m.group(3).split("|")])
    assert sorted(cells) == sorted(cfg.rewards)
    for variant, axes in cells.items():
        final = [float(a[0]) for a in axes]
        row, paper = table8_row((5.0, 5.0, 3 * math.pi / 2), final), PAPER_TABLE8[variant]
        for axis, cols in enumerate(axes):
            assert float(cols[1]) == pytest.approx(paper["final"][axis])
            assert float(cols[2]) == pytest.approx(row["distance_error"][axis], abs=0.006)
            assert float(cols[4]) == pytest.approx(row["error_percent"][axis], abs=0.15)
        assert float(axes[0][6]) == pytest.approx(row["average_error_percent"], abs=0.1)
        assert float(axes[0][7]) == pytest.approx(paper["average_error_percent"])


def test_the_remedys_first_1000_episodes_are_its_1000_episode_runs():
    """Each seed's 1000-episode run (remedy-1000) is the first 1000 episodes of its 3000-episode run, row
    for row: a run's first episodes do not depend on how many follow."""
    for seed in SEEDS:
        short = (RESULTS / "remedy-1000" / "parts" / seed / "metrics.csv").read_text().splitlines()
        long = (RESULTS / "remedy" / "parts" / seed / "metrics.csv").read_text().splitlines()
        assert len(short) == 1001 and len(long) == 3001 and long[:1001] == short, seed


@pytest.mark.parametrize("published", [p for p in PUBLISHED if p.name.startswith("remedy")], ids=lambda p: p.name)
def test_the_remedys_runs_are_the_remedy_presets_task(published):
    """Each published run of the remedy, whatever preset it was created from and however it was extended
    (train.py --extend), is the task of ``--preset remedy`` for its seed and episodes, so the commands in
    README.md retrain it and combine_published.py joins its seeds."""
    for folder in published.trained:
        cfg = read_config(folder)
        preset = parse_args(["--preset", "remedy", "--seeds", f"{cfg.seeds[0]},", "--run-group", "1",
                             "--episodes", str(cfg.episodes)])
        assert len(cfg.seeds) == 1 and same_task(cfg, preset) == [], _id(folder)


@pytest.mark.parametrize("published", EVALUATED, ids=lambda p: p.name)
def test_the_random_starts_regenerate_from_the_sampler(published):
    """The recorded random start poses are the sampler's for the recorded count, seed and margin."""
    results = _json(published.folder / "results.json")
    starts = results["starts"]
    _, params = make_env(read_config(published.trained[0]))
    poses = random_starts_for(params, starts["n"], seed=starts["seed"], margin=starts["margin"])
    np.testing.assert_allclose(poses, starts["poses"], atol=1e-6)


@pytest.mark.parametrize("name", ["faithful", "choice-empty", "remedy"])
@pytest.mark.integration
def test_the_controllers_recorded_episodes_regenerate(name):
    """The go-to-pose controller needs no checkpoint: rerun on the folder's robot and map, it ends its
    episode from the paper start and those from the random starts as recorded (a step or a borderline
    start may differ on another CPU's floating point)."""
    published = next(p for p in PUBLISHED if p.name == name)
    results = _json(published.folder / "results.json")
    env, params = make_env(read_config(published.trained[0]))
    act = controller_policy(GoToPose.for_env(env, params))
    baseline = results["baseline"]
    out = jax.device_get(jax.jit(make_episode(env, act, int(params.max_steps), record=False))(None, params,
                                                                                               params.start))
    np.testing.assert_allclose(np.asarray(out["final_pose"]), baseline["final"], atol=2e-3)
    poses = jnp.asarray(results["starts"]["poses"], jnp.float32)
    starts = episodes_from(env, act, None, params, poses)
    reached = [e == "reached" for e in starts["ended"]]
    assert sum(a != b for a, b in zip(reached, baseline["starts"]["reached_per_start"])) <= 1


@pytest.mark.parametrize("published,folder", [(p, d) for p, d in TRAINED if (d / "trajectories.npz").is_file()],
                         ids=lambda x: x.name if isinstance(x, Published) else _id(x))
def test_trajectories_end_where_results_json_says(published, folder):
    """trajectories.npz (read by experiments/driving_direction.py) is the evaluation episodes of results.json."""
    results = _json(folder / "results.json")
    with np.load(folder / "trajectories.npz") as record:
        labels = [str(x) for x in record["labels"]]
        assert labels == [f"{r['reward']}/seed{r['seed']}" for r in results["runs"]]
        for i, run in enumerate(results["runs"]):
            steps = int(record["steps"][i])
            assert steps == run["steps"]
            np.testing.assert_allclose(record["poses"][i, steps], run["final"], atol=1e-5)


@pytest.mark.integration
def test_the_folders_stay_slim():
    """Published folders hold data files and at most three figures each; tracked docs stay under 10 MB."""
    data = {"config.json", "metrics.csv", "summary.json", "results.json", "table8.md", "trajectories.npz"}
    for p in PUBLISHED:
        files = [f for f in p.folder.rglob("*") if f.is_file()]
        figures = [f for f in files if f.suffix in (".png", ".gif")]
        assert len(figures) <= FIGURES_PER_FOLDER, p.name
        assert all(f.name in data or f in figures or f.suffix == ".md" for f in files), p.name
    tracked = subprocess.run(["git", "ls-files", "-z", "docs"], cwd=REPO, capture_output=True, check=True).stdout
    sizes = [(REPO / name).stat().st_size for name in tracked.decode().split("\0") if (REPO / name).is_file()]
    assert sum(sizes) <= DOCS_LIMIT


# The screens are in the repository, not in the sdist (its size limit): from an unpacked sdist there are none.
SCREENS = sorted(d for d in (RESULTS / "screens").iterdir() if d.is_dir()) if (RESULTS / "screens").is_dir() else []


@pytest.mark.parametrize("screen", SCREENS, ids=lambda d: d.name)
def test_a_screen_keeps_its_config_and_metrics_only(screen, tmp_path):
    """A screen keeps config.json and metrics.csv.xz, no figures; the metrics decompress into metrics rows
    of the runs its config names; README.md names it."""
    files = sorted(f.name for f in screen.iterdir())
    assert set(files) <= {"config.json", "metrics.csv.xz"} and files, screen.name
    assert f"`{screen.name}`" in README.read_text()
    if "metrics.csv.xz" in files:
        (tmp_path / "metrics.csv").write_bytes(lzma.decompress((screen / "metrics.csv.xz").read_bytes()))
        rows = read_metrics_csv(tmp_path / "metrics.csv")
        assert rows and all(r["episode"] >= 1 for r in rows)
        if "config.json" in files:
            cfg = read_config(screen)
            assert {(r["reward"], int(r["seed"])) for r in rows} <= {(w, s) for w in cfg.rewards for s in cfg.seeds}


@pytest.mark.slow
@pytest.mark.integration
def test_loiter_vs_reach_regenerates():
    """paper/loiter-vs-reach.md is experiments/loiter_vs_reach.py's output."""
    script = load_experiment("loiter_vs_reach")
    recorded = (RESULTS / "paper" / "loiter-vs-reach.md").read_text()
    printed = subprocess.run([sys.executable, str(Path(script.__file__))], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout
    assert printed == recorded
