#!/usr/bin/env python3
"""Entry point of the swarm image: wait for what a program needs, then become that program.

    entrypoint.py swarm run SCENARIO --external --connect tcp/router:7447 --out /runs/NAME
    entrypoint.py world  --run-dir /runs/NAME --connect tcp/router:7447
    entrypoint.py target --run-dir /runs/NAME --connect tcp/router:7447
    entrypoint.py agent  --run-dir /runs/NAME --id I --connect tcp/router:7447

``docker compose up`` starts every container at once, but a Zenoh client
fails at once if its router is not listening yet, and a process of a run
needs the run directory that the launcher makes.  So before it runs
``python -m swarm|world|target|agent ARGS`` this waits, for at most
``SWARM_WAIT`` seconds (default 120):

* for the router of every TCP endpoint given with ``--connect`` to accept a
  connection;
* with ``--run-dir D``: for ``D/manifest.json`` of a run that is still
  running.  A finished run there means the volume holds an old run; start the
  new one under another name (``SWARM_RUN=name docker compose up``) or remove
  the volume (``docker compose down -v``).

It only waits: the program itself then checks its arguments and reports errors.
"""

from __future__ import annotations

import json
import os
import re
import socket
import sys
import time
from pathlib import Path

PROGRAMS = ("swarm", "world", "target", "agent")
TCP_LIKE = ("tcp", "tls", "ws", "quic")


def option_values(args: list[str], flag: str, *, split: bool = False) -> list[str]:
    """Every value of ``flag`` in ``args`` (``--flag V`` or ``--flag=V``), comma-separated ones split if ``split``."""
    values: list[str] = []
    for k, arg in enumerate(args):
        if arg == flag and k + 1 < len(args):
            values.append(args[k + 1])
        elif arg.startswith(flag + "="):
            values.append(arg.split("=", 1)[1])
    if not split:
        return values
    return [v.strip() for value in values for v in value.split(",") if v.strip()]


def host_port(endpoint: str) -> tuple[str, int] | None:
    """``(host, port)`` of a TCP-based Zenoh endpoint such as ``tcp/router:7447``, else None."""
    m = re.fullmatch(r"([a-z]+)/(\[[^\]]+\]|[^:/?#]+):(\d+)([?#].*)?", endpoint)
    if m is None or m.group(1) not in TCP_LIKE:
        return None
    return m.group(2).strip("[]"), int(m.group(3))


def say(text: str) -> None:
    print(f"entrypoint: {text}", file=sys.stderr, flush=True)


def wait_for_router(host: str, port: int, deadline: float) -> bool:
    told = False
    while True:
        try:
            with socket.create_connection((host, port), timeout=1.0):
                return True
        except OSError as exc:
            if not told:
                say(f"waiting for the router at {host}:{port} ({exc.strerror or exc})")
                told = True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.2)


def run_status(run_dir: Path) -> str | None:
    """The manifest's status, or None while there is no complete manifest."""
    try:
        manifest = json.loads((run_dir / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return str(manifest.get("status")) if isinstance(manifest, dict) else None


def wait_for_run(run_dir: Path, deadline: float) -> bool:
    told: str | None = ""  # the status last reported ("" before the first report)
    while True:
        status = run_status(run_dir)
        if status == "running":
            return True
        if status != told:
            if status is None:
                say(f"waiting for the launcher to make the run directory {run_dir}")
            else:
                say(f"{run_dir} holds a run that is over (status: {status}); waiting for a new one "
                    "(start it under another name, SWARM_RUN=..., or remove the volume)")
            told = status
        if time.monotonic() > deadline:
            return False
        time.sleep(0.2)


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in PROGRAMS:
        say(f"usage: entrypoint.py {{{'|'.join(PROGRAMS)}}} ARGS...  (got {' '.join(argv) or 'nothing'})")
        return 2
    program, args = argv[0], argv[1:]
    deadline = time.monotonic() + float(os.environ.get("SWARM_WAIT", "120"))
    for endpoint in option_values(args, "--connect", split=True):
        hp = host_port(endpoint)
        if hp is not None and not wait_for_router(*hp, deadline):
            say(f"no router at {endpoint} after {os.environ.get('SWARM_WAIT', '120')} s")
            return 1
    for run_dir in option_values(args, "--run-dir")[:1]:
        if not wait_for_run(Path(run_dir), deadline):
            say(f"no running run in {run_dir} after {os.environ.get('SWARM_WAIT', '120')} s")
            return 1
    sys.stdout.flush()
    os.execv(sys.executable, [sys.executable, "-m", program, *args])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
