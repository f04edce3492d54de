"""Tracked text speaks of the project only: no machine-local absolute paths, no words about how the work went.

Every file ``git ls-files`` lists is read as text (binaries skipped; compressed text and the JSON header of
an .npz file read too) and checked line by line against two sets of word-boundary patterns. A match that is a
legitimate use is let through only by an entry of ``ALLOWED``, each with its reason; an entry that no longer
matches anything fails too, so the list stays as short as the uses it names.
"""

from __future__ import annotations

import fnmatch
import gzip
import json
import lzma
import re
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# An absolute path on the machine that ran something: under work, tmp, root or home at / (not part of a
# URL or a longer path, so https://host/home/x and ~/x are not matched).
MACHINE_PATH = re.compile(r"(?<![\w.~$/-])/(?:work|tmp|root|home)(?=/|\b)")

# Text about who did the work, when, or under which task, rather than about the project.
PROCESS_WORDS = {
    "session": re.compile(r"\bsessions?\b", re.I),
    "sitting": re.compile(r"\bsittings?\b", re.I),
    "issue number": re.compile(r"\bissues? #?\d+", re.I),
    "work item": re.compile(r"\bwork[- ]items?\b", re.I),
    "reviewer": re.compile(r"\breviewers?\b|\ba review's\b", re.I),
    # A helper as a person; "helpers shared by the adapters" is code and passes.
    "helper": re.compile(r"\b(?:a|the|another|each|one|every) helper(?:'s)?\b(?!\s+(?:function|module|script|class|"
                         r"method|file)s?\b)", re.I),
    "queue plan": re.compile(r"\bqueue(?:'s)? plans?\b", re.I),
}


@dataclass(frozen=True)
class Allowed:
    """A legitimate use: lines of files matching ``paths`` (a glob) that match ``line`` pass ``rule`` ("*": any)."""

    rule: str
    paths: str
    line: str
    reason: str


ALLOWED = (
    Allowed("session", "tests/*.py", r"\b(?:test|pytest) session\b", "pytest's name for one run of the test suite"),
    Allowed("session", "tests/*.py", r"scope=\"session\"", "pytest's fixture scope for one run of the suite"),
    Allowed("session", "jaxnav/experiment/config.py", r"\bSESSION\b",
            "the kind of config field that says where and how one command runs (out, resume, progress)"),
    Allowed("*", "tests/test_tracked_text.py", r".", "this file spells out the text it looks for"),
)

BINARY_SUFFIXES = {".png", ".gif", ".jpg", ".jpeg", ".pdf", ".ico", ".whl", ".pgm"}


def tracked_files() -> list[str]:
    """The repository's tracked files (git ls-files), relative to its root."""
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return [name for name in out.decode().split("\0") if name and (REPO / name).is_file()]


def _decode(data: bytes) -> str | None:
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def text_of(name: str) -> str | None:
    """A tracked file's text: decompressed for .xz and .gz, the JSON header and string arrays of an .npz
    (a policy file's header), None for a binary."""
    path = REPO / name
    if path.suffix in BINARY_SUFFIXES:
        return None
    data = path.read_bytes()
    if path.suffix == ".xz":
        return _decode(lzma.decompress(data))
    if path.suffix == ".gz":
        return _decode(gzip.decompress(data))
    if path.suffix == ".npz":
        import numpy as np

        with np.load(path, allow_pickle=False) as arrays:
            texts = [bytes(arrays["__header__"]).decode()] if "__header__" in arrays.files else []
            texts += ["\n".join(map(str, arrays[k].ravel())) for k in arrays.files if arrays[k].dtype.kind in "US"]
        return "\n".join(texts)
    if zipfile.is_zipfile(path):
        return None
    return _decode(data)


def _allowed(rule: str, name: str, line: str, used: set) -> bool:
    for i, a in enumerate(ALLOWED):
        if a.rule in (rule, "*") and fnmatch.fnmatch(name, a.paths) and re.search(a.line, line):
            used.add(i)
            return True
    return False


def violations(texts: dict[str, str], used: set) -> list[str]:
    """``file:line: rule: the line`` for every line that matches a rule and no allowed use."""
    rules = {"machine path": MACHINE_PATH, **PROCESS_WORDS}
    anywhere = re.compile("|".join(f"(?:{p.pattern})" for p in rules.values()), re.I)
    found = []
    for name, text in texts.items():
        if not anywhere.search(text):  # most files (the metrics above all) match nothing: skip their lines
            continue
        for number, line in enumerate(text.splitlines(), 1):
            for rule, pattern in rules.items():
                if pattern.search(line) and not _allowed(rule, name, line, used):
                    found.append(f"{name}:{number}: {rule}: {line.strip()[:160]}")
    return found


@pytest.fixture(scope="module")
def tracked_texts() -> dict[str, str]:
    """Every tracked text file's text, by path."""
    texts = {name: text_of(name) for name in tracked_files()}
    return {name: text for name, text in texts.items() if text is not None}


@pytest.fixture(scope="module")
def checked(tracked_texts) -> tuple[list[str], set]:
    """The violations in the tracked text, and the allow-list entries that let a line through."""
    used: set = set()
    return violations(tracked_texts, used), used


def test_the_rules_catch_process_text_and_machine_paths_and_pass_the_project_text():
    """The patterns match the kinds of text they are for and spare ordinary project text."""
    # Assembled here, so this file itself holds none of the text it looks for.
    bad = [f"python eval.py /{'work'}/runs/x --out /{'tmp'}/x-eval", f'"source_run": "/{"root"}/runs/a"',
           f"cd /{'home'}/me", f"trained in {'session'} 7", "two sessions", "the sitting's machine",
           f"{'issue'} 11 asks for", "(issue #12)",
           "under a work item", "a reviewer's finding", "the helper found", "the queue plan for this machine"]
    good = ["python eval.py runs/x --out runs/x-eval", "https://example.org/home/page", "~/tmp/x", "docs/results/x",
            "this_session", "Helpers shared by the adapters", "a helper function", "see the issues page",
            "the queue of chunks"]
    rules = [MACHINE_PATH, *PROCESS_WORDS.values()]
    assert not [t for t in bad if not any(p.search(t) for p in rules)]
    assert not [t for t in good if any(p.search(t) for p in rules)]


@pytest.mark.integration
def test_policy_headers_and_compressed_text_are_read(tracked_texts):
    """The checks see inside what is not plain text: each committed policy file's JSON header and the
    screens' compressed metrics."""
    headers = [name for name in tracked_texts if name.startswith("jaxnav/data/policies/") and name.endswith(".npz")]
    assert headers and all(json.loads(tracked_texts[n].splitlines()[0])["format"] for n in headers)
    assert any(name.endswith(".xz") and tracked_texts[name].startswith("reward,") for name in tracked_texts)


@pytest.mark.integration
def test_no_tracked_text_holds_a_machine_path_or_process_words(checked):
    """No tracked text file holds a machine-local absolute path or words about how the work was done."""
    found, _ = checked
    assert not found, f"{len(found)} lines:\n" + "\n".join(found)


@pytest.mark.integration
def test_every_allowed_use_is_still_used(checked):
    """Each allow-list entry lets at least one line through (else it is stale and goes)."""
    _, used = checked
    assert not [ALLOWED[i] for i in range(len(ALLOWED)) if i not in used]
