"""Load a run directory into numpy arrays, and export it as CSV.

The loader reads what the processes (or the ideal simulator) wrote, in the
formats of :mod:`swarm.records`, and gives each agent's own time series: in an
emulated run every agent ticks on its own clock, so the series are not
resampled here (:meth:`RunData.resample` does that when an analysis needs a
common grid).
"""

from __future__ import annotations

import csv
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm import worldlog
from swarm.logfile import LogFormatError, iter_jsonl
from swarm.rundir import open_existing


@dataclass
class AgentTrack:
    """One agent's ticks as arrays (T = number of ticks)."""

    id: int
    t: np.ndarray  # (T,)
    p: np.ndarray  # (T, 3)
    u: np.ndarray  # (T, 3)
    u1: np.ndarray
    u2: np.ndarray
    u3: np.ndarray
    phi: np.ndarray  # (T, 3)
    plane: np.ndarray  # (T,)
    radial: np.ndarray  # (T,)
    late: np.ndarray  # (T,)
    nbrs: list[list[int]]
    pseudo: list[list[float]]
    violation: list[list[int]]
    saturated: list[list[int]]
    records: list[dict[str, Any]] = field(repr=False, default_factory=list)


@dataclass
class TargetTrack:
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray


@dataclass
class RunData:
    path: Path
    manifest: dict[str, Any]
    scenario: dict[str, Any]
    agents: dict[int, AgentTrack]
    target: TargetTrack
    messages: list[dict[str, Any]]  # the world's log per copy (swarm.worldlog.per_copy): its msg records
    events: list[dict[str, Any]]

    @property
    def ids(self) -> list[int]:
        return sorted(self.agents)

    def target_at(self, t: np.ndarray) -> np.ndarray:
        """Target position at times ``t``, linearly interpolated from its records."""
        return np.stack([np.interp(t, self.target.t, self.target.p[:, k]) for k in range(3)], axis=-1)

    def resample(self, t: np.ndarray) -> np.ndarray:
        """Agent positions on a common grid ``t``: (len(t), n, 3), by linear interpolation."""
        return np.stack(
            [np.stack([np.interp(t, a.t, a.p[:, k]) for k in range(3)], axis=-1) for a in (self.agents[i] for i in self.ids)],
            axis=1,
        )


def load_run(path: str | Path) -> RunData:
    """Read a run directory (ideal or emulated)."""
    run = open_existing(Path(path))
    scenario = tomllib.loads((run.path / "scenario.toml").read_text(encoding="utf-8"))
    agents = {}
    events: list[dict[str, Any]] = []
    for log in sorted(run.logs.glob("agent-*.jsonl")):
        ident = int(log.stem.split("-", 1)[1])
        records = list(iter_jsonl(log))
        ticks = [r for r in records if r.get("kind") == "tick"]
        _check_fields(log, "tick", ticks, TICK_FIELDS)
        agents[ident] = _agent_track(ident, ticks)
        events.extend(r for r in records if r.get("kind") == "event")
    target_records = [r for r in _maybe(run.role_log("target")) if r.get("kind") == "state"]
    _check_fields(run.role_log("target"), "state", target_records, STATE_FIELDS)
    target = TargetTrack(
        t=np.array([r["t"] for r in target_records], dtype=float),
        p=np.array([r["p"] for r in target_records], dtype=float).reshape(-1, 3),
        v=np.array([r["v"] for r in target_records], dtype=float).reshape(-1, 3),
    )
    world = _maybe(run.role_log("world"))
    messages = [r for r in worldlog.per_copy(world) if r.get("kind") == "msg"]
    events.extend(r for log in (_maybe(run.role_log("launcher")), world) for r in log if r.get("kind") == "event")
    events.sort(key=lambda e: e["t"] if isinstance(e.get("t"), (int, float)) else -1.0)
    return RunData(run.path, run.manifest, scenario, agents, target, messages, events)


def _maybe(path: Path) -> list[dict[str, Any]]:
    return list(iter_jsonl(path)) if path.exists() else []


# What the loader reads of each record: "num" a number, "vec" 3 numbers, "list" a list.
TICK_FIELDS = {"t": "num", "p": "vec", "u": "vec", "u1": "vec", "u2": "vec", "u3": "vec", "phi": "vec",
               "plane": "num", "radial": "num", "nbrs": "list", "pseudo": "list", "violation": "list",
               "saturated": "list"}
STATE_FIELDS = {"t": "num", "p": "vec", "v": "vec"}


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_fields(log: Path, kind: str, recs: list[dict[str, Any]], fields: dict[str, str]) -> None:
    """Raise LogFormatError naming the log, the record and the field, for the first record that
    lacks a field the loader reads or has it in the wrong shape (never a KeyError from deep inside)."""
    for n, r in enumerate(recs, 1):
        for name, shape in fields.items():
            x = r.get(name)
            ok = (_is_num(x) if shape == "num" else isinstance(x, list) and (
                shape == "list" or (len(x) == 3 and all(_is_num(v) for v in x))))
            if not ok:
                what = "has no" if name not in r else "has a malformed"
                at = f" (t={r['t']:g})" if _is_num(r.get("t")) else ""
                raise LogFormatError(f"{log}: {kind} record {n}{at} {what} field {name!r}"
                                     + ("" if name not in r else f": {str(x)[:60]}"))


def _agent_track(ident: int, recs: list[dict[str, Any]]) -> AgentTrack:
    def vec(key: str) -> np.ndarray:
        return np.array([r[key] for r in recs], dtype=float).reshape(-1, 3)

    return AgentTrack(
        id=ident,
        t=np.array([r["t"] for r in recs], dtype=float),
        p=vec("p"),
        u=vec("u"),
        u1=vec("u1"),
        u2=vec("u2"),
        u3=vec("u3"),
        phi=vec("phi"),
        plane=np.array([r["plane"] for r in recs], dtype=float),
        radial=np.array([r["radial"] for r in recs], dtype=float),
        late=np.array([r.get("late", 0.0) for r in recs], dtype=float),
        nbrs=[r["nbrs"] for r in recs],
        pseudo=[r["pseudo"] for r in recs],
        violation=[r["violation"] for r in recs],
        saturated=[r["saturated"] for r in recs],
        records=recs,
    )


def export_csv(data: RunData, out_dir: Path) -> list[Path]:
    """Write ``trajectories.csv`` (t,id,x,y,z; id 1..n or ``target``) and, for
    emulated runs, ``messages.csv``.  Returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    traj = out_dir / "trajectories.csv"
    with traj.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t", "id", "x", "y", "z"])
        for i in data.ids:
            a = data.agents[i]
            for t, p in zip(a.t, a.p):
                w.writerow([repr(float(t)), i, *(repr(float(v)) for v in p)])
        for t, p in zip(data.target.t, data.target.p):
            w.writerow([repr(float(t)), "target", *(repr(float(v)) for v in p)])
    written.append(traj)
    if data.messages:
        columns = ["type", "src", "dst", "seq", "t_sent", "outcome", "reason", "delay", "t_delivered", "latency", "distance"]
        msgs = out_dir / "messages.csv"
        with msgs.open("w", newline="", encoding="utf-8") as f:
            dw = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore", restval="")
            dw.writeheader()
            dw.writerows(data.messages)
        written.append(msgs)
    if data.events:
        columns = ["t", "source", "event", "id", "kind", "scope", "params"]
        ev = out_dir / "events.csv"
        with ev.open("w", newline="", encoding="utf-8") as f:
            dw = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore", restval="")
            dw.writeheader()
            for e in data.events:
                dw.writerow(_event_row(e))
        written.append(ev)
    return written


def _event_row(e: dict[str, Any]) -> dict[str, Any]:
    """One events.csv row: faults get their kind, scope and parameters in columns."""
    fault = e.get("fault") if isinstance(e.get("fault"), dict) else None
    skip = {"kind", "t", "source", "event", "id", "fault", "t_wall"}
    if fault is not None:
        scope = (
            f"link {fault['link'][0]}->{fault['link'][1]}" if fault.get("link")
            else f"agent {fault['agent']}" if fault.get("agent") is not None else "all"
        )
        params = {k: v for k, v in fault.items() if k not in ("kind", "agent", "link", "id")}
        return {"t": e.get("t"), "source": e.get("source"), "event": e.get("event"), "id": e.get("id", ""),
                "kind": fault.get("kind"), "scope": scope, "params": json.dumps(params)}
    params = {k: v for k, v in e.items() if k not in skip}
    return {"t": e.get("t"), "source": e.get("source"), "event": e.get("event"), "id": e.get("id", ""),
            "kind": "", "scope": "", "params": json.dumps(params)}
