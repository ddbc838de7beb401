"""The ``swarm`` command line.

    swarm scenarios                      list the built-in scenarios
    swarm sim SCENARIO [--set k=v ...]   ideal reference simulation
    swarm run SCENARIO [--set k=v ...]   emulated swarm: one OS process per agent over Zenoh
    swarm export RUN_DIR --csv OUT_DIR   trajectories.csv (+ messages.csv, events.csv)

Each subcommand has its own ``--help``.  Errors are one line naming the
problem, with exit status 2 for bad input and 1 for a failed run.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from swarm import rundir
from swarm import scenario as scenario_mod

log = logging.getLogger("swarm")


class CliError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a built-in scenario name (see 'swarm scenarios') or a path to a .toml file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a scenario field, e.g. --set law.k3=0 --set time.duration=5 (repeatable)",
    )
    p.add_argument("--out", type=Path, help="run directory to write (default: a new folder under runs/)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarm",
        description="Run a distributed control law as a real distributed system: every agent its own "
        "process over Zenoh, a world that relays messages by range with delay and loss, a target process. "
        "The law is Zhong et al.'s circumnavigation of a moving target in 3D with collision avoidance.",
        epilog="Start with: swarm scenarios; swarm sim paper-case1; swarm run paper-case1.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("scenarios", help="list the built-in scenarios", description="List the built-in scenarios.")
    p.add_argument("--fields", action="store_true", help="also list every scenario field with its default")
    p.add_argument("--show", metavar="NAME", help="print one scenario's resolved TOML")

    p = sub.add_parser(
        "sim",
        help="ideal reference simulation (one process, perfect network)",
        description="Simulate the law with all agents in one process: synchronous, no delay, no loss, "
        "neighbours by true range d. Writes a run directory.",
    )
    _scenario_args(p)
    p.add_argument(
        "--mode",
        choices=["continuous", "sampled"],
        help="continuous: RK4 of the ODE (sim.step); sampled: the agents' discrete law with zero-order hold "
        "at time.control_rate (default: the scenario's sim.mode)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")

    p = sub.add_parser(
        "export",
        help="export a run directory as CSV",
        description="Write trajectories.csv (t,id,x,y,z; id is 1..n or 'target'), and for emulated runs "
        "messages.csv and events.csv.",
    )
    p.add_argument("run_dir", type=Path, help="a run directory (printed by 'swarm sim' / 'swarm run')")
    p.add_argument("--csv", type=Path, required=True, metavar="OUT_DIR", help="folder to write the CSV files into")
    from swarm import launcher  # the emulator's flags live with it

    launcher.add_parser(sub, _scenario_args)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s: %(message)s", stream=sys.stderr
    )
    try:
        return int(COMMANDS[args.command](args) or 0)
    except (CliError, scenario_mod.ScenarioError, FileNotFoundError, FileExistsError, ValueError) as exc:
        print(f"swarm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"swarm {args.command}: interrupted", file=sys.stderr)
        return 130


def cmd_scenarios(args: argparse.Namespace) -> int:
    if args.show:
        print(scenario_mod.load(args.show).to_toml(), end="")
        return 0
    for name in scenario_mod.builtin_names():
        sc = scenario_mod.load(name)
        print(f"{name:22s} {sc.n:3d} agents  {sc.duration:5.1f} s  {sc.description}")
    if args.fields:
        for section, fields in scenario_mod.SCHEMA.items():
            print(f"\n[{section}]")
            for key, (default, _, text) in fields.items():
                print(f"  {key:14s} = {default!r:24}  {text}")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from swarm.logfile import JsonlWriter
    from swarm.sim import simulate

    sc = scenario_mod.load(args.scenario, args.overrides)
    mode = args.mode or sc.raw["sim"]["mode"]
    run = rundir.create(sc, kind="sim", mode=mode, out=args.out)
    writers: dict[int | str, JsonlWriter] = {}

    def sink(ident: int | str):  # type: ignore[no-untyped-def]
        path = run.agent_log(ident) if isinstance(ident, int) else run.role_log(str(ident))
        writers[ident] = JsonlWriter(path, flush_interval=1.0)
        return writers[ident].write

    def progress(fraction: float) -> None:
        if not args.quiet and sys.stderr.isatty():
            print(f"\r{sc.name or 'sim'} [{mode}] {fraction * 100:5.1f}%", end="", file=sys.stderr, flush=True)

    started = time.time()
    try:
        result = simulate(sc, mode, writers=sink, progress=progress)
    finally:
        for w in writers.values():
            w.close()
    if not args.quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    run.update(
        status="finished",
        started=started,
        finished=time.time(),
        wall_time=result.wall_time,
        steps=result.steps,
    )
    if not args.quiet:
        print(
            f"{sc.n} agents, {sc.duration:g} s simulated ({mode}) in {result.wall_time:.2f} s wall",
            file=sys.stderr,
        )
    print(run.path)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from swarm.data import export_csv, load_run

    for path in export_csv(load_run(args.run_dir), args.csv):
        print(path)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from swarm import launcher

    return launcher.cmd_run(args)


COMMANDS = {"scenarios": cmd_scenarios, "sim": cmd_sim, "export": cmd_export, "run": cmd_run}
