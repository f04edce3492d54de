"""Make the venvs of the peers that cannot share jaxnav's environment: jaxmarl's JaxNav and rejax.

    python benchmarks/make_peer_venvs.py                 # both, under ~/venvs (or $JAXNAV_PEER_VENVS)
    python benchmarks/make_peer_venvs.py --only rejax    # one of them
    python benchmarks/make_peer_venvs.py --dry-run       # print the commands, run nothing

Each venv is ``python -m venv --system-site-packages`` over this interpreter's environment, so it reuses its jax,
jaxlib, flax, optax, chex and numpy (the same XLA for ours and the peer); pip installs the peer under a
constraints file that pins those to the versions installed here, so it can never change them (pip fails
instead). env_throughput.py and train_throughput.py then find the interpreters (``benchmarks/_peers.py``) and
run the peer with this checkout's jaxnav first on its path. SB3 needs no venv: ``pip install -e ".[bench]"``.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from importlib import metadata
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _peers import PEERS, SHARED, venvs_dir  # noqa: E402


def constraints() -> list[str]:
    """``name==version`` of each shared package installed here (those the venvs must not change)."""
    pins = []
    for name in SHARED:
        try:
            pins.append(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            pass
    return pins


def commands(name: str, where: Path, pins: Path) -> list[list[str]]:
    """The commands that make peer ``name``'s venv at ``where`` and check that it imports the peer."""
    module, requirements, _ = PEERS[name]
    python = where / "bin" / "python"
    return [[sys.executable, "-m", "venv", "--system-site-packages", str(where)],
            [str(python), "-m", "pip", "install", "-c", str(pins), *requirements],
            [str(python), "-c", f"import {module}; print({module}.__name__, 'imports')"]]


def main(argv: list[str] | None = None) -> int:
    """Write the constraints file and run (or print) each venv's commands."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None,
                        help="where the venvs go (default $JAXNAV_PEER_VENVS or ~/venvs; the benchmarks look there "
                             "when $JAXNAV_PEER_VENVS names it)")
    parser.add_argument("--only", choices=sorted(PEERS), action="append", default=None, help="make only this venv")
    parser.add_argument("--dry-run", action="store_true", help="print the commands without running them")
    args = parser.parse_args(argv)
    root = (args.dir or venvs_dir()).expanduser()
    pins = root / "constraints.txt"
    print(f"# constraints ({pins}): {' '.join(constraints())}")
    if not args.dry_run:
        root.mkdir(parents=True, exist_ok=True)
        pins.write_text("\n".join(constraints()) + "\n")
    for name in args.only or sorted(PEERS):
        print(f"# {name}: {PEERS[name][2]}")
        for cmd in commands(name, root / name, pins):
            print(shlex.join(cmd), flush=True)
            if not args.dry_run:
                subprocess.run(cmd, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
