"""One agent's brain and body, without I/O: what it heard, its law, its motion.

The process (:mod:`agent.process`) feeds it messages and calls :meth:`tick`
at the control rate; everything here takes time as an argument, so the tests
drive it on a fake clock.

What the agent knows:

* its own true position (it simulates its own single-integrator body,
  ``p_dot = u + u_d``, with the input held between ticks);
* the latest target state it received, extrapolated to now with its velocity:
  ``p_t(now) ~ p + v (now - t_msg)``;
* the phi^alpha its neighbours sent.  Its neighbour set N_i is "the agents I
  heard from within the last ``freshness`` seconds" (received time, simulated
  seconds): it cannot measure distances, the world enforces the range d.

It never reads another agent's position.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarm import law as L
from swarm.messages import PhiMsg, TargetMsg
from swarm.records import tick_record
from swarm.scenario import Scenario


@dataclass
class Heard:
    phi: np.ndarray
    seq: int
    t_sent: float
    t_recv: float


class AgentCore:
    """The state of agent ``ident`` between ticks."""

    def __init__(self, ident: int, scenario: Scenario, position: np.ndarray | None = None) -> None:
        self.id = ident
        self.scenario = scenario
        self.params = scenario.law
        self.freshness = float(scenario.raw["agents"]["freshness"])
        self.p = np.array(scenario.positions[ident - 1] if position is None else position, dtype=float)
        self.heard: dict[int, Heard] = {}
        self.target: TargetMsg | None = None
        self.u_held = np.zeros(3)  # input held since the last tick (zero-order hold)
        self.t_last: float | None = None
        self.received: list[list[float]] = []  # [src, seq, t_sent, t_recv] since the last tick
        self.extra_disturbances: list[Callable[[float], Any]] = []  # from disturb faults
        self.stale_dropped = 0

    def on_phi(self, msg: PhiMsg, t_recv: float) -> None:
        """A neighbour's phi^alpha arrived (relayed by the world)."""
        if msg.src == self.id:
            return
        self.received.append([msg.src, msg.seq, msg.t, t_recv])
        old = self.heard.get(msg.src)
        if old is not None and msg.seq <= old.seq:
            self.stale_dropped += 1  # reordered by the network: keep the newer bearing
            return
        self.heard[msg.src] = Heard(np.asarray(msg.phi, dtype=float), msg.seq, msg.t, t_recv)

    def on_target(self, msg: TargetMsg, t_recv: float) -> None:
        if self.target is None or msg.seq > self.target.seq or msg.t > self.target.t:
            self.target = msg

    def disturbance(self, t: float) -> np.ndarray:
        """u_d(t): the scenario's disturbance plus any disturb faults."""
        ud = self.scenario.disturbance_at(t)
        for extra in self.extra_disturbances:
            ud = ud + np.asarray(extra(t), dtype=float)
        return ud

    def neighbours(self, now: float) -> list[int]:
        return sorted(j for j, h in self.heard.items() if now - h.t_recv <= self.freshness)

    def tick(self, now: float, k: int, late: float = 0.0) -> tuple[dict, np.ndarray | None]:
        """Advance the body to ``now``, run the law, and return (record, phi to send).

        The body moves with the input held since the last tick for the time
        that really passed, so a late or paused agent keeps drifting as a real
        robot would.  Before the first target state arrives the agent holds
        still and sends nothing.
        """
        if self.t_last is not None and now > self.t_last:
            self.p = self.p + (self.u_held + self.disturbance(self.t_last)) * (now - self.t_last)
        self.t_last = now
        received, self.received = self.received, []
        if self.target is None:
            self.u_held = np.zeros(3)
            return {"kind": "wait", "t": now, "k": k, "p": self.p.tolist(), "rx": received, "late": late}, None

        tp = np.asarray(self.target.p) + np.asarray(self.target.v) * (now - self.target.t)
        tv = np.asarray(self.target.v)
        ids = self.neighbours(now)
        nb = np.array([self.heard[j].phi for j in ids]).reshape(1, len(ids), 3)
        out = L.control_batch(self.p[None, :], tp, tv, nb, np.ones((1, len(ids)), dtype=bool), self.params)
        self.u_held = out.u[0].copy()
        record = tick_record(
            now, k, self.p, out, 0, ids, disturbance=self.disturbance(now), target_p=tp, late=late
        )
        record["rx"] = received
        record["target_age"] = now - self.target.t
        return record, out.phi[0]
