"""Test run setup: one persistent JAX compilation cache, fresh per test session, in a temporary folder.

A program compiled once in the test session is loaded, not compiled again, by every later process that builds
it: this process through ``jax.config`` (set before any test compiles), the pytest-xdist workers of the test session
(the controller hands its folder to each), the subprocesses a test starts through the environment that the
``jax_cache_env`` fixture gives. Subprocesses get it only when a test asks
for it (``os.environ`` is left alone), so a test can still start a process that must compile for itself.
An executable read from the cache is the one that was compiled, so results stay bit-identical.

``--cpu-durations N`` lists the N tests that took the most CPU time: on a machine shared with other work
it ranks the tests where ``--durations`` (wall time) mostly measures the load. Under xdist each worker counts
its own tests and hands the counts to the controller, which prints the table.
"""

from __future__ import annotations

import resource
import shutil
import tempfile
from collections import Counter

import pytest

_CACHE: dict[str, str] = {}
_CPU_SECONDS: dict[str, float] = {}
_CREATED: list[str] = []  # the cache folder, where this process made it (an xdist worker uses its controller's)
_CACHE_KEY = "jaxnav_jax_cache_dir"  # the cache folder's key in an xdist worker's workerinput
_CPU_KEY = "jaxnav_cpu_seconds"  # the per-test counts' key in an xdist worker's workeroutput


def pytest_addoption(parser):
    """``--cpu-durations N``."""
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="list the N tests that took the most CPU time (setup, call and teardown, this process "
                          "and the subprocesses it waited for); 0 lists every test")


def pytest_configure(config):
    """Create the test session's cache folder (an xdist worker takes its controller's) and point JAX at it."""
    import jax

    workerinput = getattr(config, "workerinput", None)
    if workerinput is not None and _CACHE_KEY in workerinput:
        path = workerinput[_CACHE_KEY]
    else:
        path = tempfile.mkdtemp(prefix="jaxnav-jax-cache-")
        _CREATED.append(path)
    # Cache every executable, however small or quick to compile: the test programs are small.
    _CACHE.update(JAX_COMPILATION_CACHE_DIR=path, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                  JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    workeroutput = getattr(config, "workeroutput", None)
    if workeroutput is not None:  # an xdist worker: the counts go to the controller as they stand at its end
        workeroutput[_CPU_KEY] = _CPU_SECONDS


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node):
    """xdist controller: give each worker the test session's cache folder, so a program one worker compiled is
    loaded by the other."""
    node.workerinput[_CACHE_KEY] = _CACHE["JAX_COMPILATION_CACHE_DIR"]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """xdist controller: collect a finished worker's per-test CPU seconds."""
    _CPU_SECONDS.update(getattr(node, "workeroutput", {}).get(_CPU_KEY, {}))


def pytest_unconfigure(config):
    """Remove the test session's cache folder (the process that created it does, after its workers)."""
    _CACHE.clear()
    while _CREATED:
        shutil.rmtree(_CREATED.pop(), ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """xdist worker: the files with the most process-starting or training tests first (in file order otherwise,
    each file's tests in their order), so no costly file is left to run alone at the end while the other
    worker idles. With ``--dist loadfile --no-loadscope-reorder`` the workers take whole files in this order."""
    if getattr(config, "workerinput", None) is None:
        return
    heavy = Counter(item.path for item in items
                    if item.get_closest_marker("integration") or item.get_closest_marker("slow"))
    first_seen = {path: i for i, path in enumerate(dict.fromkeys(item.path for item in items))}
    items.sort(key=lambda item: (-heavy[item.path], first_seen[item.path]))


@pytest.fixture(scope="session")
def jax_cache_env() -> dict[str, str]:
    """The environment variables that make a subprocess use the test session's compilation cache."""
    return dict(_CACHE)


def _cpu_seconds() -> float:
    """User and system CPU seconds of this process and of its children that have been waited for."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """Count each test's CPU time (a module fixture's counts for the first test that uses it)."""
    start = _cpu_seconds()
    yield
    _CPU_SECONDS[item.nodeid] = _cpu_seconds() - start


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The ``--cpu-durations`` table."""
    count = config.getoption("--cpu-durations")
    if count is None or not _CPU_SECONDS:
        return
    ranked = sorted(_CPU_SECONDS.items(), key=lambda item: -item[1])
    # All of the test session's CPU, imports, collection and xdist workers included (they have exited by now).
    terminalreporter.write_sep("=", f"most CPU time: {sum(_CPU_SECONDS.values()):.1f} s over {len(ranked)} tests "
                                    f"({_cpu_seconds():.1f} s in the test session's processes)")
    for nodeid, seconds in ranked[:count or None]:
        terminalreporter.write_line(f"{seconds:8.2f}s {nodeid}")
