"""The repository's own checks, run by the test suite so CI runs them: one code style, a docs site that builds."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _tool(name: str) -> str:
    """The path of a command-line tool of the dev extra; a missing one fails (CI installs them)."""
    found = shutil.which(name) or shutil.which(name, path=str(Path(sys.executable).parent))
    if found is None:
        pytest.fail(f"{name} is not installed: pip install -e '.[dev]'")
    return found


@pytest.mark.integration
def test_ruff_check_passes():
    done = subprocess.run([_tool("ruff"), "check", "--output-format", "concise", "."], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]


@pytest.mark.integration
def test_docs_site_builds_in_strict_mode(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([_tool("mkdocs"), "build", "--strict", "--site-dir", str(tmp_path / "site")], cwd=ROOT,
                          capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    assert (tmp_path / "site" / "api" / "world" / "index.html").stat().st_size > 10_000  # the API was rendered
    _check_the_reference_teaches(tmp_path / "site")


def _text(html_file: Path, anchor: str, length: int = 20_000) -> str:
    """The words of a rendered page from the heading ``anchor`` on (tags dropped, an image as IMAGE[src],
    spaces collapsed)."""
    import html
    import re

    page = html_file.read_text()
    start = page.index(f'id="{anchor}"')
    page = re.sub(r'<img [^>]*src="([^"]+)"[^>]*>', r" IMAGE[\1] ", page[start:start + length])
    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", page)).split())


def _check_the_reference_teaches(site: Path) -> None:
    """The API pages give annotated signatures and tables of parameters, returns and fields; make's lists the
    named maps and rewards; the home page opens like the README: an install line, code, a picture."""
    import jaxnav
    from jaxnav.env import EnvParams, EnvState

    world = site / "api" / "world" / "index.html"
    make = _text(world, "jaxnav.env.make")
    assert "map : Any" in make and "-> tuple [ NavEnv , EnvParams ]" in make  # the annotated signature
    parameters = make[make.index("Parameters: Name Type Description Default"):make.index("Returns:")]
    for name in [*jaxnav.maps.NAMED_MAPS, *jaxnav.REWARDS]:
        assert f'"{name}"' in parameters, name
    for anchor, cls in (("jaxnav.env.EnvParams", EnvParams), ("jaxnav.env.EnvState", EnvState)):
        fields = _text(world, anchor)
        table = fields[fields.index("Attributes: Name Type Description"):]
        assert all(f" {name} " in table for name in cls.__dataclass_fields__), anchor
    step = _text(world, "jaxnav.env.NavEnv.step", 6000)
    assert "Parameters: Name Type Description Default" in step and "Returns:" in step and "Raises:" in step
    home = _text(site / "index.html", "jaxnav", 6000).replace(" ", "")  # code is highlighted token by token
    install, code, picture = home.find("pipinstall"), home.find("jaxnav.make("), home.find("IMAGE[")
    assert 0 < install < code < picture, (install, code, picture)
    image = home[picture + len("IMAGE["):].split("]", 1)[0]
    assert (site / image).is_file(), image


def test_benchmarks_baseline_checkout_is_removed_even_on_failure(tmp_path):
    if not (ROOT / ".git").exists() or shutil.which("git") is None:
        pytest.skip("needs the git checkout")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from _common import baseline_checkout
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    with baseline_checkout(None, tmp_path / "none") as old:
        assert old is None and not (tmp_path / "none").exists()
    where = tmp_path / "baseline"
    with pytest.raises(RuntimeError, match="inside"):
        with baseline_checkout("HEAD", where) as old:
            assert (old / "train.py").is_file()
            raise RuntimeError("inside")
    assert not where.exists()
    listed = subprocess.run(["git", "worktree", "list"], cwd=ROOT, capture_output=True, text=True).stdout
    assert str(where) not in listed
