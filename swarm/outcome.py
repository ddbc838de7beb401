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


def count(path: Path, needle: bytes) -> int:
    """How often ``needle`` occurs in the log's text, read in pieces. Each piece is searched with
    the last ``len(needle) - 1`` bytes before it, which hold no whole needle: one split between
    two pieces is found once, and none twice."""
    total, carry = 0, b""
    for piece in logfile.chunks(path):
        data = carry + piece
        total += data.count(needle)
        carry = data[max(0, len(data) - len(needle) + 1):] if len(needle) > 1 else b""  # (max: a short piece)
    return total


def stop_event(path: Path) -> dict[str, Any] | None:
    """The process's last ``stop`` event, from the end of its log; None if it wrote none."""
    text = logfile.read(path)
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
    for line in logfile.read(path).splitlines():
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
    fault killed on purpose (their log ends without a stop event).
    """
    names, killed = list(names), set(killed)
    found: list[str] = []
    missing = [n for n in names if not logfile.find(logs, n).is_file()]
    found += [f"{n} wrote no log ({logfile.find(logs, n)} is missing)" for n in missing]
    agents = [n for n in names if n.startswith("agent-") and n not in missing]
    if agents and not any(count(logfile.find(logs, n), b'"kind":"tick"') for n in agents):
        found.append("no agent ticked")
    if "world" in names and "world" not in missing and not count(logfile.find(logs, "world"), b'"kind":"sent"'):
        found.append("the world relayed nothing")
    for n in names:
        if n in missing or n in killed:
            continue
        stop = stop_event(logfile.find(logs, n))
        if stop is None:
            found.append(f"{n} logged no stop event")
        elif stop.get("reason") not in EXPECTED_STOPS:
            found.append(f"{n} stopped because {stop.get('reason')!r}, which the launcher did not say")
    return found
