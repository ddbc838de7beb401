"""The agent process: Zenoh in and out around :class:`agent.controller.AgentCore`.

Receives on ``deliver/<i>/phi`` (neighbours' phi^alpha, relayed by the world)
and ``deliver/<i>/target``; every control tick it publishes its pose on
``agent/<i>/pose`` (for the world's range check and the logs) and then its
phi^alpha on ``agent/<i>/phi``, and writes one ``tick`` record.
"""

from __future__ import annotations

import logging
import queue
import sys
from typing import Any

import numpy as np

from agent.controller import AgentCore
from swarm import messages as M
from swarm.node import Node, node_parser
from swarm.transport import options_from_args

log = logging.getLogger("agent")


def main(argv: list[str] | None = None) -> int:
    args = node_parser("python -m agent", "One emulated agent (started by 'swarm run').", with_id=True).parse_args(argv)
    logging.basicConfig(level=logging.INFO, format=f"agent {args.id}: %(levelname)s: %(message)s", stream=sys.stderr)
    node = Node("agent", args.id, args.run_dir, options_from_args(args))
    if not 1 <= args.id <= node.scenario.n:
        log.error("--id %d: the scenario has agents 1..%d", args.id, node.scenario.n)
        return 2
    return AgentProcess(node).serve()


class AgentProcess:
    def __init__(self, node: Node) -> None:
        self.node = node
        self.core = AgentCore(node.ident, node.scenario)  # type: ignore[arg-type]
        # Zenoh callbacks run on Zenoh's threads: hand messages to the tick through a queue.
        self.inbox: queue.SimpleQueue[tuple[str, Any, float]] = queue.SimpleQueue()

    def serve(self) -> int:
        return self.node.serve(self._loop, setup=self._setup)

    def _setup(self) -> None:
        node, i = self.node, self.node.ident
        node.subscribe(node.keys.phi_in(i), "phi", lambda m, k: self.inbox.put(("phi", m, node.now())))
        node.subscribe(node.keys.target_in(i), "target", lambda m, k: self.inbox.put(("target", m, node.now())))
        self.pose_pub = node.publisher(node.keys.pose_out(i))
        self.phi_pub = node.publisher(node.keys.phi_out(i))

    def _loop(self) -> None:
        sc = self.node.scenario
        self.node.run_periodic(float(sc.raw["time"]["control_rate"]), self._tick, until=sc.duration)

    def _tick(self, now: float, k: int, late: float) -> None:
        while True:
            try:
                kind, msg, t_recv = self.inbox.get_nowait()
            except queue.Empty:
                break
            (self.core.on_phi if kind == "phi" else self.core.on_target)(msg, t_recv)
        record, phi = self.core.tick(now, k, late)
        i = self.node.ident
        self.pose_pub.put(M.encode(M.PoseMsg(src=i, seq=k, t=now, p=tuple(self.core.p))))  # type: ignore[arg-type]
        if phi is not None:
            self.phi_pub.put(M.encode(M.PhiMsg(src=i, seq=k, t=now, phi=tuple(np.asarray(phi)))))  # type: ignore[arg-type]
        self.node.write(record)
