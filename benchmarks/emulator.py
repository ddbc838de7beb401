"""Benchmark the emulator: control rate, lateness, relay overhead, start-up time, memory.

For each n it runs ``swarm run`` (paper-case2's law, agents placed at random
to satisfy Assumption 1, 50 Hz, a configured link delay) as a real
subprocess, samples every process's memory while it runs, then reads the
run's logs:

* achieved control rate: ticks per simulated second, per agent (median over agents);
* tick lateness: how late each tick started, wall milliseconds (p50/p99 over all ticks);
* relay overhead beyond the configured delay, end to end: receiver's t_recv -
  sender's t_sent - configured delay, from the agents' rx lists (two Zenoh hops
  plus the world's queue), and the world's own part (publish time - due time);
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


def run_once(n: int, duration: float, delay: float, rate: float, workdir: Path) -> dict[str, Any]:
    out = workdir / f"n{n}"
    cmd = [
        sys.executable, "-m", "swarm", "run", "paper-case2", "--quiet", "--out", str(out),
        "--set", "agents.positions=[]", "--set", f"agents.count={n}", "--set", f"time.duration={duration}",
        "--set", f"time.control_rate={rate}", "--set", f"network.delay={delay}",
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
    return summarise(load_run(out), n, duration, delay, rate, memory)


def _role(cmdline: list[str]) -> str:
    for role in ("agent", "world", "target"):
        if role in cmdline and "-m" in cmdline:
            return role
    return "launcher"


def summarise(data: Any, n: int, duration: float, delay: float, rate: float, memory: dict) -> dict[str, Any]:
    scale = float(data.scenario["time"]["scale"])
    # Ticks per simulated second over each agent's own span of ticks.
    rates = [(len(a.t) - 1) / (a.t[-1] - a.t[0]) for a in data.agents.values() if len(a.t) > 1]
    late_ms = np.concatenate([a.late for a in data.agents.values()]) / scale * 1000
    e2e = []
    for a in data.agents.values():
        for rec in a.records:
            for src, seq, t_sent, t_recv in rec.get("rx", []):
                e2e.append((t_recv - t_sent) / scale - delay / scale)
    e2e_ms = np.asarray(e2e) * 1000
    world_ms = np.array([m["overhead"] for m in data.messages if m.get("outcome") == "delivered" and m["type"] == "phi"]) / scale * 1000

    def pct(x: np.ndarray, q: float) -> float:
        return float(np.percentile(x, q)) if len(x) else float("nan")

    return {
        "n": n,
        "rate_hz": float(np.median(rates)),
        "rate_target_hz": rate,
        "late_p50_ms": pct(late_ms, 50),
        "late_p99_ms": pct(late_ms, 99),
        "overhead_e2e_p50_ms": pct(e2e_ms, 50),
        "overhead_e2e_p99_ms": pct(e2e_ms, 99),
        "overhead_world_p50_ms": pct(world_ms, 50),
        "overhead_world_p99_ms": pct(world_ms, 99),
        "deliveries": int(len(e2e_ms)),
        "ready_s": float(data.manifest.get("ready_after", float("nan"))),
        "memory_mib": {
            role: {"rss": float(np.median([m[0] for m in v])), "uss": float(np.median([m[1] for m in v]))}
            for role, v in sorted(memory.items())
        },
    }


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
        "| n | achieved rate (Hz) | tick lateness p50 / p99 (ms) | relay overhead end-to-end p50 / p99 (ms) "
        "| world's own part p50 / p99 (ms) | all-ready (s) | RSS agent / world / launcher (MiB) | USS agent (MiB) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        mem = r["memory_mib"]

        def rss(role: str) -> str:
            return f"{mem[role]['rss']:.0f}" if role in mem else "-"

        lines.append(
            f"| {r['n']} | {r['rate_hz']:.2f} | {r['late_p50_ms']:.2f} / {r['late_p99_ms']:.2f} "
            f"| {r['overhead_e2e_p50_ms']:.2f} / {r['overhead_e2e_p99_ms']:.2f} "
            f"| {r['overhead_world_p50_ms']:.2f} / {r['overhead_world_p99_ms']:.2f} | {r['ready_s']:.2f} "
            f"| {rss('agent')} / {rss('world')} / {rss('launcher')} "
            f"| {mem.get('agent', {}).get('uss', float('nan')):.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, nargs="+", default=[3, 10, 30], help="swarm sizes (default 3 10 30)")
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--delay", type=float, default=0.02, help="configured link delay in s (default 0.02)")
    parser.add_argument("--rate", type=float, default=50.0, help="control rate in Hz (default 50)")
    parser.add_argument("--no-floor", action="store_true", help="skip the raw Zenoh latency floor")
    parser.add_argument("--json", type=Path, help="also write the results as JSON")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.n:
            print(f"n = {n} ...", file=sys.stderr, flush=True)
            rows.append(run_once(n, args.duration, args.delay, args.rate, Path(tmp)))
    print(table(rows))
    base = None if args.no_floor else floor()
    if base is not None:
        print(f"\nFloor (raw Zenoh, one hop through a router, two processes): {json.dumps(base)}")
    if args.json:
        args.json.write_text(json.dumps({"runs": rows, "floor": base}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
