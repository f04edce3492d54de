"""The scripts in examples/ run as documented, on small sizes, and produce what they say."""

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name: str):
    """Import examples/<name>.py as a module (examples/ is not a package)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_env_vmapped_runs_and_counts_endings(capsys):
    counts = load("env_vmapped").main(["--envs", "64", "--steps", "320"])
    out = capsys.readouterr().out
    assert "steps/s" in out
    # 320 steps > the 300-step limit: every env that did not end earlier is truncated once.
    assert sum(counts.values()) >= 64
    assert set(counts) <= {"truncated", "collision", "off_map", "theta_limit", "reached"}


@pytest.mark.integration  # trains: compiles the SAC loop
def test_custom_reward_trains_every_seed(capsys):
    summary = load("custom_reward").main(["--episodes", "3", "--max-steps", "40", "--hidden", "16",
                                          "--seeds", "0,1"])
    assert sorted(summary) == [0, 1]
    for run in summary.values():
        assert len(run["returns"]) == 3 and len(run["endings"]) == 3
    assert summary[0]["returns"] != summary[1]["returns"]  # seeds differ


def test_drive_policy_reaches_and_animates(tmp_path, capsys):
    gif = tmp_path / "drive.gif"
    ended = load("drive_policy").main(["--policy", "remedy", "--out", str(gif), "--frames", "5"])
    assert ended["paper"] == "reached"
    assert gif.stat().st_size > 0


def test_the_trainer_page_shows_examples_the_tests_run():
    """docs/ecosystem.md includes its examples from examples/ (pymdownx.snippets), and a test runs each one."""
    import re

    page = (EXAMPLES.parent / "docs" / "ecosystem.md").read_text()
    shown = re.findall(r'^--8<-- "examples/(\w+)\.py"$', page, re.M)
    assert shown == ["rejax_train", "purejaxrl_ppo", "brax_sac", "sb3_sac", "cleanrl_collect"]
    tests = "".join(p.read_text() for p in Path(__file__).resolve().parent.glob("test_*.py"))
    for name in shown:
        assert (EXAMPLES / f"{name}.py").is_file()
        assert f'load_example("{name}")' in tests, f"no test runs examples/{name}.py"
