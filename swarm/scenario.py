"""Scenarios: TOML files that say what to run, read by the simulator and the emulator.

A scenario has the sections ``[time]``, ``[law]``, ``[target]``, ``[agents]``,
``[disturbance]``, ``[network]`` (read by the emulator's world, ignored by the
ideal simulator), ``[sim]`` (read by the ideal simulator only) and a
``[[faults]]`` timeline.  Every field has a default, so a file names only what
differs; :data:`SCHEMA` is the list, and ``swarm scenarios --fields`` prints it.

Any field can be overridden as ``section.key=value`` (``--set`` on the command
line); the value is read as TOML (``law.k3=0``, ``agents.positions=[[0,1,0]]``)
or else taken as a string (``sim.mode=sampled``).  Every error names the field.
"""

from __future__ import annotations

import copy
import logging
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from swarm.expr import ExpressionError, VectorExpression
from swarm.law import LawParams, LogBarrier

log = logging.getLogger(__name__)


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the field."""


# section -> key -> (default, kind, help).  Kinds: float, pos (float > 0), nonneg,
# prob, int, bool, str, vec3, vec3expr, positions, choice:a|b.
SCHEMA: dict[str, dict[str, tuple[Any, str, str]]] = {
    "time": {
        "duration": (20.0, "pos", "simulated seconds to run"),
        "control_rate": (50.0, "pos", "agents' control rate in Hz (zero-order hold between ticks)"),
        "scale": (1.0, "pos", "emulator only: simulated seconds per wall-clock second"),
        "phase": (
            "aligned", "choice:aligned|spread|random",
            "agents' tick phases: aligned (all at k/f), spread (agent i at k/f + (i-1)/(n f)), random (seeded)",
        ),
        "phase_seed": (0, "int", "seed of the random tick phases (time.phase = random)"),
        "clock": (
            "wall", "choice:wall|virtual",
            "emulator only: wall (real time, time.scale) or virtual (advanced by the world's grants: "
            "deterministic, as fast as the machine allows)",
        ),
    },
    "law": {
        "alpha": ([1.0, 0.0, 0.0], "vec3", "normal of the target plane (normalised)"),
        "rho": (1.0, "pos", "circle radius in m"),
        "delta0": (0.2, "pos", "minimum inter-agent distance in m (for checks and metrics)"),
        "d": (0.5, "pos", "communication range in m: a_ij = 1 iff ||p_i - p_j|| <= d"),
        "delta": (0.2, "pos", "barrier radius in pseudo-distance ||phi_i - phi_j||"),
        "k0": (3.0, "float", "angular speed gain of the circulation"),
        "k1": (2.0, "pos", "gain towards the target plane"),
        "k2": (8.0, "pos", "gain towards the circle radius"),
        "k3": (2.0, "nonneg", "collision-avoidance gain (0 switches it off)"),
        "barrier_guard": (0.25, "pos", "repulsion saturates below x = delta^2 (1 + guard)"),
        "u_max": (0.0, "nonneg", "speed limit |u| <= u_max in m/s; 0 = off (the paper's law)"),
    },
    "target": {
        "position": ([0.0, 0.0, 0.0], "vec3", "initial target position in m"),
        "velocity": (["0", "0", "0"], "vec3expr", "target velocity, numbers or expressions of t"),
        "rate": (50.0, "pos", "emulator only: target state publish rate in Hz"),
    },
    "agents": {
        "positions": ([], "positions", "explicit initial positions [[x,y,z], ...]"),
        "count": (0, "int", "number of agents placed at random when no positions are given"),
        "seed": (1, "int", "seed of the random placement"),
        "spread": (3.0, "pos", "random placement: half-width of the box around the target in m"),
        "freshness": (0.1, "pos", "emulator only: a neighbour counts if heard within this many s"),
    },
    "disturbance": {
        "velocity": (["0", "0", "0"], "vec3expr", "velocity disturbance u_d added to every agent"),
        "start": (0.0, "nonneg", "time from which the disturbance applies, in s"),
    },
    # Every field but seed and target_* is a world.link.LinkParams field of the same name.
    "network": {
        "seed": (0, "int", "seed of the world's random generator (delay and loss): same seed, same network"),
        "delay": (0.0, "nonneg", "constant one-way delay in s"),
        "jitter": (0.0, "nonneg", "delay jitter in s (half-width for uniform, std for normal); delays clip at 0"),
        "jitter_dist": ("uniform", "choice:uniform|normal", "jitter distribution"),
        "loss": (0.0, "prob", "Bernoulli loss probability per message copy"),
        "ge_p_gb": (0.0, "prob", "Gilbert-Elliott burst loss: P(good -> bad) per copy; 0 = off"),
        "ge_p_bg": (0.5, "prob", "Gilbert-Elliott: P(bad -> good) per copy (mean burst = 1/ge_p_bg copies)"),
        "ge_loss_good": (0.0, "prob", "Gilbert-Elliott: loss probability in the good state"),
        "ge_loss_bad": (1.0, "prob", "Gilbert-Elliott: loss probability in the bad state"),
        "range_loss": ("off", "choice:off|log_distance", "distance-dependent loss on top of the hard range d"),
        "range_d50": (1.0, "pos", "log_distance: distance in m with 50% loss"),
        "range_n": (2.0, "pos", "log_distance: path-loss exponent (steepness)"),
        "range_sigma_db": (4.0, "nonneg", "log_distance: shadowing std in dB (0 = hard step at range_d50)"),
        "reorder": (False, "bool", "allow copies on one link to overtake each other (else FIFO per link)"),
        "duplicate": (0.0, "prob", "probability that a copy is delivered twice"),
        "rate_limit": (0.0, "nonneg", "copies per second admitted per directed link; 0 = unlimited"),
        "rate_burst": (1.0, "pos", "token-bucket depth of the rate limit, in copies"),
        "target_delay": (0.0, "nonneg", "delay of the target-state link in s"),
        "target_loss": (0.0, "prob", "loss probability of the target-state link"),
    },
    "sim": {
        "mode": ("continuous", "choice:continuous|sampled", "ideal simulator: continuous ODE or sampled law"),
        "step": (0.001, "pos", "continuous mode: RK4 step in s"),
        "record_rate": (100.0, "pos", "samples per second written to the run directory"),
    },
}
TOP_LEVEL = {"name": ("", "str", ""), "description": ("", "str", "")}


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.  ``raw`` is the resolved table, as written to a run."""

    name: str
    description: str
    raw: dict[str, Any]
    positions: np.ndarray  # (n, 3) initial agent positions
    law: LawParams
    target_velocity: VectorExpression
    disturbance: VectorExpression

    @property
    def n(self) -> int:
        return len(self.positions)

    def __getitem__(self, dotted: str) -> Any:
        section, key = dotted.split(".", 1)
        return self.raw[section][key]

    @property
    def duration(self) -> float:
        return float(self.raw["time"]["duration"])

    @property
    def control_dt(self) -> float:
        return 1.0 / float(self.raw["time"]["control_rate"])

    @property
    def phase_offsets(self) -> np.ndarray:
        """Each agent's tick offset in [0, 1/f) seconds (time.phase): agent i ticks at k/f + offset[i-1].

        Independent clocks, as real robots have them: ``spread`` staggers the
        agents evenly over one period, ``random`` draws the offsets from
        ``time.phase_seed``; ``aligned`` (all zero) is the paper's synchronous law.
        """
        dt, n, phase = self.control_dt, self.n, self.raw["time"]["phase"]
        if phase == "spread":
            return np.arange(n) * (dt / n)
        if phase == "random":
            return np.random.default_rng(self.raw["time"]["phase_seed"]).uniform(0.0, dt, n)
        return np.zeros(n)

    @property
    def target_position0(self) -> np.ndarray:
        return np.asarray(self.raw["target"]["position"], dtype=float)

    @property
    def comm_range(self) -> float:
        return float(self.raw["law"]["d"])

    def disturbance_at(self, t: float) -> np.ndarray:
        """u_d(t): the disturbance velocity, zero before its start time."""
        if t < self.raw["disturbance"]["start"]:
            return np.zeros(3)
        return np.asarray(self.disturbance(t), dtype=float)

    def to_toml(self) -> str:
        return dumps_toml(self.raw)


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("swarm") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load(source: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path, and apply overrides."""
    text, where = _read_source(source)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    raw = apply_overrides(raw, overrides or [])
    try:
        return from_dict(raw)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def _read_source(source: str | Path) -> tuple[str, str]:
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        try:
            return path.read_text(encoding="utf-8"), str(path)
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario file {path}: {exc.strerror}") from None
        except UnicodeDecodeError:
            raise ScenarioError(f"{path}: not a UTF-8 text file") from None
    names = builtin_names()
    if str(source) not in names:
        raise ScenarioError(f"no scenario file or built-in scenario named {source!r} (built-ins: {', '.join(names)})")
    return (resources.files("swarm") / "scenarios" / f"{source}.toml").read_text(encoding="utf-8"), f"built-in {source}"


def apply_overrides(raw: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``raw`` with each ``section.key=value`` applied."""
    raw = copy.deepcopy(raw)
    for item in overrides:
        dotted, sep, text = item.partition("=")
        dotted = dotted.strip()
        if not sep or "." not in dotted:
            raise ScenarioError(f"override {item!r}: expected section.key=value, e.g. law.k3=0")
        section, key = dotted.split(".", 1)
        if section not in SCHEMA or key not in SCHEMA[section]:
            raise ScenarioError(f"override {item!r}: unknown field {dotted!r}{_suggest(section, key)}")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        table = raw.setdefault(section, {})
        if not isinstance(table, dict):
            raise ScenarioError(f"override {item!r}: [{section}] must be a table, got {table!r}")
        table[key] = value
    return raw


def _suggest(section: str, key: str) -> str:
    if section not in SCHEMA:
        return f" (sections: {', '.join(SCHEMA)})"
    return f" (fields of [{section}]: {', '.join(SCHEMA[section])})"


def from_dict(raw: dict[str, Any]) -> Scenario:
    """Validate a scenario table, fill defaults, and build the :class:`Scenario`."""
    resolved: dict[str, Any] = {}
    for key, value in raw.items():
        if key in TOP_LEVEL:
            if not isinstance(value, str):
                raise ScenarioError(f"field {key!r}: expected a string, got {value!r}")
            resolved[key] = value
        elif key == "faults":
            resolved[key] = value  # validated below, once the number of agents is known
        elif key not in SCHEMA:
            raise ScenarioError(f"unknown section [{key}]{_suggest(key, '')}")
        elif not isinstance(value, dict):
            raise ScenarioError(f"[{key}] must be a table, got {value!r}")
    for section, fields in SCHEMA.items():
        given = raw.get(section, {})
        for key in given:
            if key not in fields:
                raise ScenarioError(f"unknown field '{section}.{key}'{_suggest(section, key)}")
        resolved[section] = {
            key: _check(f"{section}.{key}", given.get(key, default), kind) for key, (default, kind, _) in fields.items()
        }
    resolved.setdefault("name", "")
    resolved.setdefault("description", "")

    lw = resolved["law"]
    try:
        law = LawParams(
            alpha=tuple(lw["alpha"]),
            rho=lw["rho"],
            k0=lw["k0"],
            k1=lw["k1"],
            k2=lw["k2"],
            k3=lw["k3"],
            barrier=LogBarrier(lw["delta"], lw["barrier_guard"]),
            u_max=lw["u_max"] or None,
        )
        velocity = VectorExpression(resolved["target"]["velocity"], "target.velocity")
        disturbance = VectorExpression(resolved["disturbance"]["velocity"], "disturbance.velocity")
    except (ValueError, ExpressionError) as exc:
        raise ScenarioError(str(exc)) from None
    if resolved["law"]["delta0"] >= resolved["law"]["d"]:
        raise ScenarioError(
            f"law.delta0 ({resolved['law']['delta0']}) must be below the range law.d ({resolved['law']['d']})"
        )
    _check_network(resolved["network"])
    positions = _initial_positions(resolved, law)
    from swarm.faults import FaultError, timeline

    try:
        timeline(resolved.get("faults"), len(positions))
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None
    resolved["agents"]["positions"] = positions.tolist()
    resolved["agents"]["count"] = len(positions)
    scenario = Scenario(
        name=resolved["name"],
        description=resolved["description"],
        raw=resolved,
        positions=positions,
        law=law,
        target_velocity=velocity,
        disturbance=disturbance,
    )
    for warning in assumption_warnings(scenario):
        log.warning("%s", warning)
    return scenario


def link_fields(network: dict[str, Any]) -> dict[str, Any]:
    """The [network] fields that are world.link.LinkParams fields."""
    return {k: v for k, v in network.items() if k != "seed" and not k.startswith("target_")}


def _check_network(network: dict[str, Any]) -> None:
    from world.link import LinkParams  # the world owns the link model; validate with it

    try:
        LinkParams(**link_fields(network))
    except (TypeError, ValueError) as exc:
        raise ScenarioError(str(exc).replace("link.", "network.")) from None


def _check(field: str, value: Any, kind: str) -> Any:
    def fail(expected: str) -> ScenarioError:
        return ScenarioError(f"field {field!r}: expected {expected}, got {value!r}")

    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise fail("a finite number")
        return float(v)

    if kind == "float":
        return number(value)
    if kind in ("pos", "nonneg", "prob"):
        v = number(value)
        if kind == "pos" and v <= 0:
            raise fail("a number > 0")
        if kind == "nonneg" and v < 0:
            raise fail("a number >= 0")
        if kind == "prob" and not 0 <= v <= 1:
            raise fail("a probability in [0, 1]")
        return v
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise fail("a whole number >= 0")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise fail("true or false")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise fail("a string")
        return value
    if kind.startswith("choice:"):
        options = kind[7:].split("|")
        if value not in options:
            raise fail(f"one of {', '.join(options)}")
        return value
    if kind == "vec3":
        if not isinstance(value, list) or len(value) != 3:
            raise fail("a list of 3 numbers")
        return [number(v) for v in value]
    if kind == "vec3expr":
        if not isinstance(value, list) or len(value) != 3:
            raise fail("a list of 3 numbers or expression strings")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float, str)):
                raise fail("a list of 3 numbers or expression strings")
        return [v if isinstance(v, str) else float(v) for v in value]
    if kind == "positions":
        if not isinstance(value, list) or not all(isinstance(p, list) and len(p) == 3 for p in value):
            raise fail("a list of [x, y, z] positions")
        return [[number(v) for v in p] for p in value]
    raise AssertionError(f"unknown kind {kind}")


def _initial_positions(resolved: dict[str, Any], law: LawParams) -> np.ndarray:
    agents = resolved["agents"]
    if agents["positions"]:
        if agents["count"] and agents["count"] != len(agents["positions"]):
            raise ScenarioError(
                f"agents.count ({agents['count']}) disagrees with the {len(agents['positions'])} agents.positions"
            )
        return np.asarray(agents["positions"], dtype=float)
    if agents["count"] < 1:
        raise ScenarioError("[agents]: give either positions = [[x, y, z], ...] or count = N (random placement)")
    return random_placement(
        agents["count"],
        np.random.default_rng(agents["seed"]),
        target=np.asarray(resolved["target"]["position"]),
        spread=agents["spread"],
        law=law,
        delta0=resolved["law"]["delta0"],
        d=resolved["law"]["d"],
    )


def random_placement(
    n: int, rng: np.random.Generator, *, target: np.ndarray, spread: float, law: LawParams, delta0: float, d: float
) -> np.ndarray:
    """Place ``n`` agents uniformly in a box around the target, satisfying Assumption 1.

    Each agent is redrawn until it keeps ``||P_alpha p_it|| >= eps`` with
    ``eps = delta0 / delta`` (so that delta >= delta0 / min(eps, rho) holds when
    rho >= eps), a pseudo-distance above delta to every placed agent, and a true
    distance above ``delta0``.
    """
    from swarm.law import bearing  # local: only random placement needs it

    delta = law.barrier.delta
    eps = max(delta0 / delta, 1e-3)
    if law.rho < eps:
        raise ScenarioError(
            f"random placement cannot satisfy Assumption 1: law.rho ({law.rho}) < delta0/delta ({eps:.3g})"
        )
    placed: list[np.ndarray] = []
    for _ in range(20000):
        if len(placed) == n:
            break
        p = target + rng.uniform(-spread, spread, size=3)
        phi, radial, _, _ = bearing(p, target, law)
        if radial[0] < eps:
            continue
        if placed:
            others = np.asarray(placed)
            phis, _, _, _ = bearing(others, target, law)
            if np.min(np.linalg.norm(phis - phi, axis=1)) <= delta * 1.05:
                continue
            if np.min(np.linalg.norm(others - p, axis=1)) <= delta0:
                continue
        placed.append(p)
    if len(placed) < n:
        raise ScenarioError(
            f"random placement: could not place {n} agents with pseudo-distance > delta = {delta} "
            f"(at most about {int(2 * np.pi / delta)} fit around a circle); lower agents.count or law.delta"
        )
    return np.asarray(placed)


def assumption_warnings(scenario: Scenario) -> list[str]:
    """Check the paper's Assumption 1 on the initial state; one message per failure."""
    from swarm.law import bearing

    law = scenario.law
    delta, delta0 = law.barrier.delta, scenario.raw["law"]["delta0"]
    phi, radial, _, _ = bearing(scenario.positions, scenario.target_position0, law)
    warnings = []
    eps = float(radial.min())
    if eps <= law.axis_eps:
        warnings.append(f"Assumption 1: agent {int(radial.argmin()) + 1} starts on the target's axis")
    elif delta < delta0 / min(eps, law.rho):
        warnings.append(
            f"Assumption 1: delta = {delta} < delta0 / min(eps, rho) = {delta0} / min({eps:.4g}, {law.rho}) "
            f"= {delta0 / min(eps, law.rho):.4g}; collision avoidance is not guaranteed"
        )
    n = scenario.n
    for i in range(n):
        for j in range(i + 1, n):
            pd = float(np.linalg.norm(phi[i] - phi[j]))
            if pd <= delta:
                warnings.append(
                    f"Assumption 1: agents {i + 1} and {j + 1} start with ||phi_i - phi_j|| = {pd:.4g} <= delta = {delta}"
                )
    return warnings


_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(s: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped
    (a raw newline, say from a multi-line description, is not allowed in one)."""
    out = []
    for c in s:
        if c in _TOML_ESCAPES:
            out.append(_TOML_ESCAPES[c])
        elif ord(c) < 0x20 or ord(c) == 0x7F:
            out.append(f"\\u{ord(c):04x}")
        else:
            out.append(c)
    return '"' + "".join(out) + '"'


def dumps_toml(table: dict[str, Any]) -> str:
    """Write a scenario table as TOML (the subset scenarios use)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return _toml_string(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    lines = [f"{k} = {value(v)}" for k, v in table.items() if not isinstance(v, (dict, list)) or k == "name"]
    for section, fields in table.items():
        if isinstance(fields, dict):
            lines.append(f"\n[{section}]")
            lines.extend(f"{k} = {value(v)}" for k, v in fields.items())
    for item in table.get("faults", []) or []:
        lines.append("\n[[faults]]")
        lines.extend(f"{k} = {value(v)}" for k, v in item.items())
    return "\n".join(lines) + "\n"
