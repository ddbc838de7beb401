"""Shared fixtures. Keep each one small; add new ones under their own heading."""

from __future__ import annotations

from collections.abc import Generator, Iterator
from pathlib import Path

import psutil
import pytest
import zenoh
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


# --------------------------------------------------------------------------
# Zenoh sessions in this process only in tests marked e2e.


@pytest.fixture(autouse=True)
def zenoh_only_in_e2e(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """A test that opens a Zenoh session in the test process is marked e2e. The fast selection
    (``-m "not e2e"``) is what mutation testing runs, in children that mutmut forks, and Zenoh's
    runtime does not survive a fork: such a test hung in ``zenoh.open`` there (and mutmut itself
    died of a segfault) instead of failing."""
    if request.node.get_closest_marker("e2e") is not None:
        return
    nodeid = request.node.nodeid

    def refuse(*_: object, **__: object) -> None:
        raise AssertionError(f"{nodeid} opens a Zenoh session in the test process: mark it e2e")

    monkeypatch.setattr(zenoh, "open", refuse)
