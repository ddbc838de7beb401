"""Shared fixtures. Keep each one small; add new ones under their own heading."""

from __future__ import annotations

from collections.abc import Generator, Iterator
from pathlib import Path

import psutil
import pytest
from harness import ProcessSpawner

# --------------------------------------------------------------------------
# Processes: start real programs, stop them all, show their output on failure.

_SPAWNER = pytest.StashKey[ProcessSpawner]()

# Helpers the standard library starts once and stops at interpreter exit.
_EXEMPT_CHILDREN = ("multiprocessing.resource_tracker", "multiprocessing.forkserver")


@pytest.fixture
def processes(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[ProcessSpawner]:
    """Start programs with ``processes([...])``; all are stopped at teardown."""
    spawner = ProcessSpawner(tmp_path / "processes")
    request.node.stash[_SPAWNER] = spawner
    try:
        yield spawner
    finally:
        spawner.stop_all()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    """Attach the output of the test's programs to the report of a failure."""
    report: pytest.TestReport = yield
    spawner = item.stash.get(_SPAWNER, None)
    if report.failed and spawner is not None and spawner.started:
        report.sections.append(("spawned processes", spawner.report()))
    return report


@pytest.fixture(autouse=True, scope="session")
def no_leftover_processes() -> Iterator[None]:
    """Fail the session if the test runner still has children at the end."""
    __tracebackhide__ = True
    yield
    me = psutil.Process()
    left = []
    for child in me.children(recursive=True):
        try:
            if child.status() == psutil.STATUS_ZOMBIE:
                continue
            cmdline = " ".join(child.cmdline())
        except psutil.NoSuchProcess:
            continue
        if not any(name in cmdline for name in _EXEMPT_CHILDREN):
            left.append((child, cmdline))
    for child, _ in left:
        child.kill()
    psutil.wait_procs([c for c, _ in left], timeout=5)
    if left:
        lines = "\n".join(f"  pid {c.pid}: {cmd}" for c, cmd in left)
        pytest.fail(f"{len(left)} child process(es) left running (now killed):\n{lines}")
