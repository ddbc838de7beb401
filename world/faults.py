"""Network faults on the world's relay (pure: no clock, no I/O).

The world keeps the active network faults here.  After every change the
relay is configured afresh from the scenario's base plus every active fault,
in the order they were applied: faults on the same scope compose (a loss
fault and a delay fault on all links both hold; where two set the same
field, the later one wins), and clearing one restores exactly what the
others imply.  The most specific scope wins per field (link over agent over
all links, as :class:`world.link.LinkModel` resolves them).  Partitions and
isolations all hold at once: a copy is cut if any of them separates its two
ends.  Of several range faults, the last applied holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from swarm.faults import Fault, FaultError
from world.link import Node
from world.relay import Relay


def link_override(fault: Fault) -> dict[str, Any]:
    """The LinkParams fields a network fault sets."""
    p = fault.params
    kind = fault.kind.removeprefix("target-")
    if kind == "loss":
        return {"loss": p["p"]}
    if kind == "burst":
        return {"ge_p_gb": p["p_gb"], "ge_p_bg": p["p_bg"], "ge_loss_bad": p["loss_bad"], "ge_loss_good": p["loss_good"]}
    if kind == "delay":
        return {"delay": p["delay"], "jitter": p["jitter"], **({"jitter_dist": p["dist"]} if "dist" in p else {})}
    if kind == "duplicate":
        return {"duplicate": p["p"]}
    if kind == "reorder":
        return {"reorder": True}
    if kind == "rate":
        return {"rate_limit": p["limit"], "rate_burst": p["burst"]}
    return {}


@dataclass
class Active:
    fault: Fault
    applied_at: float

    @property
    def clear_at(self) -> float | None:
        return None if self.fault.duration is None else self.applied_at + self.fault.duration


class NetworkFaults:
    """Active network faults of one world, applied onto its :class:`Relay`."""

    def __init__(self, relay: Relay, base_range: float) -> None:
        self.relay = relay
        self.base_range = base_range
        self.active: dict[str, Active] = {}

    def apply(self, fault: Fault, now: float) -> None:
        if fault.owner != "world":
            raise FaultError(f"{fault.kind} is not a network fault")
        if not fault.id:
            raise FaultError("a fault needs an id to be applied")
        if fault.id in self.active:
            raise FaultError(f"fault {fault.id} is already active")
        self.active[fault.id] = Active(fault, now)
        self._configure()

    def clear(self, ident: str) -> Fault:
        if ident not in self.active:
            raise FaultError(f"no active network fault {ident!r} (active: {', '.join(self.active) or 'none'})")
        fault = self.active.pop(ident).fault
        self._configure()
        return fault

    def due(self, now: float) -> list[str]:
        """Ids of the faults whose duration is over at ``now``."""
        return [i for i, a in self.active.items() if a.clear_at is not None and a.clear_at <= now]

    def next_clear(self) -> float | None:
        times = [a.clear_at for a in self.active.values() if a.clear_at is not None]
        return min(times) if times else None

    def _configure(self) -> None:
        model = self.relay.link_model
        model.clear_overrides()
        merged: dict[tuple[str, Any], dict[str, Any]] = {}
        comm_range = self.base_range
        partitions: list[dict[int, int]] = []  # each: agent -> group index
        blackout_all = False
        blackout: set[int] = set()
        for a in self.active.values():
            f = a.fault
            if f.kind == "range":
                comm_range = f.params["d"]
            elif f.kind == "partition":
                partitions.append({a: k for k, g in enumerate(f.params["groups"]) for a in g})
            elif f.kind == "isolate":
                partitions.append({f.agent: 0})  # type: ignore[dict-item]
            elif f.kind == "target-blackout":
                if f.agent is None:
                    blackout_all = True
                else:
                    blackout.add(f.agent)
            else:
                target = f.kind.startswith("target-")
                slot = ("target", f.agent) if target else (f.scope, f.link or f.agent)
                merged.setdefault(slot, {}).update(link_override(f))
        for (scope, where), fields in merged.items():
            if scope == "target":
                if where is None:
                    model.set_target(fields)
                else:
                    model.set_link("target", where, fields)
            elif scope == "all":
                model.set_all(fields)
            elif scope == "agent":
                model.set_agent(where, fields)
            else:
                model.set_link(where[0], where[1], fields)
        self.relay.comm_range = comm_range

        def blocked(src: Node, dst: int) -> str | None:
            if src == "target":
                return "blackout" if blackout_all or dst in blackout else None
            # Every active partition cuts the links between its groups; the agents
            # a partition does not name form one more group of their own.
            for group_of in partitions:
                if group_of.get(src, -1) != group_of.get(dst, -1):  # type: ignore[arg-type]
                    return "partition"
            return None

        self.relay.blocked = blocked if (partitions or blackout_all or blackout) else None
