"""The world's driver in virtual time: it runs the grant protocol of :mod:`swarm.virtual`.

It drives the same :class:`world.process.World` (relay, link model, faults,
columnar log) as the real-time loop; only the clock and the order of work
differ: inputs are collected until an instant is complete, then handled in
a fixed order, so that the seeded draws, and so the run, repeat exactly.
"""

from __future__ import annotations

import logging
import math
import queue
import time
from typing import TYPE_CHECKING, Any

import zenoh

from swarm import messages as M
from swarm import virtual as V
from swarm.clock import VirtualClock
from world.relay import Delivery

if TYPE_CHECKING:
    from world.process import World

log = logging.getLogger("world")
STATUS_PERIOD = 0.5  # wall seconds between status messages (what the launcher shows; decides nothing)
STALL_WARNING = 10.0  # wall seconds waiting on one step before saying who is holding the run up


def token_item(sample: zenoh.Sample) -> tuple[str, bytes]:
    """An agent's or the target's liveliness token came or went (a kill, a restart), as an item of
    the world's inbox: ``("@alive/<role>/<id>", b"1" or b"")``, handled in order with the messages."""
    role, _, ident = str(sample.key_expr).rpartition("/alive/")[2].partition("/")
    return f"@alive/{role}/{ident}", b"1" if sample.kind == zenoh.SampleKind.PUT else b""


class VirtualDriver:
    def __init__(self, world: World) -> None:
        self.world = world
        node, sc = world.node, world.node.scenario
        self.node, self.sc = node, sc
        clock = node.clock
        assert isinstance(clock, VirtualClock)
        self.clock = clock
        self.period = sc.control_dt
        self.phases = {i + 1: float(o) for i, o in enumerate(sc.phase_offsets)}
        self.next_tick: dict[int, float] = dict(self.phases)  # live agents' next tick time
        self.alive: set[int] = set(self.next_tick)
        self.target_alive = True
        self.target_states: list[M.TargetMsg] = []  # received, not yet relayed (in seq order)
        self.target_seen = -1  # the highest target seq received
        self.target_last = V.last_target_seq(sc)
        self.target_until = -math.inf
        self.answers: dict[int, tuple[M.TickMsg | M.PoseMsg, M.ReadyMsg]] = {}
        self.granted: set[int] = set()  # agents granted the publish step of the current instant
        self._pending_tick: dict[int, M.TickMsg | M.PoseMsg] = {}  # each answer's first half
        self.seq = 0
        self.started_wall = time.monotonic()
        self._last_status = -math.inf

    # -- inputs ---------------------------------------------------------------
    def _take(self, item: tuple[str, bytes]) -> None:
        key, payload = item
        node, keys = self.node, self.node.keys
        if not key:
            return
        if key.startswith("@alive/"):
            role, _, ident = key[len("@alive/"):].partition("/")
            self._on_token(role, ident, bool(payload))
        elif key == keys.target_out:
            msg = node.accept(key, payload, ("target",))
            if msg is not None:
                if msg.seq <= self.target_seen or msg.seq > self.target_last:
                    node.refuse(key, f"field 'seq': target state {msg.seq} out of order (after {self.target_seen})")
                else:
                    self.target_seen = msg.seq
                    self.target_states.append(msg)
        else:
            for msg in node.accept_batch(key, payload, ("tick", "pose", "ready")):
                src = keys.agent_of(key)
                if msg.src != src:
                    node.refuse(key, f"field 'src': expected {src!r} (from the key expression), got {msg.src!r}")
                elif msg.src not in self.granted:
                    node.refuse(key, f"field 'src': agent {msg.src} was not granted a tick")
                elif msg.kind == "ready":
                    tick = self._pending_tick.pop(msg.src, None)
                    if tick is None or tick.seq != msg.seq:
                        node.refuse(key, "'ready' message: no tick of the same seq before it")
                    elif not msg.next > self.clock.t:
                        node.refuse(key, f"field 'next': {msg.next!r} is not after t = {self.clock.t!r}")
                    else:
                        self.answers[msg.src] = (tick, msg)
                else:
                    self._pending_tick[msg.src] = msg

    def _on_token(self, role: str, ident: str, present: bool) -> None:
        if role == "target":
            self.target_alive = present or self.target_seen >= self.target_last
        elif role == "agent" and ident.isdigit() and 1 <= int(ident) <= self.sc.n:
            i = int(ident)
            if not present:
                self.alive.discard(i)
                self.next_tick.pop(i, None)
            elif i not in self.alive:  # a restart: it rejoins at its next tick on the grid
                self.alive.add(i)
                self.next_tick[i] = V.next_grid_tick(self.clock.t, self.period, self.phases[i])

    def _wait_for(self, done: Any, what: Any) -> None:
        """Take inputs until ``done()``; say who holds the run up after STALL_WARNING wall seconds."""
        inbox, warned, since = self.world.inbox, False, time.monotonic()
        while not done() and not self.node.stopping.is_set():
            try:
                self._take(inbox.get(timeout=STATUS_PERIOD))
            except queue.Empty:
                if not warned and time.monotonic() - since > STALL_WARNING:
                    log.warning("virtual time held at t = %.6f s, waiting for %s", self.clock.t, what())
                    warned = True
            self._status()
        while True:  # whatever else is waiting (a restart's token, a fault's wake-up)
            try:
                self._take(inbox.get_nowait())
            except queue.Empty:
                break

    # -- output ----------------------------------------------------------------
    def _grant(self, t: float, step: str) -> bytes:
        self.seq += 1
        return M.encode(M.GrantMsg(src="world", seq=self.seq, t=t, step=step))

    def _deliver(self, t: float, grants: dict[int, bytes]) -> None:
        """Send every copy due by ``t``: one put per agent, its copies in due order, then its grant."""
        w = self.world
        per_dst: dict[int, list[Delivery]] = {}
        for d in w.relay.due(t):
            per_dst.setdefault(d.dst, []).append(d)
        for dst in sorted(set(per_dst) | set(grants)):
            copies = per_dst.get(dst, [])
            payloads = [d.payload for d in copies] + ([grants[dst]] if dst in grants else [])
            for first in range(0, len(payloads), M.MAX_BATCH):
                w.out[("phi", dst)].put(M.encode_batch(payloads[first:first + M.MAX_BATCH]))
            w.counts["delivered"] += len(copies)
            for kind in ("target", "phi"):
                part = [d for d in copies if d.kind == kind]
                if part:
                    w.node.write({"kind": "out", "type": kind, "dst": dst, "t": t, "src": [d.src for d in part],
                                  "seq": [d.seq for d in part], "due": [d.time for d in part]})

    def _status(self) -> None:
        now = time.monotonic()
        if now - self._last_status >= STATUS_PERIOD:
            self.world._publish_status(self.clock.t, speed=self.clock.t / max(1e-9, now - self.started_wall))
            self._last_status = now

    # -- the loop ---------------------------------------------------------------
    def run(self) -> None:
        w, node, clock = self.world, self.node, self.clock
        self._wait_for(lambda: True, lambda: "")
        while not node.stopping.is_set():
            T = min(self.next_tick.values(), default=math.inf)
            if T > self.sc.duration + 1e-9:
                break
            # The target's states up to T (it runs ahead within its horizon).
            if self.target_until < T and self.target_alive:
                self.target_until = T + V.TARGET_LOOKAHEAD
                w.grant_target.put(self._grant(self.target_until, "until"))
            self._wait_for(lambda: not self.target_alive or self.target_seen >= min(
                self.target_last, math.floor(T / V.target_period(self.sc) + 1e-9)),
                lambda: "the target's state")
            with w.lock:
                clock.t = T
                while self.target_states and self.target_states[0].t <= T:
                    msg = self.target_states.pop(0)
                    w._clear_due(msg.t)
                    w._relay_target(msg, msg.t)
                w._clear_due(T)
                T = min(self.next_tick.values(), default=math.inf)  # (a token may have gone meanwhile)
                self.granted = {i for i in self.alive if self.next_tick.get(i) == T}
                self.answers = {}
                grant = self._grant(T, "publish")
                self._deliver(T, {i: grant for i in self.granted})
            self._wait_for(lambda: all(i in self.answers or i not in self.alive for i in self.granted),
                           lambda: "agents " + ", ".join(str(i) for i in sorted(self.granted - set(self.answers))))
            with w.lock:
                answered = sorted(i for i in self.answers if i in self.alive)
                for i in answered:
                    tick, ready = self.answers[i]
                    w.relay.update_pose(i, tick.p, tick.t)
                    w.ticks.on_tick(i, tick.seq, tick.t)
                    self.next_tick[i] = ready.next
                for i in answered:
                    tick = self.answers[i][0]
                    if tick.kind == "tick":
                        w._relay_phi(tick, T)
                grant = self._grant(T, "compute")
                self._deliver(T, {i: grant for i in answered})
                self.granted = set()
            self._status()
        with w.lock:
            clock.t = w.until
            self._deliver(w.until, {})  # what comes due within the grace after the last tick
            node.stop("duration reached")
