"""The world process: the radio medium between the agents, in real time.

It subscribes to every agent's pose and phi^alpha and to the target's state,
and drives :class:`world.relay.Relay` (range cutoff d plus the link model of
:mod:`world.link`) with the simulated clock: each surviving copy is published
to ``deliver/<j>/phi`` (or ``deliver/<j>/target``) when its delivery time
comes.  Copies due at once are published from the receiving callback, without
a thread hand-off; later ones by the scheduler loop.

``logs/world.jsonl`` records every message, with times in simulated seconds:

* ``{"kind": "sent", "type": "phi", "src", "seq", "t_sent", "t_recv", "range": [ids out of range]}``
  once per message received from an agent (``t_sent`` is the agent's stamp);
* ``{"kind": "msg", "type", "src", "dst", "seq", "t_sent", "outcome", ...}``
  once per copy to a peer in range: ``"delivered"`` (with ``t_delivered``,
  ``latency`` = t_delivered - t_sent, ``delay`` = the sampled link delay and
  ``overhead`` = how late the world published it beyond its due time),
  ``"dropped"`` with a ``reason`` (loss, burst, range_loss, rate; partition
  and blackout while such a fault holds), or
  ``"in_flight"`` for copies still queued when the run stopped.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from swarm import faults as F
from swarm import messages as M
from swarm.node import Node, node_parser
from swarm.scenario import link_fields
from swarm.transport import options_from_args
from world.faults import NetworkFaults
from world.link import LinkModel, LinkParams
from world.relay import Delivery, Record, Relay

log = logging.getLogger("world")
STATUS_PERIOD = 0.5  # wall seconds between status messages for the launcher
GRACE = 0.5  # sim seconds after the duration to let in-flight copies land
# After that, a world that fell behind keeps handling the messages still reaching it (the
# agents' last ticks) until none has come for QUIET wall seconds, at most DRAIN: so that what
# the agents sent is relayed and recorded, not lost with the stop.
QUIET = 0.2
DRAIN = 20.0


def main(argv: list[str] | None = None) -> int:
    args = node_parser("python -m world", "The world: relays messages by range with delay and loss.", with_id=False).parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="world: %(levelname)s: %(message)s", stream=sys.stderr)
    return World(Node("world", "world", args.run_dir, options_from_args(args))).serve()


def link_model_for(network: dict[str, Any]) -> LinkModel:
    """The world's link model from a scenario's [network] section, seeded by network.seed."""
    target = LinkParams(delay=network["target_delay"], loss=network["target_loss"])
    return LinkModel(np.random.default_rng(network["seed"]), LinkParams(**link_fields(network)), target)


class World:
    def __init__(self, node: Node) -> None:
        self.node = node
        sc = node.scenario
        self.relay = Relay(link_model_for(sc.raw["network"]), sc.comm_range)
        # The world knows the true initial poses: the target's first state reaches every agent.
        # Stamped -inf, so that an agent's first pose replaces it even stamped before -1 (a skewed clock).
        for i, p in enumerate(sc.positions, 1):
            self.relay.update_pose(i, p, -math.inf)
        self.faults = NetworkFaults(self.relay, sc.comm_range)
        self.lock = threading.Condition()
        # copy -> (t_sent, distance, copies still queued: 2 for a duplicated copy)
        self.meta: dict[tuple[str, Any, int, int], tuple[float, float, int]] = {}
        self.counts: dict[str, int] = {"delivered": 0, "sent": 0}
        self.dropped: dict[str, int] = {}
        # How far behind the world is, for the status: the latest copy's publish time beyond its due
        # time, and the latest phi's arrival beyond its sender's stamp (input queued in Zenoh); and the
        # wall seconds spent in put, waiting on a full queue (congestion control blocks: back-pressure).
        self.lag = 0.0
        self.input_lag = 0.0
        self.put_wait = 0.0
        self.last_input = -math.inf  # when a message last reached the world (monotonic wall s)
        self.until = sc.duration + GRACE

    def serve(self) -> int:
        return self.node.serve(self._loop, setup=self._setup)

    def _setup(self) -> None:
        node, keys, n = self.node, self.node.keys, self.node.scenario.n
        self.out = {("phi", j): node.publisher(keys.phi_in(j)) for j in range(1, n + 1)}
        self.out.update({("target", j): node.publisher(keys.target_in(j)) for j in range(1, n + 1)})
        self.status_pub = node.publisher(keys.status_world, lossless=False)  # a status may be skipped
        agent_of_pose = lambda key: keys.agent_of(key, "pose")  # noqa: E731
        node.subscribe(keys.pose_out_all, "pose", self._on_pose, src_from_key=agent_of_pose)
        node.subscribe(keys.phi_out_all, "phi", self._on_phi, src_from_key=lambda key: keys.agent_of(key, "phi"))
        node.subscribe(keys.target_out, "target", self._on_target)
        node.serve_faults("world", self._on_fault)

    # -- faults (the launcher's requests) ------------------------------------
    def _on_fault(self, request: dict[str, Any]) -> dict[str, Any]:
        """Apply or clear a network fault; the reply is the launcher's acknowledgement."""
        with self.lock:
            now = self.node.now()
            if request.get("op") == "clear":
                fault = self.faults.clear(str(request.get("id")))
                self.node.event("fault_cleared", id=fault.id, fault=fault.to_dict(), why="requested")
            else:
                fault = F.from_dict(request.get("fault"), n_agents=self.node.scenario.n)
                self.faults.apply(fault, now)
                self.node.event("fault_applied", id=fault.id, fault=fault.to_dict())
            self.lock.notify()
            return {"ok": True, "t": now, "applied": fault.describe()}

    def _clear_due(self, now: float) -> None:
        for ident in self.faults.due(now):
            fault = self.faults.clear(ident)
            self.node.event("fault_cleared", id=fault.id, fault=fault.to_dict(), why="duration over")

    # -- inputs (Zenoh callback threads) -----------------------------------
    def _on_pose(self, msg: M.PoseMsg, key: str) -> None:
        if self.node.stopping.is_set():
            return
        self.last_input = time.monotonic()
        with self.lock:
            self.relay.update_pose(msg.src, msg.p, msg.t)

    def _on_phi(self, msg: M.PhiMsg, key: str) -> None:
        if self.node.stopping.is_set():
            return  # the accounting classifies what arrives after the world stopped
        self.last_input = time.monotonic()
        now = self.node.now()
        self.input_lag = now - msg.t
        payload = M.encode(msg)
        with self.lock:
            records = self.relay.send_phi(msg.src, payload, now, seq=msg.seq)
            self.counts["sent"] += 1
            self.node.write(
                {
                    "kind": "sent",
                    "type": "phi",
                    "src": msg.src,
                    "seq": msg.seq,
                    "t_sent": msg.t,
                    "t_recv": now,
                    "range": [r.dst for r in records if r.reason == "range"],
                }
            )
            self._account(records, msg.t)
            self._publish_due(now)
            self.lock.notify()

    def _on_target(self, msg: M.TargetMsg, key: str) -> None:
        if self.node.stopping.is_set():
            return  # as for phi: what arrives after the world stopped is not relayed
        self.last_input = time.monotonic()
        now = self.node.now()
        with self.lock:
            self._account(self.relay.send_target(M.encode(msg), now, seq=msg.seq, p=msg.p), msg.t)
            self._publish_due(now)
            self.lock.notify()

    def _account(self, records: list[Record], t_sent: float) -> None:
        for r in records:
            if r.outcome == "delivered":
                key = (r.kind, r.src, r.dst, r.seq)
                self.meta[key] = (t_sent, r.distance, self.meta.get(key, (0.0, 0.0, 0))[2] + 1)
            elif r.reason != "range":
                self.dropped[r.reason or "?"] = self.dropped.get(r.reason or "?", 0) + 1
                self.node.write(
                    {
                        "kind": "msg",
                        "type": r.kind,
                        "src": r.src,
                        "dst": r.dst,
                        "seq": r.seq,
                        "t_sent": t_sent,
                        "outcome": "dropped",
                        "reason": r.reason,
                        "distance": _finite_or_none(r.distance),
                    }
                )

    # -- output ------------------------------------------------------------
    def _publish_due(self, now: float) -> None:
        for d in self.relay.due(min(now, self.until)):  # copies due after the end stay in flight
            before = time.perf_counter()
            self.out[(d.kind, d.dst)].put(d.payload)
            self.put_wait += time.perf_counter() - before
            t_out = self.node.now()
            self.lag = t_out - d.time
            self.counts["delivered"] += 1
            self.node.write(self._copy_record(d, "delivered", t_out))

    def _copy_record(self, d: Delivery, outcome: str, t_out: float | None = None) -> dict[str, Any]:
        key = (d.kind, d.src, d.dst, d.seq)
        t_sent, distance, queued = self.meta.pop(key, (d.send_time, float("nan"), 1))
        if queued > 1:  # the other copy of a duplicated message is still queued: it needs the same facts
            self.meta[key] = (t_sent, distance, queued - 1)
        rec: dict[str, Any] = {
            "kind": "msg",
            "type": d.kind,
            "src": d.src,
            "dst": d.dst,
            "seq": d.seq,
            "t_sent": t_sent,
            "outcome": outcome,
            "delay": d.time - d.send_time,
            "distance": _finite_or_none(distance),
        }
        if t_out is not None:
            rec.update(t_delivered=t_out, latency=t_out - t_sent, overhead=t_out - d.time)
        return rec

    def _loop(self) -> None:
        assert self.node.clock is not None
        clock, until = self.node.clock, self.until
        next_status = 0.0
        with self.lock:
            while not self.node.stopping.is_set():
                now = clock.now()
                draining = now > until
                if draining:
                    quiet = time.monotonic() - self.last_input
                    if quiet >= QUIET or (now - until) / clock.scale > DRAIN:
                        self.node.stop("duration reached")
                        break
                self._clear_due(now)
                self._publish_due(now)
                if time.monotonic() >= next_status:
                    self._publish_status(now)
                    next_status = time.monotonic() + STATUS_PERIOD
                if draining:  # nothing more is due: only wait for the input to go quiet
                    self.lock.wait(QUIET / 2)
                    continue
                times = [t for t in (self.relay.next_time(), self.faults.next_clear()) if t is not None]
                wait = STATUS_PERIOD if not times else (clock.wall_at(min(times)) - clock.wall())
                self.lock.wait(min(max(wait, 0.0), STATUS_PERIOD))
            for d in self.relay.in_flight():
                self.node.write(self._copy_record(d, "in_flight"))
            self._publish_status(clock.now())
            # Behind every agent's last copy on its key (one link, in order): the end of its input.
            end = M.encode(M.StopMsg(src="world", seq=0, t=clock.now()))
            for j in range(1, self.node.scenario.n + 1):
                self.out[("phi", j)].put(end)

    def _publish_status(self, now: float) -> None:
        status = {"t": now, **self.counts, "dropped": self.dropped, "in_flight": len(self.relay.in_flight()),
                  "lag": self.lag, "input_lag": self.input_lag, "put_wait": self.put_wait}
        self.status_pub.put(json.dumps(status).encode())


def _finite_or_none(x: float) -> float | None:
    return x if x == x and abs(x) != float("inf") else None
