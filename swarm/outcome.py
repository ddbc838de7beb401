"""Whether a run that ended on time has a result to trust: no empty success.

The launcher's own view (every process exited 0 by the end) is not enough: a forged start can
hold every agent off its clock, a world can hear nothing, a process can stop for a reason nobody
gave. These checks read what the processes logged; any problem makes the run ``failed`` (exit 1)
with the problem in its manifest.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from swarm import logfile

EXPECTED_STOPS = ("duration reached", "launcher said stop")
"""Why a process may stop at the end of a good run: its time is over, or the launcher said so."""
TAIL = 1 << 16  # bytes read from a log's end to find its stop event


def stop_event(path: Path) -> dict[str, Any] | None:
    """The process's last ``stop`` event, from the end of its log; None if it wrote none."""
    return _last_stop(logfile.read(path))


def _last_stop(text: bytes) -> dict[str, Any] | None:
    for line in reversed(text[max(0, len(text) - TAIL):].splitlines()):
        if b'"event":"stop"' in line:
            try:
                record = json.loads(line)
            except ValueError:
                continue
            if isinstance(record, dict):
                return record
    return None


def events(path: Path) -> Iterator[dict[str, Any]]:
    """The events of a log, without parsing its other records (the end of a run reads them all)."""
    if not path.is_file():
        return
    try:
        text = logfile.read(path)
    except logfile.LogFormatError:  # (swarm.outcome.problems names a log it cannot read)
        return
    for line in text.splitlines():
        if b'"kind":"event"' in line:
            try:
                record = json.loads(line)
            except ValueError:  # (a torn last line: the readers say so; here it holds no count)
                continue
            if isinstance(record, dict):
                yield record


def problems(logs: Path, names: Iterable[str], killed: Iterable[str] = ()) -> list[str]:
    """What makes a run that ended on time untrustworthy, one line each (empty: nothing).

    ``names``: the processes of the run (``world``, ``target``, ``agent-<i>``); ``killed``: those a
    fault killed on purpose (their log ends without a stop event). Each log is read once.
    """
    names, killed = list(names), set(killed)
    found: list[str] = []
    texts: dict[str, bytes] = {}
    for n in names:
        path = logfile.find(logs, n)
        if not path.is_file():
            found.append(f"{n} wrote no log ({path} is missing)")
            continue
        try:
            texts[n] = logfile.read(path)
        except logfile.LogFormatError as exc:  # (damaged past reading: said, and read no further)
            found.append(f"{n}'s log cannot be read: {exc}")
    agents = [n for n in names if n.startswith("agent-") and n in texts]
    if agents and not any(b'"kind":"tick"' in texts[n] for n in agents):
        found.append("no agent ticked")
    if "world" in texts and b'"kind":"sent"' not in texts["world"]:
        found.append("the world relayed nothing")
    for n in names:
        if n not in texts or n in killed:
            continue
        stop = _last_stop(texts[n])
        if stop is None:
            found.append(f"{n} logged no stop event")
        elif stop.get("reason") not in EXPECTED_STOPS:
            found.append(f"{n} stopped because {stop.get('reason')!r}, which the launcher did not say")
    return found
