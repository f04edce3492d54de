"""Test run setup: one persistent JAX compilation cache, fresh per test session, in a temporary folder.

A program compiled once in the test session is loaded, not compiled again, by every later process that builds
it: this process through ``jax.config`` (set before any test compiles), the subprocesses a test starts
through the environment that the ``jax_cache_env`` fixture gives. Subprocesses get it only when a test asks
for it (``os.environ`` is left alone), so a test can still start a process that must compile for itself.
An executable read from the cache is the one that was compiled, so results stay bit-identical.

``--cpu-durations N`` lists the N tests that took the most CPU time: on a machine shared with other work
it ranks the tests where ``--durations`` (wall time) mostly measures the load.
"""

from __future__ import annotations

import resource
import shutil
import tempfile

import pytest

_CACHE: dict[str, str] = {}
_CPU_SECONDS: dict[str, float] = {}


def pytest_addoption(parser):
    """``--cpu-durations N``."""
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="list the N tests that took the most CPU time (setup, call and teardown, this process "
                          "and the subprocesses it waited for); 0 lists every test")


def pytest_configure(config):
    """Create the test session's cache folder and point this process's JAX at it."""
    import jax

    path = tempfile.mkdtemp(prefix="jaxnav-jax-cache-")
    # Cache every executable, however small or quick to compile: the test programs are small.
    _CACHE.update(JAX_COMPILATION_CACHE_DIR=path, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                  JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def pytest_unconfigure(config):
    """Remove the test session's cache folder."""
    path = _CACHE.pop("JAX_COMPILATION_CACHE_DIR", None)
    if path:
        shutil.rmtree(path, ignore_errors=True)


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
    terminalreporter.write_sep("=", f"most CPU time: {sum(_CPU_SECONDS.values()):.1f} s over {len(ranked)} tests")
    for nodeid, seconds in ranked[:count or None]:
        terminalreporter.write_line(f"{seconds:8.2f}s {nodeid}")
