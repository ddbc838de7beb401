"""The emulated network ahead of the agents on a shared host: real-time scheduling where allowed.

On one machine the agents' ticks and the emulated network share the cores. Under
the ordinary scheduler a world, a target or a router woken at the instant twenty
agents wake waits its turn behind them, so the network's timing would depend on
how many agents tick, which a real radio's does not. So the world, the target and
the router's threads run in the real-time class (``SCHED_FIFO``, at its lowest
priority), above every ordinary process: they run the moment they have work, and
the agents share what is left. The agents stay ordinary.

It needs root, ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` of at least 1; without it
the process runs as it is and says why. The kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) keeps a share of each
core for everything else even if a real-time thread never sleeps.

A thread's class is inherited by the threads it starts, Zenoh's among them: a
process that asks for it before it opens its session has every thread in it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

PRIORITY = 1  # the lowest real-time priority: above every ordinary thread, below the kernel's own
REALTIME = "realtime"
NORMAL = "normal"
ZENOH_THREADS = ("acc-", "app-", "net-", "rx-", "tx-")  # the names of Zenoh's runtime threads


def realtime() -> str:
    """Put the calling thread, and the threads it starts from now on, in ``SCHED_FIFO``: "realtime",
    or "normal: <why not>"."""
    if not hasattr(os, "sched_setscheduler"):
        return f"{NORMAL}: this system has no real-time scheduling"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
    except PermissionError:
        return f"{NORMAL}: not permitted (it needs root, CAP_SYS_NICE or an rtprio limit of at least {PRIORITY})"
    except OSError as exc:
        return f"{NORMAL}: {exc.strerror or exc}"
    return REALTIME


def ordinary() -> None:
    """The calling thread back in the ordinary class (always allowed: it gives up a privilege)."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def current(tid: int = 0) -> str:
    """The class of thread ``tid`` (0: the calling one): "realtime" or "normal"."""
    if not hasattr(os, "sched_getscheduler"):
        return NORMAL
    return REALTIME if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR) else NORMAL


def zenoh_threads() -> str:
    """The class of this process's Zenoh threads: "realtime" if all are, else "normal: <why>"."""
    tasks = Path("/proc/self/task")
    found = []
    for task in tasks.iterdir() if tasks.is_dir() else ():
        with contextlib.suppress(OSError):
            if (task / "comm").read_text().startswith(ZENOH_THREADS):
                found.append(current(int(task.name)))
    if not found:
        return f"{NORMAL}: no Zenoh thread"
    if all(c == REALTIME for c in found):
        return REALTIME
    return f"{NORMAL}: {found.count(NORMAL)} of Zenoh's {len(found)} threads were started ordinary, before"


@contextlib.contextmanager
def realtime_while(wanted: bool) -> Iterator[list[str]]:
    """The threads started inside the block in ``SCHED_FIFO`` (a router's), the calling thread back
    in the ordinary class after it (so that what it starts later, the agents, is ordinary). The
    list it gives holds, after the block, what the block's Zenoh threads got."""
    got: list[str] = []
    asked = realtime() if wanted else None
    try:
        yield got
    finally:
        if asked == REALTIME:
            ordinary()
            got.append(zenoh_threads())
        else:
            got.append(asked or NORMAL)
