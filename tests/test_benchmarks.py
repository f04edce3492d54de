"""Every script in benchmarks/ runs in its quick mode and prints every row and column of its table; a peer that
is absent is skipped with its reason; --record refuses a busy machine; the README quotes only figures recorded on
a quiet one.

Each script runs once, as a subprocess, in a module fixture that the tests of its output share; the subprocesses
share the test session's compilation cache, so a program that two scripts build is compiled once.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(BENCH))
try:
    import _common
    import _peers
finally:
    sys.path.remove(str(BENCH))

NUMBER = r"[\d,]+(?:\.\d+)?"


@pytest.fixture(scope="module")
def bench_env(jax_cache_env) -> dict:
    """The scripts' environment: this checkout's jaxnav, the test run's compilation cache."""
    return dict(os.environ, PYTHONPATH=str(ROOT), **jax_cache_env)


def run(args: list[str], env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    """A benchmark command from the repository root; fails the test with its output when it fails."""
    done = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{args} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def script(name: str, *flags: str) -> list[str]:
    """``python benchmarks/NAME flags``."""
    return [sys.executable, str(BENCH / name), *flags]


def table(text: str, header_start: str) -> tuple[list[str], list[list[str]]]:
    """The Markdown table of ``text`` whose header row starts with ``header_start``: its columns and rows."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
        assert len(rows[-1]) == len(header), line
    return header, rows


def is_number(cell: str) -> bool:
    """A measured cell: a number, optionally a ratio ('12x') or with a median in brackets."""
    return re.fullmatch(rf"{NUMBER}x?(?: \({NUMBER}x?\))?", cell) is not None


def peer_skipped_or_measured(out: str, name: str, available: bool, cells: list[str], why: str) -> None:
    """A peer's cells are numbers when it is available; else they are blank and ``name: skipped (why...)`` says so."""
    if available:
        assert all(is_number(c) for c in cells), (name, cells)
        assert f"{name}: skipped" not in out
    else:
        assert all(c in ("-", "—") for c in cells), (name, cells)
        line = next(line for line in out.splitlines() if line.startswith(f"{name}: skipped ("))
        assert why in line, line


# -- env_throughput ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def env_throughput(bench_env) -> str:
    return run(script("env_throughput.py", "--quick"), bench_env).stdout


@pytest.mark.integration
def test_env_throughput_quick_prints_every_row_and_column(env_throughput):
    header, rows = table(env_throughput, "| envs | ours steps/s")
    jaxmarl = _peers.peer_python("jaxmarl")[0] is not None
    assert header == ["envs", "ours steps/s", "JaxNav, our task: steps/s",
                      "JaxNav, its defaults: robot steps/s" + (" (2 robots per env)" if jaxmarl else ""),
                      "NumPy steps/s", "ours / JaxNav, our task", "ours / JaxNav, its defaults (per robot step)",
                      "ours / NumPy"]
    assert [r[0] for r in rows] == ["1", "8"]
    for r in rows:
        assert is_number(r[1]) and is_number(r[4]) and is_number(r[7]), r
        peer_skipped_or_measured(env_throughput, "JaxNav", jaxmarl, [r[2], r[3], r[5], r[6]], "make_peer_venvs.py")
    _, seconds = table(env_throughput, "| envs | compile s")
    assert [r[0] for r in seconds] == ["1", "8"]
    assert "target (ours >= 100x JaxNav, our task at 1024 envs): not measured in this run" in env_throughput
    assert "load before:" in env_throughput and f"limit {_common.load_limit():.2f}" in env_throughput


# -- train_throughput --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def train_throughput(bench_env, tmp_path_factory) -> tuple[str, Path]:
    saved = tmp_path_factory.mktemp("train") / "out.json"
    return run(script("train_throughput.py", "--quick", "--json", str(saved)), bench_env).stdout, saved


@pytest.mark.integration
def test_train_throughput_quick_prints_every_row_and_column(train_throughput):
    out, _ = train_throughput
    header, rows = table(out, "| runs | ours steps/s")
    assert header == ["runs", "ours steps/s", "floor updates/s", "SB3 steps/s", "rejax steps/s", "ours / floor",
                      "ours / SB3", "ours / rejax"]
    assert [r[0] for r in rows] == ["4"]
    (r,) = rows
    assert is_number(r[1]) and is_number(r[2]) and is_number(r[5]), r
    sb3 = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch"))
    peer_skipped_or_measured(out, "SB3", sb3, [r[3], r[6]], "pip install -e '.[bench]'")
    peer_skipped_or_measured(out, "rejax", _peers.peer_python("rejax")[0] is not None, [r[4], r[7]],
                             "make_peer_venvs.py")
    costs, (c,) = table(out, "| runs | GFLOP/s")
    assert len(costs) == 6 and c[0] == "4"
    for goal in ("0.95x the floor", "2x SB3", "1.5x rejax"):
        assert re.search(rf"ours >= {re.escape(goal)} at 4 runs: (MET|MISSED|not measured)", out), goal
    assert "FLOPs per update (batch 32, 32x32 actor and twin critics)" in out
    assert re.search(r"4 runs: ours [\d.]+ ms per vmapped step vs floor [\d.]+ ms; policy \+ env alone", out)


def saved_run(path: Path, tmp: Path, before: float, others: float) -> Path:
    """The quick run's saved measurements, as if taken at a 1-min load ``before`` with ``others`` cores of other
    work (and not in quick mode, which may not be recorded)."""
    results = copy.deepcopy(json.loads(path.read_text()))
    results["args"]["quick"] = False
    results["load_watch"] = {"before": f"12:00:00 load average: {before:.2f}, 0.50, 0.50",
                             "after": "12:01:00 load average: 0.90, 0.50, 0.50", "others": others}
    out = tmp / f"saved-{before}-{others}.json"
    out.write_text(json.dumps(results))
    return out


@pytest.mark.integration
def test_record_refuses_a_busy_machine_and_marks_a_forced_recording(train_throughput, bench_env, tmp_path):
    _, saved = train_throughput
    results = tmp_path / "RESULTS.md"
    results.write_text("# Benchmark results\n")
    busy = _common.load_limit() + 1.0
    refused = subprocess.run(script("train_throughput.py", "--report-from", str(saved_run(saved, tmp_path, busy, 0.0)),
                                    "--record", "--results", str(results)),
                             cwd=ROOT, env=bench_env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == _common.REFUSED
    why = [line for line in refused.stdout.splitlines() if line.startswith("not recorded:")]
    assert len(why) == 1 and f"the 1-min load was {busy}" in why[0] and "--record-anyway" in why[0]
    assert results.read_text() == "# Benchmark results\n"
    # Busy during the run only (other work, not the load before it): refused too.
    refused = subprocess.run(script("train_throughput.py", "--report-from", str(saved_run(saved, tmp_path, 0.2, busy)),
                                    "--record", "--results", str(results)),
                             cwd=ROOT, env=bench_env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == _common.REFUSED and "other work kept" in refused.stdout
    assert results.read_text() == "# Benchmark results\n"
    run(script("train_throughput.py", "--report-from", str(saved_run(saved, tmp_path, busy, 0.0)), "--record-anyway",
               "--results", str(results)), bench_env)
    assert _common.UNDER_LOAD in results.read_text() and "| 4 |" in results.read_text()
    run(script("train_throughput.py", "--report-from", str(saved_run(saved, tmp_path, 0.2, 0.1)), "--record",
               "--results", str(results)), bench_env)
    assert _common.UNDER_LOAD not in results.read_text() and "| 4 |" in results.read_text()
    quick = subprocess.run(script("train_throughput.py", "--report-from", str(saved), "--record", "--results",
                                  str(results)), cwd=ROOT, env=bench_env, capture_output=True, text=True, timeout=120)
    assert quick.returncode == 2 and "--quick" in quick.stderr


def test_load_watch_verdicts():
    quiet = _common.LoadWatch({"before": "load average: 0.10, 0.1, 0.1", "after": "load average: 2.0, 1, 1",
                               "others": 0.05})
    assert quiet.reasons() == []  # the 1-min load after counts the run itself: only other work is checked
    limit = _common.load_limit()
    busy = _common.LoadWatch({"before": f"load average: {limit + 0.01:.2f}, 1, 1", "after": "x", "others": 0.0})
    assert busy.reasons() == [f"the 1-min load was {limit + 0.01:.2f} before the run"]
    assert _common.LoadWatch({"before": "load average: 0.1, 0, 0", "after": "x", "others": limit + 0.1}).reasons()
    assert _common.load_limit() == pytest.approx(0.75 * os.cpu_count())


def test_peer_python_is_found_in_order_or_says_why_not(tmp_path, monkeypatch):
    monkeypatch.setenv(_peers.VENVS_ENV, str(tmp_path))
    monkeypatch.delenv("JAXMARL_PYTHON", raising=False)
    python, why = _peers.peer_python("jaxmarl", str(tmp_path / "nowhere" / "python"))
    assert python is None and why == f"--jaxmarl-python is {tmp_path / 'nowhere' / 'python'}, which does not exist"
    if importlib.util.find_spec("jaxmarl") is None:
        python, why = _peers.peer_python("jaxmarl")
        assert python is None and "make_peer_venvs.py" in why and str(tmp_path / "jaxmarl") in why
    venv = tmp_path / "jaxmarl" / "bin" / "python"
    venv.parent.mkdir(parents=True)
    venv.touch()
    assert _peers.peer_python("jaxmarl") == (str(venv), "the venv of make_peer_venvs.py")
    monkeypatch.setenv("JAXMARL_PYTHON", sys.executable)
    assert _peers.peer_python("jaxmarl") == (sys.executable, "$JAXMARL_PYTHON")


# -- the other scripts --------------------------------------------------------------------------------

@pytest.mark.integration
def test_bench_lidar_quick_prints_every_map_and_variant(bench_env):
    out = run(script("bench_lidar.py", "--quick", "--variant", "before=benchmarks/lidar_variants/broadcast_slab.py"),
              bench_env).stdout
    found = re.findall(rf"^\s*(\w+)\s+(\w+): +\d+ boxes \(capacity +\d+\)  best +[\d.]+ ms = +[\d.]+ batch steps/s = "
                       rf"+{NUMBER} env-steps/s", out, re.M)
    assert found == [("paper", "current"), ("paper", "before"), ("turtlebot3", "current"), ("turtlebot3", "before")]


@pytest.mark.integration
def test_bf16_update_quick_prints_its_table(bench_env):
    out = run(script("bf16_update.py", "--quick"), bench_env).stdout
    header, rows = table(out, "| runs | updates per chunk")
    assert len(header) == 6 and [r[0] for r in rows] == ["2"]
    assert all(is_number(c) for c in rows[0][1:5]) and rows[0][5] in ("yes", "no")
    assert re.search(r"bf16 >= 1\.3x the f32 floor at every run count, best and median: (NOT )?HELD", out)


@pytest.mark.integration
def test_eval_cost_quick_prints_its_table(bench_env):
    out = run(script("eval_cost.py", "--quick"), bench_env).stdout
    header, rows = table(out, "| code |")
    assert len(header) == 6 and [r[0] for r in rows] == ["this checkout"]
    assert all(is_number(c) for c in rows[0][1:])


@pytest.mark.integration
def test_planner_cost_quick_prints_every_planner(bench_env):
    out = run(script("planner_cost.py", "--quick"), bench_env).stdout
    header, rows = table(out, "| planner |")
    assert len(header) == 7
    assert [(r[0], r[1]) for r in rows] == [("MPPI planner 4x2", "1"), ("MPPI planner 4x2", "2"),
                                            ("time-to-go planner on 2.5 m x 1 rad cells", "1"),
                                            ("time-to-go planner on 2.5 m x 1 rad cells", "2")]
    assert all(is_number(c) for r in rows for c in r[2:6])


@pytest.mark.integration
def test_run_group_rate_quick_prints_every_group(bench_env):
    out = run(script("run_group_rate.py", "--quick"), bench_env).stdout
    header, rows = table(out, "| run group |")
    assert len(header) == 5 and [(r[0], r[1]) for r in rows] == [("0", "1"), ("1", "2")]
    assert rows[0][3] == "1.00x" and all(is_number(r[2]) for r in rows)


@pytest.mark.integration
def test_workers_throughput_quick_prints_every_layout(bench_env):
    # One layout: the multi-worker layouts are train.py's own (tests/test_workers.py); each costs a training.
    out = run(script("workers_throughput.py", "--quick", "--workers", "1"), bench_env).stdout
    header, rows = table(out, "| workers | env steps |")
    assert len(header) == 8 and [r[0] for r in rows] == ["1"] and rows[0][6] == "yes"
    assert is_number(rows[0][4]) and rows[0][5] == "1.00x"
    peers_header, peers = table(out, "| workers | ours train.py")
    assert len(peers_header) == 10 and [r[0] for r in peers] == ["1"]
    sb3 = all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch"))
    if not sb3:
        assert "SB3: skipped (stable_baselines3 or torch is not importable" in out
    for r in peers:
        assert is_number(r[1]) and is_number(r[6]) and is_number(r[8])
        assert is_number(r[7]) == sb3 and is_number(r[9]) == sb3


@pytest.mark.integration
def test_gpu_check_dry_run_writes_its_figures(bench_env, tmp_path):
    out = run(["bash", str(BENCH / "gpu.sh")], dict(bench_env, QUICK="1", OUT=str(tmp_path)), timeout=600).stdout
    assert (tmp_path / "device.txt").read_text().splitlines()[0] in out
    for name in ("device.txt", "env_throughput.txt", "train_throughput.txt", "train_throughput.json",
                 "projection.txt"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert re.search(r"^4 runs: [\d,]+ env steps/s; paper-stats \(40 runs, [\d,]+ steps\) projected [\d.]+ h",
                     (tmp_path / "projection.txt").read_text(), re.M)
    assert "| 8 |" in (tmp_path / "env_throughput.txt").read_text()


@pytest.mark.integration
def test_make_peer_venvs_dry_run_pins_the_shared_packages(tmp_path):
    done = subprocess.run(script("make_peer_venvs.py", "--dry-run", "--dir", str(tmp_path)), cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    from importlib import metadata

    pins = f"jax=={metadata.version('jax')} jaxlib=={metadata.version('jaxlib')}"
    assert pins in done.stdout
    for name, (_, requirements, _) in _peers.PEERS.items():
        assert shlex.join(["-m", "venv", "--system-site-packages", str(tmp_path / name)]) in done.stdout
        pip = ["-m", "pip", "install", "-c", str(tmp_path / "constraints.txt"), *requirements]
        assert shlex.join(pip) in done.stdout
    assert not any(tmp_path.iterdir())  # a dry run makes nothing


# -- what the README quotes --------------------------------------------------------------------------

def sections(text: str) -> dict[str, str]:
    """RESULTS.md's recorded sections by name (``<!-- NAME:begin ... -->`` to ``<!-- NAME:end -->``)."""
    return {m.group(1): m.group(2) for m in re.finditer(r"<!-- ([\w-]+):begin.*?-->(.*?)<!-- \1:end -->", text, re.S)}


def test_readme_speed_figures_come_from_quiet_recordings():
    readme = (ROOT / "README.md").read_text()
    recorded = sections((BENCH / "RESULTS.md").read_text())
    speed = readme.split("**Speed.**", 1)[1].split("\n\n", 2)[1]  # the table after the paragraph
    _, rows = table(speed, "| measure |")
    assert rows, "the README's speed table has no rows"
    for measure, ours, peer, ratio, _command in rows:
        figures = [ours, re.findall(NUMBER + "x?", peer)[-1], ratio]
        found = [name for name, body in recorded.items() if all(f in body for f in figures)]
        assert found, f"README '{measure}': {figures} are in no recorded section of benchmarks/RESULTS.md"
        marked = [name for name in found if any(mark in recorded[name] for mark in _common.BUSY_MARKS)]
        assert not marked, (f"README '{measure}' quotes {figures} from section(s) {marked} of benchmarks/RESULTS.md, "
                            f"recorded on a busy machine: re-record it on a quiet one")
