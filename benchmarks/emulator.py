"""Benchmark the emulator: control rate, lateness, relay overhead, start-up time, memory.

For each n it runs ``swarm run`` (paper-case2's law, agents placed at random
to satisfy Assumption 1, 50 Hz, a configured link delay) as a real
subprocess, samples every process's memory while it runs, then reads the
run's logs:

* achieved control rate: ticks per simulated second, per agent (median over agents);
* tick lateness: how late each tick started, wall milliseconds (p50/p99 over all ticks);
* relay overhead beyond the configured delay, end to end: receiver's t_recv -
  sender's t_sent - configured delay, from the agents' rx lists, and its three
  legs: agent -> world, the world's queue (publish time - due time), world -> agent;
* time from command to all-ready (every liveliness token seen), from the manifest;
* memory per process: resident set (RSS) and unique set (USS), median per role.

Beside it, the floor: raw Zenoh one-hop latency between two processes through
a router on loopback (benchmarks/zenoh_floor.py); the agent -> world -> agent
path is two such hops.

    python -m benchmarks.emulator                 # n = 3, 10, 30; markdown table
    python -m benchmarks.emulator --n 3 10 --duration 5 --json out.json

Run it on an otherwise idle machine; on shared machines quote medians.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from swarm.data import load_run
from swarm.logfile import iter_jsonl


def run_once(
    n: int, duration: float, delay: float, rate: float, workdir: Path, *, comm_range: float, scale: float
) -> dict[str, Any]:
    out = workdir / f"n{n}-scale{scale:g}"
    cmd = [
        sys.executable, "-m", "swarm", "run", "paper-case2", "--quiet", "--out", str(out),
        "--set", "agents.positions=[]", "--set", f"agents.count={n}", "--set", f"time.duration={duration}",
        "--set", f"time.control_rate={rate}", "--set", f"network.delay={delay}",
        "--set", f"law.d={comm_range}", "--set", f"time.scale={scale}",
    ]
    launcher = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    memory: dict[str, list[tuple[float, float]]] = {}
    try:
        parent = psutil.Process(launcher.pid)
        while launcher.poll() is None:
            time.sleep(0.5)
            try:
                procs = [parent, *parent.children(recursive=True)]
            except psutil.NoSuchProcess:
                break
            for p in procs:
                try:
                    info = p.memory_full_info()
                    role = _role(p.cmdline())
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    continue
                memory.setdefault(role, []).append((info.rss / 2**20, info.uss / 2**20))
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    if launcher.returncode != 0:
        raise RuntimeError(f"swarm run (n={n}) exited {launcher.returncode}: {err.decode()[-2000:]}")
    return summarise(out, n, duration, delay, rate, memory)


def _role(cmdline: list[str]) -> str:
    for role in ("agent", "world", "target"):
        if role in cmdline and "-m" in cmdline:
            return role
    return "launcher"


def summarise(out: Path, n: int, duration: float, delay: float, rate: float, memory: dict) -> dict[str, Any]:
    data = load_run(out)
    scale = float(data.scenario["time"]["scale"])
    # Ticks per simulated second over each agent's own span of ticks.
    rates = [(len(a.t) - 1) / (a.t[-1] - a.t[0]) for a in data.agents.values() if len(a.t) > 1]
    late_ms = np.concatenate([a.late for a in data.agents.values()]) / scale * 1000
    # The three legs of every relayed phi copy, in wall ms: agent -> world (the world's receive
    # time minus the sender's stamp), the world's own delay beyond the sampled one (publish time
    # minus due time), world -> receiving agent (its receive time minus the world's publish time).
    sent = {(r["src"], r["seq"]): r for r in iter_jsonl(out / "logs" / "world.jsonl") if r.get("kind") == "sent"}
    copies = {(m["src"], m["seq"], m["dst"]): m for m in data.messages if m.get("outcome") == "delivered" and m["type"] == "phi"}
    e2e, leg_in, leg_world, leg_out = [], [], [], []
    for j, a in data.agents.items():
        for rec in a.records:
            for src, seq, t_sent, t_recv in rec.get("rx", []):
                e2e.append(t_recv - t_sent - delay)
                s, m = sent.get((src, seq)), copies.get((src, seq, j))
                if s is not None and m is not None:
                    leg_in.append(s["t_recv"] - t_sent)
                    leg_world.append(m["overhead"])
                    leg_out.append(t_recv - m["t_delivered"])

    def ms(x: list[float]) -> np.ndarray:
        return np.asarray(x) / scale * 1000

    def pct(x: np.ndarray, q: float) -> float:
        return float(np.percentile(x, q)) if len(x) else float("nan")

    row: dict[str, Any] = {
        "n": n,
        "scale": scale,
        "rate_hz": float(np.median(rates)) * 1.0,
        "rate_target_hz": rate,
        "late_p50_ms": pct(late_ms, 50),
        "late_p99_ms": pct(late_ms, 99),
        "deliveries": len(e2e),
        "ready_s": float(data.manifest.get("ready_after", float("nan"))),
        "memory_mib": {
            role: {"rss": float(np.median([m[0] for m in v])), "uss": float(np.median([m[1] for m in v]))}
            for role, v in sorted(memory.items())
        },
    }
    for name, values in (("e2e", e2e), ("in", leg_in), ("world", leg_world), ("out", leg_out)):
        row[f"overhead_{name}_p50_ms"] = pct(ms(values), 50)
        row[f"overhead_{name}_p99_ms"] = pct(ms(values), 99)
    return row


def floor() -> dict[str, Any] | None:
    """Raw Zenoh one-hop latency through a router (benchmarks/zenoh_floor.py), or None if it fails."""
    with tempfile.NamedTemporaryFile(suffix=".json") as f:
        proc = subprocess.run(
            [sys.executable, "-m", "benchmarks.zenoh_floor", "--topology", "router", "--json", f.name],
            capture_output=True, timeout=120,
        )
        if proc.returncode != 0:
            return None
        text = Path(f.name).read_text() or proc.stdout.decode()
    try:
        return json.loads(text)
    except ValueError:
        return None


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| n | scale | achieved rate (Hz, sim) | tick lateness p50 / p99 | relay overhead beyond the delay, "
        "end to end p50 / p99 | of which agent -> world | world queue | world -> agent | all-ready (s) "
        "| RSS agent / world / launcher (MiB) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    def rss(r: dict[str, Any], role: str) -> str:
        mem = r["memory_mib"]
        return f"{mem[role]['rss']:.0f}" if role in mem else "-"

    def pair(r: dict[str, Any], name: str) -> str:
        return f"{r[f'overhead_{name}_p50_ms']:.2f} / {r[f'overhead_{name}_p99_ms']:.2f}"

    for r in rows:
        lines.append(
            f"| {r['n']} | {r['scale']:g} | {r['rate_hz']:.2f} | {r['late_p50_ms']:.2f} / {r['late_p99_ms']:.2f} "
            f"| {pair(r, 'e2e')} | {pair(r, 'in')} | {pair(r, 'world')} | {pair(r, 'out')} | {r['ready_s']:.2f} "
            f"| {rss(r, 'agent')} / {rss(r, 'world')} / {rss(r, 'launcher')} |"
        )
    return "\n".join(lines) + "\n\n(times in wall milliseconds unless marked; overhead = receive time - send stamp - configured delay)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, nargs="+", default=[3, 10, 30], help="swarm sizes (default 3 10 30)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--delay", type=float, default=0.02, help="configured link delay in s (default 0.02)")
    parser.add_argument("--rate", type=float, default=50.0, help="control rate in Hz (default 50)")
    parser.add_argument(
        "--range", dest="comm_range", type=float, default=10.0,
        help="communication range d in m (default 10: every pair in range, the world's worst case)",
    )
    parser.add_argument("--scale", type=float, nargs="+", default=[1.0], help="time scales to run each n at (default 1)")
    parser.add_argument("--no-floor", action="store_true", help="skip the raw Zenoh latency floor")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            for scale in args.scale:
                print(f"n = {n}, time.scale = {scale:g} ...", file=sys.stderr, flush=True)
                rows.append(
                    run_once(n, args.duration, args.delay, args.rate, Path(tmp), comm_range=args.comm_range, scale=scale)
                )
    print(table(rows))
    base = None if args.no_floor else floor()
    if base is not None:
        for b in base:
            print(
                f"\nFloor: raw Zenoh one hop {b['path']} between two processes: median {b['median_us']:.0f} us, "
                f"p99 {b['p99_us']:.0f} us; the relay path agent -> world -> agent is two such hops."
            )
    if args.json:
        args.json.write_text(json.dumps({"runs": rows, "floor": base}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
