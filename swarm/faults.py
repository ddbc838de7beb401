"""The fault vocabulary: one description of a fault, live or from a scenario.

A fault is a flat table, the same in a scenario's ``[[faults]]`` timeline, in
the JSON of the live control channel, and (as words) on the command line::

    {"kind": "loss", "p": 0.3, "agent": 2, "for": 5.0}        # TOML / JSON
    swarm fault runs/X loss 0.3 --agent 2 --for 5              # command line

Common fields: ``kind``; ``for`` (seconds of simulated time after which it is
cleared on its own; optional); ``at`` (scripted faults only: when to apply);
``agent`` (the scope: one agent) and ``link`` ([i, j], one directed link).
Without a scope a network fault applies to all links.

Kinds (positional words on the command line in the order given; any field
also as ``name=value``):

=================  ===============================  ========================
kind               fields                           applied by
=================  ===============================  ========================
loss               p                                world (links)
burst              p_gb, p_bg=0.2, loss_bad=1.0     world (Gilbert-Elliott)
delay              delay, jitter=0, dist=uniform    world
duplicate          p                                world
reorder            (none)                           world
rate               limit (copies/s), burst=1        world
range              d (metres)                       world
partition          groups (e.g. 1,2 3)              world
isolate            agent                            world
target-blackout    (none)                           world (target link)
target-delay       delay, jitter=0                  world (target link)
target-loss        p                                world (target link)
kill               agent                            launcher (SIGKILL)
pause              agent (needs ``for``)            launcher (SIGSTOP/SIGCONT)
restart            agent                            launcher (from last pose)
slow               agent, rate (Hz)                 agent
skew               agent, offset (s)                agent (clock offset)
disturb            velocity [vx, vy, vz]            agent(s): u_d added
=================  ===============================  ========================

``kill`` and ``restart`` happen at once and take no ``for``; ``pause`` needs
one.  A partition's unnamed agents form one more group; ``isolate I`` is the
partition ``I | everyone else``; both drop with reason ``partition``.

This module only parses and validates (pure); the world, the launcher and
the agents apply what they own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from swarm.expr import ExpressionError, VectorExpression


class FaultError(ValueError):
    """A fault request that cannot be applied; the message says which field and why."""


# kind -> (owner, [(field, type, default or REQUIRED)], scopes allowed)
REQUIRED = object()
_P = "prob"
KINDS: dict[str, tuple[str, list[tuple[str, str, Any]], set[str]]] = {
    "loss": ("world", [("p", _P, REQUIRED)], {"all", "agent", "link"}),
    "burst": (
        "world",
        [("p_gb", _P, REQUIRED), ("p_bg", _P, 0.2), ("loss_bad", _P, 1.0), ("loss_good", _P, 0.0)],
        {"all", "agent", "link"},
    ),
    "delay": (
        "world",
        [("delay", "nonneg", REQUIRED), ("jitter", "nonneg", 0.0), ("dist", "dist", "uniform")],
        {"all", "agent", "link"},
    ),
    "duplicate": ("world", [("p", _P, REQUIRED)], {"all", "agent", "link"}),
    "reorder": ("world", [], {"all", "agent", "link"}),
    "rate": ("world", [("limit", "pos", REQUIRED), ("burst", "pos", 1.0)], {"all", "agent", "link"}),
    "range": ("world", [("d", "pos", REQUIRED)], {"all"}),
    "partition": ("world", [("groups", "groups", REQUIRED)], {"all"}),
    "isolate": ("world", [], {"agent"}),
    "target-blackout": ("world", [], {"all", "agent"}),
    "target-delay": ("world", [("delay", "nonneg", REQUIRED), ("jitter", "nonneg", 0.0)], {"all", "agent"}),
    "target-loss": ("world", [("p", _P, REQUIRED)], {"all", "agent"}),
    "kill": ("launcher", [], {"agent"}),
    "pause": ("launcher", [], {"agent"}),
    "restart": ("launcher", [], {"agent"}),
    "slow": ("agent", [("rate", "pos", REQUIRED)], {"agent"}),
    "skew": ("agent", [("offset", "float", REQUIRED)], {"agent"}),
    "disturb": ("agent", [("velocity", "vec3expr", REQUIRED)], {"all", "agent"}),
}
# The command line puts the agent of these kinds first: "kill 3", "slow 2 10".
AGENT_FIRST = {"isolate", "kill", "pause", "restart", "slow", "skew"}
COMMON = {"kind", "for", "at", "agent", "link", "id"}


@dataclass(frozen=True)
class Fault:
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    agent: int | None = None
    link: tuple[int, int] | None = None
    duration: float | None = None
    at: float | None = None
    id: str = ""

    @property
    def owner(self) -> str:
        return KINDS[self.kind][0]

    @property
    def scope(self) -> str:
        return "link" if self.link else "agent" if self.agent is not None else "all"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"kind": self.kind, **self.params}
        if self.agent is not None:
            out["agent"] = self.agent
        if self.link is not None:
            out["link"] = list(self.link)
        if self.duration is not None:
            out["for"] = self.duration
        if self.at is not None:
            out["at"] = self.at
        if self.id:
            out["id"] = self.id
        return out

    def describe(self) -> str:
        values = " ".join(f"{k}={_show(v)}" for k, v in self.params.items())
        if self.kind.startswith("target-"):
            where = "the target link of " + ("every agent" if self.agent is None else f"agent {self.agent}")
        else:
            where = {
                "all": "all links" if self.owner == "world" else "all agents",
                "agent": f"agent {self.agent}" if self.owner != "world" else f"links of agent {self.agent}",
                "link": f"link {self.link[0]}->{self.link[1]}" if self.link else "",
            }[self.scope]
        text = f"{self.kind}{' ' + values if values else ''} on {where}"
        return text + (f" for {self.duration:g} s" if self.duration is not None else "")

    def with_id(self, ident: str) -> Fault:
        return Fault(self.kind, self.params, self.agent, self.link, self.duration, self.at, ident)


def _show(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ",".join(_show(x) for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def from_dict(raw: Any, where: str = "fault", *, n_agents: int | None = None, scripted: bool = False) -> Fault:
    """Validate a fault table (TOML or JSON); ``n_agents`` checks agent ids."""
    if not isinstance(raw, dict):
        raise FaultError(f"{where}: expected a table with a 'kind', got {raw!r}")
    kind = raw.get("kind")
    if not isinstance(kind, str) or kind not in KINDS:  # (a list or table is not hashable: check the type first)
        raise FaultError(f"{where}: unknown fault kind {kind!r} (kinds: {', '.join(KINDS)})")
    _, spec, scopes = KINDS[kind]
    names = [name for name, _, _ in spec]  # in the table's order, for the message
    for key in raw:
        if key not in names and key not in COMMON:
            raise FaultError(f"{where}: {kind} has no field {key!r} (fields: {', '.join([*names, 'agent', 'link', 'for', 'at'])})")
    params = {}
    for name, typ, default in spec:
        if name in raw:
            params[name] = _value(f"{where}.{name}", raw[name], typ, n_agents)
        elif default is REQUIRED:
            raise FaultError(f"{where}: {kind} needs {name!r}")
        else:
            params[name] = default
    agent = _agent(f"{where}.agent", raw["agent"], n_agents) if raw.get("agent") is not None else None
    link = None
    if raw.get("link") is not None:
        pair = raw["link"]
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise FaultError(f"{where}.link: expected [i, j], got {pair!r}")
        link = (_agent(f"{where}.link", pair[0], n_agents), _agent(f"{where}.link", pair[1], n_agents))
        if link[0] == link[1]:
            raise FaultError(f"{where}.link: a link joins two different agents, got {link[0]} -> {link[1]}")
        if agent is not None:
            raise FaultError(f"{where}: give either agent or link, not both")
    scope = "link" if link else "agent" if agent is not None else "all"
    if scope not in scopes:
        if scopes == {"agent"} and scope == "all":
            example = f"'{kind} 2'" if kind in AGENT_FIRST else "--agent 2"
            raise FaultError(f"{where}: {kind} needs an agent (field 'agent'; on the command line e.g. {example})")
        need = " or ".join({"all": "all links", "agent": "one agent", "link": "one link"}[s] for s in ("all", "agent", "link") if s in scopes)
        raise FaultError(f"{where}: {kind} applies to {need}, not to {'one ' + scope if scope != 'all' else 'all links'}")
    duration = _value(f"{where}.for", raw["for"], "pos", n_agents) if raw.get("for") is not None else None
    if kind == "pause" and duration is None:
        raise FaultError(f"{where}: pause needs a duration ('for', --for T): the agent is resumed after it")
    if kind in ("kill", "restart") and duration is not None:
        raise FaultError(f"{where}: {kind} happens at once and has no duration ('for'); "
                         + ("restart the agent later with a restart fault" if kind == "kill" else "kill it with a kill fault"))
    at = None
    if scripted:
        if raw.get("at") is None:
            raise FaultError(f"{where}: a scripted fault needs 'at' (simulated seconds)")
        at = _value(f"{where}.at", raw["at"], "nonneg", n_agents)
    elif raw.get("at") is not None:
        raise FaultError(f"{where}: 'at' is only for a scenario's [[faults]] timeline")
    ident = str(raw.get("id", ""))
    return Fault(kind, params, agent, link, duration, at, ident)


def _agent(where: str, value: Any, n_agents: int | None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise FaultError(f"{where}: expected an agent id, got {value!r}")
    if value < 1 or (n_agents is not None and value > n_agents):
        raise FaultError(f"{where}: no agent {value}" + (f" (agents are 1..{n_agents})" if n_agents else ""))
    return value


def _value(where: str, value: Any, typ: str, n_agents: int | None) -> Any:
    if typ in ("prob", "nonneg", "pos", "float"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise FaultError(f"{where}: expected a number, got {value!r}")
        v = float(value)
        if typ == "prob" and not 0.0 <= v <= 1.0:
            raise FaultError(f"{where}: expected a probability in [0, 1], got {value!r}")
        if typ == "nonneg" and v < 0:
            raise FaultError(f"{where}: expected a number >= 0, got {value!r}")
        if typ == "pos" and v <= 0:
            raise FaultError(f"{where}: expected a number > 0, got {value!r}")
        return v
    if typ == "dist":
        if value not in ("uniform", "normal"):
            raise FaultError(f"{where}: expected uniform or normal, got {value!r}")
        return value
    if typ == "groups":
        if not isinstance(value, list) or len(value) < 1 or not all(isinstance(g, list) and g for g in value):
            raise FaultError(f"{where}: expected groups of agent ids, e.g. [[1, 2], [3]], got {value!r}")
        seen: set[int] = set()
        groups = []
        for g in value:
            ids = {_agent(where, a, n_agents) for a in g}
            if seen & ids:
                raise FaultError(f"{where}: agent {min(seen & ids)} is in two groups")
            seen |= ids
            groups.append(sorted(ids))
        return groups
    if typ == "vec3expr":
        try:
            VectorExpression(value, where)
        except ExpressionError as exc:
            raise FaultError(str(exc)) from None
        return [v if isinstance(v, str) else float(v) for v in value]
    raise AssertionError(typ)


def from_words(
    words: list[str], *, agent: int | None = None, link: str | None = None, duration: float | None = None,
    n_agents: int | None = None,
) -> Fault:
    """Parse the command line form: ``KIND [values...] [name=value ...]``."""
    if not words:
        raise FaultError(f"no fault given (kinds: {', '.join(KINDS)})")
    kind, rest = words[0], words[1:]
    if kind not in KINDS:
        raise FaultError(f"unknown fault kind {kind!r} (kinds: {', '.join(KINDS)})")
    raw: dict[str, Any] = {"kind": kind}
    positional = [w for w in rest if "=" not in w]
    for w in rest:
        if "=" in w:
            key, _, text = w.partition("=")
            raw[key] = _word(text)
    if kind in AGENT_FIRST and positional:
        raw["agent"] = _word(positional.pop(0))
    names = [name for name, _, _ in KINDS[kind][1]]
    if kind == "partition":
        raw["groups"] = [[_word(a) for a in g.split(",") if a] for g in positional]
        positional = []
    elif kind == "disturb" and positional:
        raw["velocity"] = [_word(v) for v in positional]
        positional = []
    if len(positional) > len(names):
        raise FaultError(f"{kind}: too many values {positional[len(names):]} (takes: {', '.join(names) or 'none'})")
    for name, text in zip(names, positional):
        raw[name] = _word(text)
    if agent is not None:
        if raw.get("agent") is not None and raw["agent"] != agent:
            raise FaultError(f"{kind}: agent given twice ({raw['agent']} and --agent {agent})")
        raw["agent"] = agent
    if link is not None:
        i, sep, j = link.partition(":")
        if not sep:
            i, sep, j = link.partition("->")
        try:
            raw["link"] = [int(i), int(j)]
        except ValueError:
            raise FaultError(f"--link {link!r}: expected I:J, e.g. --link 1:2") from None
    if duration is not None:
        raw["for"] = duration
    return from_dict(raw, kind, n_agents=n_agents)


def _word(text: str) -> Any:
    """A command-line value: int, float, or the text itself (expressions, names)."""
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def timeline(raw: Any, n_agents: int) -> list[Fault]:
    """A scenario's ``[[faults]]`` list, validated, in time order."""
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise FaultError("[[faults]] must be a list of tables")
    faults = [from_dict(item, f"faults[{k}]", n_agents=n_agents, scripted=True) for k, item in enumerate(raw)]
    return sorted(faults, key=lambda f: f.at or 0.0)
