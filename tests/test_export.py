"""Where eval.py's files go: all of them into their folders at the end or none (``jaxnav.experiment.outputs``),
and the policy card's rows (``jaxnav.experiment.export``), the committed card included."""

from __future__ import annotations

import errno
import json
import shutil
from pathlib import Path

import pytest

from jaxnav.experiment import outputs
from jaxnav.experiment.export import CARD_DATA_FILE, CARD_FILE, write_policy_card

POLICIES = Path(__file__).resolve().parents[1] / "jaxnav" / "data" / "policies"


def _files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too) with its bytes."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _stage(staged: outputs.StagedFiles, new: Path, old: Path) -> None:
    """Two files for a folder to be made (two levels deep) and two for one that exists."""
    into_new = staged.folder(new)
    (into_new / "table8.md").write_text("new table")
    (into_new / "results.json").write_text("{}")
    into_old = staged.folder(old)
    (into_old / "README.md").write_text("new card")
    (into_old / "a.npz").write_bytes(b"policy")


def test_staged_files_move_in_together_or_not_at_all(tmp_path, monkeypatch):
    """A copy that fails (a full disk) partway leaves no new file, no folder made and no file replaced; a
    commit that succeeds puts every file in place, replacing the older ones, and leaves no hidden copy."""
    old = tmp_path / "pol"
    old.mkdir()
    (old / "README.md").write_text("old card")
    (old / "keep.npz").write_bytes(b"kept")
    new = tmp_path / "a" / "b" / "ev"
    before = _files(tmp_path)
    copies = []
    real_copy = shutil.copyfileobj

    def copy_then_fill(src, dst, *args):
        """The first two copies go through, then the disk is full."""
        if len(copies) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        copies.append(dst)
        return real_copy(src, dst, *args)

    monkeypatch.setattr(outputs.shutil, "copyfileobj", copy_then_fill)
    with outputs.StagedFiles() as staged:
        _stage(staged, new, old)
        with pytest.raises(OSError, match="No space left"):
            staged.commit()
    assert len(copies) == 2 and _files(tmp_path) == before and not (tmp_path / "a").exists()
    assert not staged.root.exists()  # the staging folder goes with the command

    monkeypatch.setattr(outputs.shutil, "copyfileobj", real_copy)
    with outputs.StagedFiles() as staged:
        _stage(staged, new, old)
        written = staged.commit()
    assert written == [new / "results.json", new / "table8.md", old / "README.md", old / "a.npz"]
    assert _files(tmp_path) == {"a/b/ev/results.json": b"{}", "a/b/ev/table8.md": b"new table",
                                "pol/README.md": b"new card", "pol/a.npz": b"policy", "pol/keep.npz": b"kept"}


def _entry(file: str, reached: bool, ended: str, steps: int) -> dict:
    """A policy record as eval.py writes it, without random starts."""
    return {"file": file, "reward": "RFAC", "seed": 0, "episodes_trained": 3, "source_run": "runs/x",
            "training_command": "python train.py --preset smoke",
            "paper_start": {"reached": reached, "ended": ended, "steps": steps}}


def test_card_rows_say_how_the_paper_start_episode_ended(tmp_path):
    """A row reads 'reached in 164 steps' or 'not reached (truncated after 300 steps)', never the ending twice."""
    for name in ("a.npz", "b.npz"):
        (tmp_path / name).write_bytes(b"")
    write_policy_card(tmp_path, [_entry("a.npz", True, "reached", 164), _entry("b.npz", False, "truncated", 300)])
    rows = {line.split("`")[1]: line for line in (tmp_path / CARD_FILE).read_text().splitlines()
            if line.startswith("| `")}
    assert "| reached in 164 steps |" in rows["a.npz"]
    assert "| not reached (truncated after 300 steps) |" in rows["b.npz"]
    assert "(reached," not in rows["a.npz"]


def test_the_committed_card_is_what_the_generator_writes(tmp_path):
    """jaxnav/data/policies/README.md's table is write_policy_card's from the committed policies.json, so a
    change to the rows' wording is regenerated there."""
    for name in (CARD_FILE, CARD_DATA_FILE):
        shutil.copy(POLICIES / name, tmp_path / name)
    for record in json.loads((POLICIES / CARD_DATA_FILE).read_text()):
        (tmp_path / record["file"]).write_bytes(b"")  # the card keeps the records of files that exist
    write_policy_card(tmp_path, [])
    assert (tmp_path / CARD_FILE).read_text() == (POLICIES / CARD_FILE).read_text()
    assert (tmp_path / CARD_DATA_FILE).read_text() == (POLICIES / CARD_DATA_FILE).read_text()
