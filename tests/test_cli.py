"""What a stranger meets: the command lines, their refusals, resume from config.json, packaging and input checks."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.experiment import cli, pipeline
from jaxnav.experiment.rundir import CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE
from jaxnav.experiment.tb_logger import TensorBoardLogger
from jaxnav.sac import checkpoint

REPO = Path(__file__).resolve().parents[1]


def _train(*args: str) -> int:
    """train.py --preset smoke in this process; its exit code, whether returned or raised by argparse."""
    try:
        return cli.train_main(["--preset", "smoke", "--no-progress", "--no-evaluate", *args])
    except SystemExit as stop:
        return stop.code


# The trainings here are of two shapes only, FINISHED and EXTENDED episodes of the smoke preset's four runs (the
# compiled chunk depends on the episode count and the runs through its arrays' shapes), so each is compiled
# once in this process and loaded from the compilation cache by every later training of that shape.
FINISHED, EXTENDED = 2, 3


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished two-episode smoke run, trained in this process."""
    run = tmp_path_factory.mktemp("cli") / "run"
    assert _train("--episodes", str(FINISHED), "--out", str(run)) == 0
    return run


@pytest.mark.parametrize("flags, message", [
    (["--batch-size", "0"], "--batch-size must be at least 1"),
    (["--checkpoint-every", "0"], "--checkpoint-every must be at least 1, got 0"),
    (["--checkpoint-every", "-3"], "--checkpoint-every must be at least 1, got -3"),
    (["--chunk-steps", "0"], "--chunk-steps must be at least 1"),
    (["--buffer-size", "0"], "--buffer-size must be at least 1"),
    (["--max-minibatches", "0"], "--max-minibatches must be at least 1"),
    (["--gamma", "1.5"], "--gamma must be a number in [0, 1] (default 0.99), got 1.5"),
    (["--actor-lr", "-1"], "--actor-lr must be a number > 0 (default 0.001), got -1.0"),
    (["--tau", "0"], "--tau must be a number in (0, 1] (default 0.001), got 0.0"),
    (["--map", "/nope.yaml"], "not found"),
    (["--dt", "0"], "dt must be > 0"),
    (["--max-steps", "0"], "--max-steps must be at least 1"),
    (["--rewards", "RFAC,RFAC"], "RFAC more than once"),
    (["--random-start-prob", "2"], "random-start-prob must be in [0, 1]"),
    (["--seeds", "0"], "--seeds must be at least 1"),
    (["--seeds", "a,b"], "--seeds must be a count or a comma list"),
    (["--start", "1,2"], "--start must be x,y,theta"),
    (["--hidden", "32,0"], "--hidden must be positive integers"),
    (["--rewards", "RFAC,NOPE"], "unknown reward variant(s) ['NOPE']"),
    (["--demo-starts", "10"], "--demo-starts and --demo-batch go together (both 0: no demonstrations), got 10 and 0"),
    (["--demo-batch", "4"], "--demo-starts and --demo-batch go together"),
    (["--demo-starts", "-1"], "--demo-starts must be an integer >= 0, got -1"),
    (["--demo-starts", "2", "--demo-batch", "16"], "demo_batch must be in [0, batch_size - 1] = [0, 15]"),
])
def test_a_refused_configuration_creates_nothing(tmp_path, capsys, flags, message):
    """Every refusal comes before the run directory is made, so the corrected command just works."""
    run = tmp_path / "run"
    assert _train("--out", str(run), *flags) == 2
    assert message in capsys.readouterr().err
    assert not run.exists()


def test_extend_without_episodes_is_refused(tmp_path, capsys):
    """--extend RUN without --episodes is one line naming --episodes N and RUN's count, not the preset's count."""
    from jaxnav.experiment.config import parse_args

    source = tmp_path / "source"
    source.mkdir()
    (source / CONFIG_FILE).write_text(parse_args(["--preset", "smoke", "--episodes", "2"]).to_json())
    assert _train("--extend", str(source), "--out", str(tmp_path / "longer")) == 2
    err = capsys.readouterr().err
    assert "needs --episodes N" in err and "above its 2" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "longer").exists()


def test_workers_above_the_usable_cores_need_oversubscribe(tmp_path, capsys, monkeypatch):
    """--workers N above the usable cores is refused on a CPU, naming their count; --oversubscribe allows it."""
    from jaxnav.experiment import config

    monkeypatch.setattr(config, "usable_cores", lambda: [0])
    run = tmp_path / "run"
    assert _train("--out", str(run), "--workers", "2") == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]  # below argparse's usage
    assert len(errors) == 1 and "more than the 1 usable core here" in errors[0] and "--oversubscribe" in errors[0]
    assert not run.exists()
    cfg = config.parse_args(["--preset", "smoke", "--workers", "2", "--oversubscribe"])
    assert cfg.oversubscribe and config.parse_args(["--preset", "smoke", "--workers", "auto"]).workers == "auto"
    assert "oversubscribe" in config.FINGERPRINT_FREE and "oversubscribe" in config.RESUME_TAKES


def test_a_newer_policy_format_is_named(tmp_path):
    """A policy file of a newer jaxnav-policy/N is one line naming that version, not 'not a policy file'."""
    from jaxnav.policy import PolicyError, load_policy, resolve_policy

    with np.load(resolve_policy("remedy")) as arrays:
        files = {k: arrays[k] for k in arrays.files}
    header = json.loads(bytes(files["__header__"]).decode())
    files["__header__"] = np.frombuffer(json.dumps(dict(header, format="jaxnav-policy/2")).encode(), np.uint8)
    np.savez(tmp_path / "newer.npz", **files)
    with pytest.raises(PolicyError) as refused:
        load_policy(tmp_path / "newer.npz")
    message = str(refused.value)
    assert "format jaxnav-policy/2 is newer" in message and "newer jaxnav" in message
    assert len(message.splitlines()) == 1


def test_summary_lists_every_commit_in_order(tmp_path, monkeypatch):
    """summary.json's commits: those of the summary it replaces (one written before the list: its last commit),
    then the run's, then this one's, each once and in order; the existing keys stay."""
    from jaxnav.experiment import summary

    monkeypatch.setattr(summary, "code_version", lambda: "ccc")
    (tmp_path / "summary.json").write_text(json.dumps({"jaxnav_commit": "aaa", "commits_note": "no list yet"}))
    record = summary.write_summary(tmp_path, summary.summary_record([("RFAC", 0)], [1], 10, 1.0, 0.5, 1, 10, 1.0,
                                                                    ["aaa", "bbb", "ccc"]))
    assert record["commits"] == ["aaa", "bbb", "ccc"] and record["jaxnav_commit"] == "ccc"
    assert {"runs", "episodes_done", "env_steps", "wall_seconds", "this_session", "jax_version"} <= set(record)
    monkeypatch.setattr(summary, "code_version", lambda: "ddd")
    summary.write_summary(tmp_path, summary.summary_record([("RFAC", 0)], [2], 20, 2.0, 0.5, 1, 10, 1.0, ["bbb"]))
    assert json.loads((tmp_path / "summary.json").read_text())["commits"] == ["aaa", "bbb", "ccc", "ddd"]


@pytest.mark.integration
def test_a_run_trained_under_two_commits_lists_both(tmp_path, monkeypatch):
    """A run continued under another commit (here --extend, which resumes) lists both in summary.json and in
    its checkpoint, the source's first."""
    from jaxnav.experiment import summary, training

    source, longer = tmp_path / "source", tmp_path / "longer"
    for commit, args in (("aaa", ["--episodes", str(FINISHED), "--out", str(source)]),
                         ("bbb", ["--extend", str(source), "--episodes", str(EXTENDED), "--out", str(longer)])):
        monkeypatch.setattr(summary, "code_version", lambda commit=commit: commit)
        monkeypatch.setattr(training, "code_version", lambda commit=commit: commit)
        assert _train(*args) == 0
    assert json.loads((source / "summary.json").read_text())["commits"] == ["aaa"]
    assert json.loads((longer / "summary.json").read_text())["commits"] == ["aaa", "bbb"]
    assert checkpoint.read_meta(longer / CHECKPOINT_FILE)["commits"] == ["aaa", "bbb"]


def test_out_pointing_at_a_file_is_one_line(tmp_path, capsys):
    """--out naming a file is refused with exit 2 and one line, for train and eval."""
    target = tmp_path / "a-file"
    target.write_text("x")
    assert _train("--out", str(target)) == 2
    err = capsys.readouterr().err.strip()
    assert "is a file" in err and len(err.splitlines()) == 1


def _unwritable(tmp_path: Path, kind: str) -> Path:
    """An output folder no command can make: below a regular file, or in a read-only folder."""
    if kind == "below a file":
        (tmp_path / "a-file").write_text("x")
        return tmp_path / "a-file" / "out"
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    if os.access(locked, os.W_OK):
        pytest.skip("this user writes into read-only folders (root)")
    return locked / "out"


def _explode(*args, **kwargs):
    raise AssertionError("computed before the output folders were checked")


@pytest.mark.parametrize("kind", ["below a file", "read-only folder"])
@pytest.mark.parametrize("command", ["train", "extend", "eval", "export"])
def test_every_command_checks_its_output_folders_before_computing(tmp_path, capsys, monkeypatch, command, kind):
    """train, extend, eval and export refuse an output folder they cannot make before they build or load
    anything: exit 2, one line naming the folder and its flag, and no new file anywhere."""
    from jaxnav.experiment import config, extend, training

    bad = _unwritable(tmp_path, kind)
    source = tmp_path / "source"  # for extend: only read, and not even that far
    source.mkdir()
    (source / CONFIG_FILE).write_text(config.parse_args(["--preset", "smoke", "--episodes", "2"]).to_json())
    for module, name in ((training, "build"), (extend, "build"), (pipeline, "load_run_dir")):
        monkeypatch.setattr(module, name, _explode)
    before = sorted(tmp_path.rglob("*"))
    code = {"train": lambda: _train("--out", str(bad)),
            "extend": lambda: _train("--extend", str(source), "--episodes", "3", "--out", str(bad)),
            "eval": lambda: cli.eval_main([str(source), "--out", str(bad)]),
            "export": lambda: cli.eval_main([str(source), "--out", str(tmp_path / "ev"), "--export-policies",
                                             str(bad)])}[command]()
    assert code == 2
    err = capsys.readouterr().err.strip()
    flag = "--export-policies" if command == "export" else "--out"
    prog = "eval.py" if command in ("eval", "export") else "train.py"
    assert err.startswith(f"{prog}: error: {bad}: {flag} cannot be made (") and len(err.splitlines()) == 1, err
    assert sorted(tmp_path.rglob("*")) == before


@pytest.mark.integration
def test_a_failed_export_leaves_no_new_file(finished, tmp_path, capsys, monkeypatch):
    """A disk that fills while the policies are written: exit 2, one line, and neither --out nor the
    export folder holds a new file or a changed one (eval's outputs wait for the export)."""
    from jaxnav.experiment import export

    pol = tmp_path / "pol"
    pol.mkdir()
    (pol / "README.md").write_text("# Our policies\n")
    saved = []

    def save_then_fill(path, *args, **kwargs):
        """The first policy file is written, then the disk is full."""
        if saved:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        saved.append(path)
        return real_save(path, *args, **kwargs)

    real_save = export.save_policy
    monkeypatch.setattr(export, "save_policy", save_then_fill)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    assert cli.eval_main([str(finished), "--out", str(tmp_path / "ev"), "--export-policies", str(pol)]) == 2
    assert saved and {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    assert not (tmp_path / "ev").exists() and sorted(pol.iterdir()) == [pol / "README.md"]
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and "no file was written" in err and len(err.splitlines()) == 1, err


@pytest.mark.integration
def test_a_failed_extend_takes_its_new_directory_back(finished, tmp_path, capsys, monkeypatch):
    """An --extend whose checkpoint cannot be written removes the directory it made (a half-made one would
    read as a run to resume) and says to run the same command again."""
    from jaxnav.sac import checkpoint as checkpoints

    def full(path, *args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(checkpoints, "save", full)
    longer = tmp_path / "new" / "longer"
    args = ["--extend", str(finished), "--episodes", str(EXTENDED), "--out", str(longer)]
    assert _train(*args) == 2
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and "nothing was kept" in err and len(err.splitlines()) == 1, err
    assert f"`python train.py --preset smoke --no-progress --no-evaluate {' '.join(args)}` again" in err
    assert not (tmp_path / "new").exists()


def test_a_usage_error_shows_a_short_usage_and_help_stays_whole(capsys):
    """A bad flag prints a one-line usage and the error (not a screen of flags above the line that matters),
    for train.py and eval.py; --help still shows every option."""
    from jaxnav.experiment.config import ExperimentConfig

    assert _train("--gamma", "high") == 2
    assert capsys.readouterr().err.splitlines() == [
        "usage: train.py [options]  (all options: train.py --help)",
        "train.py: error: argument --gamma: invalid float value: 'high'"]
    with pytest.raises(SystemExit) as stop:
        cli.eval_main(["runs/x", "--starts", "-1"])
    assert stop.value.code == 2 and capsys.readouterr().err.splitlines() == [
        "usage: eval.py RUN_DIR [options]  (all options: eval.py --help)",
        "eval.py: error: --starts must be >= 0, got -1"]
    assert _train("--help") == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: train.py [-h]") and all(
        f"--{f.name.replace('_', '-')}" in text for f in dataclasses.fields(ExperimentConfig))
    with pytest.raises(SystemExit):
        cli.eval_main(["--help"])
    text = capsys.readouterr().out
    assert text.startswith("usage: eval.py [-h]") and all(flag in text for flag in (
        "--starts", "--out", "--seed", "--margin", "--export-policies", "--export-runs", "--export-name", "--derive",
        "--with"))


@pytest.mark.parametrize("invocation, train, evaluate", [
    ("script", "python train.py", "python eval.py"),
    ("console", "jaxnav-train", "jaxnav-eval"),
    ("module", "python -m jaxnav train", "python -m jaxnav eval"),
])
def test_messages_name_the_command_the_user_ran(monkeypatch, invocation, train, evaluate):
    """The library names its commands jaxnav-train / jaxnav-eval (or a run's recorded `python train.py ...`);
    the CLI's messages give them in the form the user called, and leave paths and other words alone."""
    monkeypatch.setattr(cli, "_invocation", lambda: invocation)
    message = ("runs/x: its metrics do not match; `jaxnav-train --out runs/x --resume` rewrites it. Train it: "
               "python train.py --seeds 3 --out runs/jaxnav-train-x, then `jaxnav-eval runs/x`; see bin/jaxnav-eval")
    assert cli._as_invoked(message) == (
        f"runs/x: its metrics do not match; `{train} --out runs/x --resume` rewrites it. Train it: "
        f"{train} --seeds 3 --out runs/jaxnav-train-x, then `{evaluate} runs/x`; see bin/jaxnav-eval")


@pytest.mark.integration
def test_resume_reads_config_json(finished, capsys):
    """`--out DIR --resume` alone continues the run with its own config; a finished run is left as it is."""
    before = (finished / CHECKPOINT_FILE).read_bytes()
    assert cli.train_main(["--out", str(finished), "--resume"]) == 0
    assert "nothing to train" in capsys.readouterr().out
    assert (finished / CHECKPOINT_FILE).read_bytes() == before


@pytest.mark.integration
def test_resume_refuses_only_explicit_flags_that_differ(finished, capsys):
    """A flag given with --resume must agree with config.json; more episodes are refused, naming --extend."""
    assert cli.train_main(["--out", str(finished), "--resume", "--preset", "smoke", "--episodes", "2"]) == 0
    capsys.readouterr()
    assert cli.train_main(["--out", str(finished), "--resume", "--episodes", "5"]) == 2
    err = capsys.readouterr().err
    assert "episodes: run has 2, command line has 5" in err
    assert f"`python train.py --extend {finished} --episodes 5 --out {finished}-5`" in err  # a full command
    assert cli.train_main(["--out", str(finished), "--resume", "--dt", "0.2"]) == 2
    assert "dt: run has 0.1" in capsys.readouterr().err


@pytest.mark.integration
def test_resume_without_a_checkpoint_says_so(tmp_path, capsys):
    """A run directory stopped before its first checkpoint trains from the start, and says why."""
    run = tmp_path / "early"
    run.mkdir()
    from jaxnav.experiment.config import parse_args

    cfg = parse_args(["--preset", "smoke", "--episodes", str(FINISHED)])
    cfg.out = str(run)
    (run / CONFIG_FILE).write_text(cfg.to_json())
    assert cli.train_main(["--out", str(run), "--resume", "--no-progress"]) == 0
    assert "no checkpoint yet" in capsys.readouterr().out
    assert (run / CHECKPOINT_FILE).exists()


@pytest.mark.integration
def test_checkpoint_mode_and_fingerprint(finished):
    """checkpoint.npz is 0644 like the other files and carries the config's fingerprint."""
    assert (finished / CHECKPOINT_FILE).stat().st_mode & 0o777 == 0o644
    assert len(checkpoint.read_meta(finished / CHECKPOINT_FILE)["config_fingerprint"]) == 64


def _copy(run: Path, dest: Path) -> Path:
    dest.mkdir()
    for name in (CONFIG_FILE, CHECKPOINT_FILE, METRICS_FILE):
        (dest / name).write_bytes((run / name).read_bytes())
    return dest


@pytest.mark.integration
def test_eval_refuses_edited_config_cut_and_empty_metrics(finished, tmp_path, capsys):
    """An edited config.json, a metrics.csv cut at a line boundary and a 0-byte one are one-line refusals."""
    edited = _copy(finished, tmp_path / "edited")
    text = (edited / CONFIG_FILE).read_text().replace('"dt": 0.1', '"dt": 0.2')
    (edited / CONFIG_FILE).write_text(text)
    cut = _copy(finished, tmp_path / "cut")
    lines = (cut / METRICS_FILE).read_text().splitlines(keepends=True)
    (cut / METRICS_FILE).write_text("".join(lines[:-2]))
    empty = _copy(finished, tmp_path / "empty")
    (empty / METRICS_FILE).write_text("")
    for run, message in ((edited, "does not match the configuration"), (cut, "was cut, emptied or is stale"),
                         (empty, "was cut, emptied or is stale")):
        assert cli.eval_main([str(run), "--out", str(tmp_path / "ev")]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        if run is not edited:  # the remedy as a full command, in the form this command was called (eval.py)
            assert f"`python train.py --out {run} --resume` rewrites it" in err and "jaxnav-train" not in err, err
    assert not (tmp_path / "ev").exists()


@pytest.mark.integration
def test_bad_crc_is_one_line_in_eval_and_resume(finished, tmp_path, capsys):
    """A checkpoint with a flipped byte (bad CRC) is a one-line error with exit 2 for eval and --resume."""
    bad = _copy(finished, tmp_path / "bad")
    data = bytearray((bad / CHECKPOINT_FILE).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (bad / CHECKPOINT_FILE).write_bytes(bytes(data))
    assert cli.eval_main([str(bad)]) == 2
    assert "corrupt or truncated" in capsys.readouterr().err
    assert cli.train_main(["--out", str(bad), "--resume"]) == 2
    assert "corrupt or truncated" in capsys.readouterr().err


@pytest.mark.integration
def test_full_disk_keeps_the_last_checkpoint(tmp_path, capsys, monkeypatch):
    """ENOSPC while writing a checkpoint: exit 2 with one line naming --resume; the earlier checkpoint is intact."""
    run = tmp_path / "full"
    real_save = checkpoint.save
    calls = []

    def save(path, tree, meta=None):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real_save(path, tree, meta)

    monkeypatch.setattr(checkpoint, "save", save)
    assert _train("--episodes", str(EXTENDED), "--out", str(run)) == 2  # smoke checkpoints every episode
    err = capsys.readouterr().err.strip()
    assert "No space left on device" in err and "--resume" in err and len(err.splitlines()) == 1
    meta = checkpoint.read_meta(run / CHECKPOINT_FILE)
    assert meta["chunks"] >= 1
    monkeypatch.setattr(checkpoint, "save", real_save)
    assert cli.train_main(["--out", str(run), "--resume", "--no-progress"]) == 0


def test_tensorboard_does_not_relog_restored_episodes(tmp_path):
    """After a resume the logger starts at the restored episode counts."""
    from jaxnav.experiment.runs import RunSpec

    logger = TensorBoardLogger(tmp_path / "tb", RunSpec.product(("RFAC",), (0, 1)), already=np.array([7, 9]))
    assert logger.written.tolist() == [7, 9]
    logger.close()


@pytest.mark.integration
def test_help_shows_the_presets_values():
    """--help under --preset smoke shows smoke's values, and no empty '(default: )'."""
    proc = subprocess.run([sys.executable, str(REPO / "train.py"), "--preset", "smoke", "--help"],
                          capture_output=True, text=True, timeout=120)
    text = " ".join(proc.stdout.split())
    assert proc.returncode == 0
    assert "episodes per run (SPEC 7) (default: 3)" in text
    assert "(default: )" not in text and "(default: runs/<preset>)" in text


@pytest.mark.integration
def test_console_scripts_and_module_entry():
    """`python -m jaxnav` dispatches train/eval; the console scripts are declared."""
    proc = subprocess.run([sys.executable, "-m", "jaxnav", "eval", "--help"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0 and "usage: python -m jaxnav eval" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "jaxnav"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "{train,eval}" in proc.stderr
    text = (REPO / "pyproject.toml").read_text()
    assert 'jaxnav-train = "jaxnav.experiment.cli:train_main"' in text
    assert 'jaxnav-eval = "jaxnav.experiment.cli:eval_main"' in text
    # SPDX licence metadata (no setuptools deprecation), the licence files, and an sdist that carries the
    # tests' helpers and data.
    assert 'license = "Apache-2.0"' in text and (REPO / "LICENSE").is_file()
    manifest = (REPO / "MANIFEST.in").read_text()
    assert "recursive-include tests *.py *.md *.yaml *.pgm LICENSE" in manifest
    assert (REPO / "tests" / "data" / "turtlebot3_world" / "LICENSE").is_file()


@pytest.mark.integration
def test_imports_are_quiet_and_register_gymnasium():
    """`import jaxnav.wrappers` prints nothing; gymnasium.make('jaxnav/Nav-v0') works after `import jaxnav`."""
    code = ("import jaxnav, jaxnav.wrappers, gymnasium; env = gymnasium.make('jaxnav/Nav-v0'); "
            "obs, _ = env.reset(seed=0); assert obs.shape == (46,)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize("overrides, message", [
    ({"dt": 0}, "dt must be > 0"), ({"dt": float("nan")}, "dt must be > 0"), ({"dt": -1}, "dt must be > 0"),
    ({"max_steps": 0}, "max_steps must be a positive integer"), ({"start": [1, 2]}, "start must be a pose"),
    ({"target": "x"}, "target must be a pose"), ({"random_start_prob": 1.5}, "random_start_prob"),
])
def test_env_parameters_are_validated(overrides, message):
    """jaxnav.make refuses parameters that would silently break the task."""
    with pytest.raises(ValueError, match=message):
        jaxnav.make("paper", **overrides)


@pytest.mark.parametrize("shape", [(1,), (3,), (2, 2)])
def test_action_shape_is_checked_at_trace_time(shape):
    """An action that is not (v, omega) is a ValueError naming the expected shape, not a silent broadcast."""
    env, params = jaxnav.make("paper")
    _, state = env.reset(jax.random.PRNGKey(0), params)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        jax.jit(env.step)(jax.random.PRNGKey(0), state, jnp.zeros(shape), params)


def test_maps_refuse_nan_and_complex_cells():
    """NaN cells are not 'occupied' and complex cells are not a map: both are MapErrors."""
    cells = np.zeros((20, 20))
    cells[3, 4] = np.nan
    with pytest.raises(jaxnav.MapError, match="finite"):
        jaxnav.maps.load(cells)
    with pytest.raises(jaxnav.MapError, match="numeric or bool .* dtype complex"):
        jaxnav.maps.load(np.zeros((20, 20), complex))


def test_a_map_of_many_boxes_warns(monkeypatch):
    """A map whose cover needs more than MANY_BOXES boxes warns of the cost."""
    monkeypatch.setattr(jaxnav.maps, "MANY_BOXES", 50)
    grid = np.zeros((20, 20), bool)
    grid[::2, ::2] = True  # 100 isolated cells: 100 boxes
    with pytest.warns(UserWarning, match="100 boxes"):
        jaxnav.maps.from_grid(grid, 0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        jaxnav.maps.from_grid(grid[:10, :10], 0.1)  # 25 boxes: quiet


@pytest.mark.integration
def test_eval_export_writes_loadable_policies(finished, tmp_path, capsys):
    """eval.py --export-policies writes one file per run; the files need no run directory; the last line
    names each folder with the files written there (with --no-figures, the numbers alone in --out)."""
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev"), "--export-policies",
                          str(tmp_path / "pol")]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("wrote "))
    names = {folder: ", ".join(sorted(p.name for p in (tmp_path / folder).iterdir())) for folder in ("ev", "pol")}
    assert line == f"wrote 3 files to {tmp_path / 'ev'}: {names['ev']}; 6 files to {tmp_path / 'pol'}: {names['pol']}"
    files = sorted(p.name for p in (tmp_path / "pol").iterdir())
    # Named after the preset, since it is not the paper's.
    assert files == ["README.md", "policies.json"] + [f"smoke-{r}-seed0.npz" for r in ("RFAC", "RFWAC", "RFWSR",
                                                                                       "RFWSRAC")]
    results = json.loads((tmp_path / "ev" / pipeline.RESULTS_FILE).read_text())
    assert {r["reward"] for r in results["runs"]} == {"RFAC", "RFWAC", "RFWSR", "RFWSRAC"}
    policy = jaxnav.load_policy(tmp_path / "pol" / "smoke-RFAC-seed0.npz")
    assert policy.act(jnp.zeros((46,))).shape == (2,)


@pytest.mark.integration
def test_export_runs_writes_the_chosen_policies_and_their_card(finished, tmp_path, capsys):
    """--export-runs writes only the named runs' files; DIR/README.md gains one row per file with its
    outcome from the paper start and its success from random starts beside the controller's on the same
    starts, as results.json has them; a later export adds rows and keeps the README's own text; an unknown
    run is refused before anything is written."""
    pol = tmp_path / "pol"
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev"), "--starts", "3",
                          "--export-policies", str(pol), "--export-runs", "RFWAC/seed0"]) == 0
    assert sorted(p.name for p in pol.glob("*.npz")) == ["smoke-RFWAC-seed0.npz"]
    results = json.loads((tmp_path / "ev" / pipeline.RESULTS_FILE).read_text())
    run = next(r for r in results["runs"] if r["reward"] == "RFWAC")
    starts = next(r for r in results["starts"]["runs"] if r["reward"] == "RFWAC")
    control = results["baseline"]["starts"]
    card = (pol / "README.md").read_text()
    row = next(line for line in card.splitlines() if line.startswith("| `smoke-RFWAC-seed0.npz`"))
    assert f"RFWAC seed 0, {run['episodes_trained']} episodes" in row
    assert (f"| reached in {run['steps']} steps |" if run["reached"] else
            f"| not reached ({run['ended']} after {run['steps']} steps) |") in row
    assert row.count(f"/{starts['n']} (") == 2 and f"| {starts['reached']}/3 (" in row
    assert f"| {control['reached']}/3 (" in row and "--preset smoke" in row
    (pol / "README.md").write_text(card.replace("# Trained policies", "# Trained policies\n\nOur own words."))
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev2"), "--export-policies", str(pol),
                          "--export-runs", "RFAC/0", "--export-name", "smoke-long"]) == 0  # named apart
    card = (pol / "README.md").read_text()
    assert "Our own words." in card
    rows = [line for line in card.splitlines() if line.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == ["smoke-RFWAC-seed0.npz", "smoke-long-RFAC-seed0.npz"]
    assert "not evaluated" in rows[1] and "not evaluated" not in rows[0]
    assert jaxnav.load_policy(pol / "smoke-long-RFAC-seed0.npz").params is not None
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev3"), "--export-policies", str(pol),
                          "--export-runs", "RFAC/seed7"]) == 2
    assert "RFAC/seed7 not in" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    with pytest.raises(SystemExit):
        cli.eval_main([str(finished), "--export-runs", "RFAC/seed0"])
    with pytest.raises(SystemExit):
        cli.eval_main([str(finished), "--export-policies", str(pol), "--export-runs", ","])
    for bad in (["--export-name", "x"], ["--export-policies", str(pol), "--export-name", "../x"]):
        with pytest.raises(SystemExit):
            cli.eval_main([str(finished), *bad])
    (pol / "policies.json").write_text('[{"file": "smoke-RFAC-seed0.npz"}]')  # a record without its fields
    assert cli.eval_main([str(finished), "--out", str(tmp_path / "ev4"), "--export-policies", str(pol)]) == 2
    assert "unreadable policy records" in capsys.readouterr().err
    assert not (tmp_path / "ev4").exists()


@pytest.mark.integration
def test_a_loaded_policy_drives_the_episode_eval_reports_and_animates(finished, tmp_path):
    """Policy.episode() from a policy file alone reproduces eval.py's deterministic episode of that run
    (steps, ending, return, final pose), and its poses and scans animate into a GIF (the README example)."""
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev"), "--export-policies",
                          str(tmp_path / "pol"), "--export-runs", "RFWAC/seed0"]) == 0
    run = next(r for r in json.loads((tmp_path / "ev" / pipeline.RESULTS_FILE).read_text())["runs"]
               if r["reward"] == "RFWAC")
    policy = jaxnav.load_policy(tmp_path / "pol" / "smoke-RFWAC-seed0.npz")
    ep = policy.episode()
    assert (ep["steps"], ep["ended"]) == (run["steps"], run["ended"])
    assert ep["return"] == pytest.approx(run["return"], rel=1e-5)
    assert ep["poses"][-1] == pytest.approx(np.asarray(run["final"]), abs=1e-4)
    assert ep["poses"].shape == (ep["steps"] + 1, 3) and ep["ranges"].shape[0] == ep["steps"] + 1
    frames = jaxnav.render.animate(policy.params, ep["poses"], tmp_path / "drive.gif", ranges=ep["ranges"])
    assert frames >= 2 and (tmp_path / "drive.gif").read_bytes()[:6] == b"GIF89a"
    turned = policy.episode(start=(5.0, 5.0, 0.0))
    assert turned["poses"][0] == pytest.approx([5.0, 5.0, 0.0])


def test_list_fields_are_parsed_once_into_typed_values():
    """seeds, rewards, start, target and hidden are typed from the moment the config exists, whether
    from the command line, a preset, config.json's list form or its older text form."""
    from jaxnav.experiment.config import ExperimentConfig, parse_args

    cfg = parse_args(["--seeds", "3", "--rewards", "RFAC, RFWAC", "--start", "14,15,1.5", "--hidden", "64,32"])
    assert (cfg.seeds, cfg.rewards, cfg.start, cfg.hidden) == ((0, 1, 2), ("RFAC", "RFWAC"), (14.0, 15.0, 1.5),
                                                               (64, 32))
    assert parse_args(["--seeds", "5,"]).seeds == (5,) and parse_args(["--seeds", "3,7"]).seeds == (3, 7)
    assert parse_args(["--preset", "paper-stats"]).seeds == tuple(range(10))
    assert ExperimentConfig().target == pytest.approx((5.0, 5.0, 3 * np.pi / 2))
    data = json.loads(cfg.to_json())
    assert data["seeds"] == [0, 1, 2] and data["hidden"] == [64, 32]
    assert ExperimentConfig.from_json(cfg.to_json()) == cfg
    old = dict(data, seeds="0,1,2", rewards="RFAC,RFWAC", start="14,15,1.5", hidden="64,32")  # before Dec 2026
    assert ExperimentConfig.from_json(json.dumps(old)) == cfg
    cfg.seeds, cfg.hidden = "2", "16"  # assignment parses too
    assert (cfg.seeds, cfg.hidden, cfg.num_runs) == ((0, 1), (16,), 4)
    with pytest.raises(ValueError, match="--seeds must be at least 1"):
        cfg.seeds = "0"
    from jaxnav.experiment.config import training_command

    command = training_command(parse_args(["--seeds", "4,", "--hidden", "64"]))
    assert command == "python train.py --seeds 4, --hidden 64"
    assert parse_args(command.split()[2:]).seeds == (4,)
    for argv in (["--preset", "shaped-forward", "--target-frame", "--one-core-workers"],
                 ["--preset", "shaped-frame", "--no-target-frame", "--random-start-prob", "0.25"]):
        cfg = parse_args(argv)
        command = training_command(cfg)  # switches come back as --flag / --no-flag
        assert parse_args(command.split()[2:]) == cfg, command
    # An extended run's command is the straight run's, which its bits equal, not the continued run's path.
    extended = dataclasses.replace(parse_args(["--preset", "shaped-path-hint-long-margin", "--episodes", "3000"]),
                                   extend="/somewhere/runs/remedy-margin-long-s0")
    assert training_command(extended) == "python train.py --preset shaped-path-hint-long-margin --episodes 3000"


def test_checkpoints_of_parsed_config_fingerprints_still_match(tmp_path):
    """Checkpoints from the versions that hashed the parsed config, list fields then strings, still resume;
    another hash is refused."""
    from jaxnav.experiment.config import parse_args
    from jaxnav.experiment.rundir import RunDirError, check_fingerprint, fingerprint, stored_fingerprint

    data = json.loads(parse_args(["--preset", "smoke"]).to_json())
    data.update(seeds="1", rewards="RFAC,RFWAC,RFWSR,RFWSRAC", hidden="32,32", start="15,15,1.5707963267948966",
                target="5,5,4.71238898038469")
    then = fingerprint(data)  # what that version hashed: every field, the list fields as text
    del data["random_start_prob"]  # a config.json written before the field existed
    (tmp_path / CONFIG_FILE).write_text(json.dumps(data))
    check_fingerprint(tmp_path, {"config_fingerprint": then}, stored_fingerprint(tmp_path))
    with pytest.raises(RunDirError, match="does not match"):
        check_fingerprint(tmp_path, {"config_fingerprint": "0" * 64}, stored_fingerprint(tmp_path))


def test_config_json_format_version(tmp_path):
    """config.json carries its format outside the fingerprint; a file without it is version 1; a newer format
    or unknown fields are one line naming them, not a corrupt config."""
    from jaxnav.experiment.config import CONFIG_FORMAT, parse_args
    from jaxnav.experiment.rundir import RunDirError, config_fingerprint, read_config, stored_fingerprint

    cfg = parse_args(["--preset", "smoke"])
    data = json.loads(cfg.to_json())
    assert data["format"] == CONFIG_FORMAT == "jaxnav-config/2"
    (tmp_path / CONFIG_FILE).write_text(json.dumps({k: v for k, v in data.items() if k != "format"}))
    assert read_config(tmp_path) == cfg and stored_fingerprint(tmp_path) == config_fingerprint(cfg)
    # A file without a field added since (format 1 had no chunk_seconds) still reads, with the default.
    (tmp_path / CONFIG_FILE).write_text(json.dumps({k: v for k, v in dict(data, format="jaxnav-config/1").items()
                                                    if k != "chunk_seconds"}))
    assert read_config(tmp_path) == cfg
    for newer, named in ((dict(data, format="jaxnav-config/3"), "format jaxnav-config/3"),
                         (dict(data, warp_drive=1, zeta=2), "field(s) unknown here: warp_drive, zeta"),
                         (dict(data, format="jaxnav-config/4", zeta=2), "format jaxnav-config/4 and field(s)")):
        (tmp_path / CONFIG_FILE).write_text(json.dumps(newer))
        with pytest.raises(RunDirError) as refused:
            read_config(tmp_path)
        message = str(refused.value)
        assert named in message and "newer jaxnav" in message and "corrupt" not in message
        assert len(message.splitlines()) == 1
    (tmp_path / CONFIG_FILE).write_text(json.dumps(dict(data, format="other/1")))
    with pytest.raises(RunDirError, match="corrupt config.*'other/1'"):
        read_config(tmp_path)


@pytest.mark.integration
def test_config_written_before_a_field_existed_still_resumes_and_evaluates(tmp_path, capsys):
    """A config.json without a field added later (here random_start_prob), and with the list fields in
    their older text form, trains, resumes and evaluates: the fingerprint is of the file as written, so
    the new field's default changes nothing."""
    from jaxnav.experiment.config import parse_args

    run = tmp_path / "older"
    run.mkdir()
    cfg = parse_args(["--preset", "smoke", "--episodes", str(FINISHED)])
    cfg.out = str(run)
    data = json.loads(cfg.to_json())
    data.update(seeds="1", rewards="RFAC,RFWAC,RFWSR,RFWSRAC", hidden="32,32", start="15,15,1.5707963267948966",
                target="5,5,4.71238898038469")
    del data["random_start_prob"]
    (run / CONFIG_FILE).write_text(json.dumps(data, indent=2))
    assert cli.train_main(["--out", str(run), "--resume", "--no-progress"]) == 0
    assert cli.train_main(["--out", str(run), "--resume"]) == 0
    assert "nothing to train" in capsys.readouterr().out
    assert cli.eval_main([str(run), "--no-figures", "--out", str(tmp_path / "ev")]) == 0


def test_a_run_count_that_cannot_fit_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    """40,000 runs (--seeds 10000 x 4 rewards) on a machine whose memory they exceed are refused in seconds,
    before the runs are stacked (which took minutes at that count), naming the largest part of the state;
    nothing is written."""
    import time

    from jaxnav.sac import train as sac_train

    monkeypatch.setattr(sac_train, "available_device_bytes", lambda device=None: 2**30)
    run = tmp_path / "run"
    tic = time.perf_counter()
    assert _train("--seeds", "10000", "--out", str(run)) == 2
    assert time.perf_counter() - tic < 30
    err = capsys.readouterr().err
    assert "for 40,000 runs" in err and "GiB free; the" in err and len(err.splitlines()) == 1
    assert not run.exists()


def test_episodes_beyond_memory_blame_the_episode_records(tmp_path, capsys):
    """--episodes 10**12 fits the replay buffer (its size is capped) but not the per-episode records: the
    refusal says so, and what to change."""
    run = tmp_path / "run"
    assert _train("--episodes", str(10**12), "--out", str(run)) == 2
    err = capsys.readouterr().err
    assert "the episode records take the most: use fewer episodes" in err and not run.exists()


def test_ctrl_c_while_setting_up_says_nothing_was_written(tmp_path, capsys, monkeypatch):
    """Ctrl-C before the run directory exists says nothing was written and how to start again, not to
    --resume a directory that was never made."""
    from jaxnav.experiment import training

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(training, "build", interrupted)
    run = tmp_path / "run"
    assert _train("--out", str(run)) == 130
    err = capsys.readouterr().err
    assert "interrupted before the run directory was made; nothing was written" in err and "--resume" not in err
    assert f"--out {run}" in err and not run.exists()


def test_a_malformed_coordinator_is_refused_by_name(tmp_path, capsys):
    """--coordinator must be HOST:PORT: anything else is a usage error naming it, not an IndexError from inside
    jax.distributed."""
    for address in ("notaport", "host:", ":1234", "host:70000"):
        assert _train("--coordinator", address, "--num-processes", "2", "--process-id", "0",
                      "--out", str(tmp_path / "run")) == 2
        assert "--coordinator must be HOST:PORT" in capsys.readouterr().err
    from jaxnav.experiment.config import ExperimentConfig

    for address in ("127.0.0.1:1234", "[::1]:80", "node-7.cluster:5000"):
        ExperimentConfig(coordinator=address, num_processes=2, process_id=0).validate()


def test_train_help_names_the_default_once_and_ends_with_examples(capsys):
    """--help gives --out's default once, and ends with the examples, in the form the command was called."""
    assert _train("--help") == 0
    text = capsys.readouterr().out
    assert text.count("runs/<preset>") == 1
    examples = text.split("examples:\n", 1)[1]
    assert "python train.py --preset smoke" in examples and "--extend runs/x" in examples


def test_resume_keeps_the_runs_evaluate_unless_told(tmp_path):
    """--resume takes evaluate from config.json (a run made with --no-evaluate stays one) unless the command
    line gives it."""
    from jaxnav.experiment.config import parse_args, parse_command_line
    from jaxnav.experiment.rundir import resume_config

    cfg = parse_args(["--preset", "smoke", "--no-evaluate", "--out", str(tmp_path)])
    (tmp_path / CONFIG_FILE).write_text(cfg.to_json())
    resumed, explicit = parse_command_line(["--out", str(tmp_path), "--resume"])
    assert resume_config(resumed, explicit).evaluate is False
    resumed, explicit = parse_command_line(["--out", str(tmp_path), "--resume", "--evaluate"])
    assert resume_config(resumed, explicit).evaluate is True


@pytest.mark.integration
def test_a_resumed_no_evaluate_run_is_not_evaluated(tmp_path, capsys):
    """A run made with --no-evaluate and resumed trains on and says how to evaluate it, evaluating nothing."""
    from jaxnav.experiment.config import parse_args

    run = tmp_path / "early"
    run.mkdir()
    cfg = parse_args(["--preset", "smoke", "--episodes", str(FINISHED), "--no-evaluate"])
    cfg.out = str(run)
    (run / CONFIG_FILE).write_text(cfg.to_json())
    assert cli.train_main(["--out", str(run), "--resume", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "evaluating" not in out and f"next: python eval.py {run}" in out
    assert (run / CHECKPOINT_FILE).exists() and not (run / pipeline.RESULTS_FILE).exists()


@pytest.mark.integration
def test_lock_files_go_with_the_training_that_held_them(finished, tmp_path, capsys):
    """A finished run keeps no lock file; a --resume refused after it took the lock (a config.json edited after
    training) leaves none either."""
    assert not list(finished.glob(".train*.lock"))
    run = tmp_path / "edited"
    shutil.copytree(finished, run)
    data = json.loads((run / CONFIG_FILE).read_text())
    (run / CONFIG_FILE).write_text(json.dumps(dict(data, lidar_range=19.0)))
    assert cli.train_main(["--out", str(run), "--resume", "--no-progress"]) == 2
    assert "does not match the configuration" in capsys.readouterr().err
    assert not list(run.glob(".train*.lock"))


@pytest.mark.integration
def test_an_export_never_replaces_a_policy_file(finished, tmp_path, capsys):
    """--export-policies into a folder that already holds a file of the same name is refused before anything is
    computed, naming the file; the user's file and the folder stay as they were."""
    pol = tmp_path / "pol"
    pol.mkdir()
    (pol / "smoke-RFAC-seed0.npz").write_bytes(b"mine")
    assert cli.eval_main([str(finished), "--no-figures", "--out", str(tmp_path / "ev"), "--export-policies",
                          str(pol)]) == 2
    err = capsys.readouterr().err
    assert "already holds smoke-RFAC-seed0.npz" in err and "--export-name" in err
    assert (pol / "smoke-RFAC-seed0.npz").read_bytes() == b"mine" and sorted(p.name for p in pol.iterdir()) == [
        "smoke-RFAC-seed0.npz"]
    assert not (tmp_path / "ev").exists()


@pytest.mark.integration
def test_eval_starts_beyond_memory_and_ctrl_c_are_one_line(finished, tmp_path, capsys, monkeypatch):
    """--starts N whose paths cannot fit is refused before a start is drawn, naming a count that fits; Ctrl-C
    during an evaluation is one line (exit 130), not a traceback, and writes nothing."""
    assert cli.eval_main([str(finished), "--starts", str(10**9), "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err
    assert "--starts 1,000,000,000 needs about" in err and "or fewer" in err and not (tmp_path / "ev").exists()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "evaluate", interrupted)
    assert cli.eval_main([str(finished), "--out", str(tmp_path / "ev")]) == 130
    assert "interrupted; no output was written" in capsys.readouterr().err
    assert not (tmp_path / "ev").exists()
