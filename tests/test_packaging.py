"""What a user installs: `import jaxnav` stays light, the sdist is small and figure-free, the wheel carries
the committed policies so they load by name after `pip install`."""

import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HEAVY = ("brax", "matplotlib", "tensorboardX", "torch", "gymnasium", "gymnax", "rejax")
SDIST_LIMIT = 6 * 2 ** 20  # bytes; the committed policies are most of it (about 0.45 MB per remedy seed)


@pytest.mark.integration
def test_import_jaxnav_loads_no_heavy_optional_library():
    code = ("import sys, jaxnav; env, params = jaxnav.make('paper'); "
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    """The sdist and the wheel, built from this checkout with the installed setuptools (no download)."""
    out, src = tmp_path_factory.mktemp("dist"), tmp_path_factory.mktemp("src")
    # Built from a copy of the tracked files, as a fresh clone would be, so the checkout gets no build output.
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, listed.decode().split("\0")):
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    done = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(out), str(src)],
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0 and "No module named build" in done.stderr:
        pytest.fail("the build package is missing: pip install -e '.[dev]'")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return {p.suffix: p for p in out.iterdir()}


@pytest.mark.integration
def test_sdist_is_small_and_carries_no_figures(dist):
    sdist = dist[".gz"]
    assert sdist.stat().st_size <= SDIST_LIMIT, f"{sdist.name}: {sdist.stat().st_size / 2**20:.1f} MiB"
    with tarfile.open(sdist) as tar:
        names = tar.getnames()
    assert not [n for n in names if n.endswith((".png", ".gif"))]
    assert any(n.endswith("tests/test_env_contract.py") for n in names)  # pytest runs from an unpacked sdist
    assert any(n.endswith("jaxnav/data/policies/remedy-seed0.npz") for n in names)


@pytest.mark.integration
def test_wheel_ships_the_committed_policies_and_the_type_marker(dist):
    with zipfile.ZipFile(dist[".whl"]) as wheel:
        names = set(wheel.namelist())
    committed = {p.name for p in (ROOT / "jaxnav" / "data" / "policies").glob("*.npz")}
    assert committed and {f"jaxnav/data/policies/{n}" for n in committed} <= names
    assert {"jaxnav/py.typed", "jaxnav/data/paper.yaml", "jaxnav/data/paper.pgm"} <= names
    assert not [n for n in names if n.startswith(("tests/", "docs/"))]
