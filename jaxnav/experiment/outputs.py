"""A command's output files, all moved into place at the end or none: eval.py's outputs and its policy export.

``StagedFiles`` makes the files in a temporary folder while the command computes, one sub-folder per
destination. ``commit`` then copies every file into a hidden temporary file beside its destination
(where a full disk or a folder that cannot be written shows) and only once all are copied renames
them into place. A failure before the renames deletes the copies and the folders ``commit`` created,
so a failed command leaves no new file behind and replaces none.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path


class StagedFiles:
    """Files made in a temporary folder, then moved into their destination folders together (``commit``)."""

    def __init__(self):
        self.root = Path(tempfile.mkdtemp(prefix="jaxnav-outputs-"))
        self._folders: dict[Path, Path] = {}  # staging sub-folder -> destination folder

    def folder(self, dest) -> Path:
        """A staging folder whose files ``commit`` moves into ``dest`` (created there if need be)."""
        stage = self.root / str(len(self._folders))
        stage.mkdir()
        self._folders[stage] = Path(dest)
        return stage

    def commit(self) -> list[Path]:
        """Move every staged file into its destination; the destinations' paths, in order. On failure,
        nothing of it stays: no copy, no folder it made, no file replaced."""
        made: list[Path] = []  # folders created here, outermost first
        copies: list[tuple[Path, Path]] = []  # (hidden copy, destination)
        try:
            for stage, dest in self._folders.items():
                made += _make_dirs(dest)
                for src in sorted(stage.iterdir()):
                    fd, tmp = tempfile.mkstemp(prefix=f".{src.name}.", suffix=".tmp", dir=dest)
                    copies.append((Path(tmp), dest / src.name))
                    with os.fdopen(fd, "wb") as f, open(src, "rb") as g:
                        shutil.copyfileobj(g, f)
                        f.flush()
                        os.fsync(f.fileno())
                    os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are as readable as any other file
        except BaseException:
            for tmp, _ in copies:
                tmp.unlink(missing_ok=True)
            for folder in reversed(made):
                _remove_empty(folder)
            raise
        for tmp, target in copies:  # renames within a folder: the step that does not fail for want of room
            os.replace(tmp, target)
        return [target for _, target in copies]

    def close(self) -> None:
        """Remove the staging folder and what is left in it."""
        shutil.rmtree(self.root, ignore_errors=True)

    def __enter__(self) -> StagedFiles:
        """The staged files, removed (``close``) when the block ends, however it ends."""
        return self

    def __exit__(self, *exc) -> None:
        """Remove the staging folder."""
        self.close()


def _make_dirs(path: Path) -> list[Path]:
    """Create ``path`` and its missing parents; the folders created, outermost first."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    for folder in reversed(missing):
        folder.mkdir()
    return list(reversed(missing))


def _remove_empty(folder: Path) -> None:
    """Remove a folder this command created, unless something else has written into it meanwhile."""
    try:
        folder.rmdir()
    except OSError:
        pass


__all__ = ["StagedFiles"]
