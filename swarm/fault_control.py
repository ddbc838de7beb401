"""The launcher's side of fault injection: validate, number, dispatch, time.

Requests come from ``swarm fault`` over Zenoh (the launcher's queryable on
``<prefix>/fault``) and from the scenario's ``[[faults]]`` timeline; both take
the same path through :meth:`FaultControl.handle`.  Each fault gets an id
(``f1``, ``f2``, ...) and goes to its owner:

* network and target-link faults to the world (``<prefix>/fault/world``),
* slow, skew and disturb to the agent(s) (``<prefix>/fault/agent/<i>``),
* kill, pause and restart stay here: the launcher owns the processes.

The owner applies the fault, logs ``fault_applied`` with its simulated time,
clears it when its duration is over (``fault_cleared``) and acknowledges; the
reply to the requester says what was applied, or why not.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import zenoh

from swarm import faults as F
from swarm.transport import Keys

log = logging.getLogger("swarm.faults")
ACK_TIMEOUT = 3.0
INSTANT = {"kill", "restart"}  # events, not states: never "active", nothing to clear


class Processes(Protocol):
    """What the launcher lets fault control do to its agents' processes."""

    def kill(self, agent: int, fault_id: str) -> None: ...

    def pause(self, agent: int) -> None: ...

    def resume(self, agent: int) -> None: ...

    def restart(self, agent: int) -> None: ...

    def running_agents(self) -> list[int]: ...


@dataclass
class FaultControl:
    session: zenoh.Session
    keys: Keys
    n_agents: int
    processes: Processes
    now: Callable[[], float]  # simulated time
    event: Callable[..., None]  # the launcher's event log
    timeline: list[F.Fault] = field(default_factory=list)
    virtual: bool = False  # time.clock = "virtual": a pause is the world's (no grants), not SIGSTOP
    counter: int = 0
    active: dict[str, tuple[F.Fault, float, list[str]]] = field(default_factory=dict)  # id -> (fault, t, owners)

    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        """One request: ``{"op": "apply", "fault": {...}}``, ``{"op": "clear", "id": ...}`` or ``{"op": "list"}``."""
        op = request.get("op", "apply")
        try:
            if op == "list":
                return {"ok": True, "active": [dict(f.to_dict(), applied_at=t) for f, t, _ in self.active.values()]}
            if op == "clear":
                return self._clear_request(str(request.get("id", "")))
            if op != "apply":
                raise F.FaultError(f"unknown op {op!r} (apply, clear, list)")
            fault = F.from_dict(request.get("fault"), n_agents=self.n_agents)
            return self.apply(fault)
        except F.FaultError as exc:
            return {"ok": False, "error": str(exc)}

    def apply(self, fault: F.Fault) -> dict[str, Any]:
        self.counter += 1
        fault = fault.with_id(f"f{self.counter}")
        owners = self._owners(fault)
        now = self.now()
        if fault.owner == "launcher" and owners == ["launcher"]:
            self._process_fault(fault)
            self.event("fault_applied", t=now, id=fault.id, fault=fault.to_dict())
        else:
            acked: list[str] = []
            for owner in owners:
                try:
                    self._ask(owner, {"op": "apply", "fault": fault.to_dict()})
                except F.FaultError:
                    # All or nothing: undo it where it was applied, so no half-applied fault is left.
                    for done in acked:
                        try:
                            self._ask(done, {"op": "clear", "id": fault.id})
                        except F.FaultError as exc:
                            log.warning("undoing %s on %s: %s", fault.id, done, exc)
                    raise
                acked.append(owner)
        if fault.kind not in INSTANT:
            self.active[fault.id] = (fault, now, owners)
        log.info("fault %s applied at t=%.3f: %s", fault.id, now, fault.describe())
        return {"ok": True, "id": fault.id, "t": now, "applied": fault.describe(), "by": owners}

    def _owners(self, fault: F.Fault) -> list[str]:
        if fault.owner == "world" or (fault.kind == "pause" and self.virtual):
            return ["world"]
        if fault.owner == "launcher":
            return ["launcher"]
        agents = [fault.agent] if fault.agent is not None else self.processes.running_agents()
        return [f"agent/{i}" for i in agents]

    def _process_fault(self, fault: F.Fault) -> None:
        assert fault.agent is not None
        if fault.kind == "kill":
            self.processes.kill(fault.agent, fault.id)
        elif fault.kind == "pause":
            self.processes.pause(fault.agent)
        elif fault.kind == "restart":
            self.processes.restart(fault.agent)

    def _ask(self, owner: str, request: dict[str, Any]) -> dict[str, Any]:
        replies = list(self.session.get(self.keys.fault_node(owner), payload=json.dumps(request).encode(), timeout=ACK_TIMEOUT))
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                raise F.FaultError(f"{owner} sent an unreadable acknowledgement") from None
            if not answer.get("ok"):
                raise F.FaultError(f"{owner}: {answer.get('error', 'refused')}")
            return dict(answer)
        raise F.FaultError(f"{owner} did not acknowledge within {ACK_TIMEOUT:g} s (is it running?)")

    def _clear_request(self, ident: str) -> dict[str, Any]:
        if ident == "all":
            cleared = [i for i in list(self.active) if self._clear(i, "requested")]
            return {"ok": True, "cleared": cleared}
        if ident not in self.active:
            raise F.FaultError(f"no active fault {ident!r} (active: {', '.join(self.active) or 'none'})")
        self._clear(ident, "requested")
        return {"ok": True, "cleared": [ident]}

    def _clear(self, ident: str, why: str) -> bool:
        fault, _, owners = self.active.pop(ident)
        if fault.kind == "pause" and self.virtual:  # the world ends it on its own, at its virtual time
            self.event("fault_cleared", t=self.now(), id=ident, fault=fault.to_dict(), why=why)
            return True
        if fault.owner == "launcher":  # only pause lasts: kill and restart are never active
            self.processes.resume(fault.agent)  # type: ignore[arg-type]
            self.event("fault_cleared", t=self.now(), id=ident, fault=fault.to_dict(), why=why)
            return True
        for owner in owners:
            try:
                self._ask(owner, {"op": "clear", "id": ident})
            except F.FaultError as exc:
                log.warning("clearing %s on %s: %s", ident, owner, exc)
        return True

    def tick(self) -> None:
        """Apply timeline faults that are due; end launcher-owned faults whose time is over.

        Faults owned by the world or the agents are cleared by their owners;
        here they are only forgotten once their time is over.
        """
        now = self.now()
        while self.timeline and (self.timeline[0].at or 0.0) <= now:
            fault = self.timeline.pop(0)
            try:
                self.apply(F.Fault(fault.kind, fault.params, fault.agent, fault.link, fault.duration))
            except F.FaultError as exc:
                log.error("scripted fault at t=%g (%s) failed: %s", fault.at or 0.0, fault.describe(), exc)
                self.event("fault_failed", t=now, fault=fault.to_dict(), error=str(exc))
        for ident, (fault, applied, _owners) in list(self.active.items()):
            if fault.duration is not None and now >= applied + fault.duration:
                if fault.owner == "launcher":
                    self._clear(ident, "duration over")
                else:
                    del self.active[ident]

    def release_hold(self, t: float) -> None:
        """Virtual time: the faults scripted at ``t`` are applied; the world may go on."""
        self._ask("world", {"op": "release", "t": t})

    def release(self) -> None:
        """At the end of a run: resume paused agents so they can stop cleanly."""
        for ident, (fault, _, _) in list(self.active.items()):
            if fault.kind == "pause":
                self._clear(ident, "run ended")
