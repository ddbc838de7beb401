"""The accounting checker: hand-made record sets that balance or break one rule, and one live run.

The hand-made run has three agents ticking at t = 0, 0.5 and 1.0 s (agent 3
waits for the target at its first tick) and covers every outcome: a delivery,
a loss, a burst drop, a copy still in flight, copies out of range.  Each
mutation breaks exactly one rule and must produce exactly one kind of
unexplained item; what the end of a run explains must be classified, not
reported as an error, and not hidden either.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from swarm import rundir
from swarm.accounting import EXPLAINED, UNEXPLAINED, RunRecords, check, check_run, format_report
from swarm.data import load_run
from swarm.scenario import load

Rec = dict[str, Any]


# -- building blocks ------------------------------------------------------------


def tick(k: int, t: float, rx: list[list[float]] | None = None, kind: str = "tick") -> Rec:
    return {"kind": kind, "k": k, "t": t, "rx": rx or []}


def stop(t: float) -> Rec:
    return {"kind": "event", "t": t, "event": "stop", "reason": "duration reached"}


def sent(src: int, seq: int, t_sent: float, t_recv: float, out: list[int]) -> Rec:
    return {"kind": "sent", "type": "phi", "src": src, "seq": seq, "t_sent": t_sent, "t_recv": t_recv, "range": out}


def delivered(src: int, dst: int, seq: int, t_sent: float, due: float, t_out: float, delay: float) -> Rec:
    return {
        "kind": "msg", "type": "phi", "src": src, "dst": dst, "seq": seq, "t_sent": t_sent,
        "outcome": "delivered", "delay": delay, "distance": 0.3, "t_delivered": t_out,
        "latency": t_out - t_sent, "overhead": t_out - due,
    }


def dropped(src: int, dst: int, seq: int, t_sent: float, reason: str = "loss") -> Rec:
    return {"kind": "msg", "type": "phi", "src": src, "dst": dst, "seq": seq, "t_sent": t_sent,
            "outcome": "dropped", "reason": reason, "distance": 0.3}


def in_flight(src: int, dst: int, seq: int, t_sent: float, delay: float) -> Rec:
    return {"kind": "msg", "type": "phi", "src": src, "dst": dst, "seq": seq, "t_sent": t_sent,
            "outcome": "in_flight", "delay": delay, "distance": 0.3}


def target_copy(dst: int, seq: int, t: float) -> Rec:
    return {"kind": "msg", "type": "target", "src": "target", "dst": dst, "seq": seq, "t_sent": t,
            "outcome": "delivered", "delay": 0.0, "t_delivered": t + 0.001, "latency": 0.001, "overhead": 0.0}


def balanced() -> RunRecords:
    """A small run whose accounts balance (see the module docstring)."""
    d = 0.01  # link delay
    agents = {
        1: [tick(0, 0.0), tick(1, 0.5, [[2, 0, 0.001, 0.0125]]), tick(2, 1.0), stop(1.0)],
        2: [tick(0, 0.001), tick(1, 0.501), tick(2, 1.001), stop(1.001)],
        3: [tick(0, 0.002, kind="wait"), tick(1, 0.502, [[1, 0, 0.0, 0.0121]]), tick(2, 1.002), stop(1.002)],
    }
    world = [
        {"kind": "event", "t": -0.5, "event": "start"},
        sent(1, 0, 0.0, 0.001, []),
        dropped(1, 2, 0, 0.0),
        sent(2, 0, 0.001, 0.002, [3]),
        delivered(1, 3, 0, 0.0, 0.011, 0.0115, d),
        delivered(2, 1, 0, 0.001, 0.012, 0.0122, d),
        sent(1, 1, 0.5, 0.501, [2, 3]),
        sent(2, 1, 0.501, 0.502, [1, 3]),
        sent(3, 1, 0.502, 0.503, []),
        dropped(3, 1, 1, 0.502, "burst"),
        sent(1, 2, 1.0, 1.001, [2, 3]),
        sent(2, 2, 1.001, 1.002, [1, 3]),
        sent(3, 2, 1.002, 1.003, [1, 2]),
        in_flight(3, 2, 1, 0.502, d),  # written when the world stopped
        {"kind": "event", "t": 1.6, "event": "stop"},
    ]
    # One target state, delivered to everyone before the first tick.
    world[1:1] = [target_copy(j, 0, -0.2) for j in (1, 2, 3)]
    target = [{"kind": "state", "t": -0.2, "seq": 0, "p": [0, 0, 0], "v": [0, 0, 0]}]
    return RunRecords(n=3, agents=agents, world=world, target=target)


def find(records: list[Rec], **match: Any) -> int:
    hits = [i for i, r in enumerate(records) if all(r.get(k) == v for k, v in match.items())]
    assert len(hits) == 1, (match, hits)
    return hits[0]


# -- the balanced run -------------------------------------------------------------


def test_a_balanced_run_is_ok_and_counted() -> None:
    report = check(balanced())
    assert report.ok, format_report(report)
    assert report.unexplained == {} and report.explained == {}
    c = report.counts
    assert (c.ticks, c.waits, c.sent, c.skipped_ticks) == (8, 1, 8, 0)
    assert (c.in_range, c.out_of_range) == (5, 11)
    assert (c.delivered, c.duplicates, c.in_flight, c.received) == (2, 0, 1, 2)
    assert c.dropped == {"burst": 1, "loss": 1}
    assert c.loss_ratio == pytest.approx(2 / 5)
    assert (c.target_states, c.target_delivered) == (1, 3)
    assert report.world_stop == 1.6
    assert set(report.links) == {(1, 2), (1, 3), (2, 1), (3, 1), (3, 2)}
    assert report.links[(1, 3)].ratio == 1.0 and report.links[(1, 2)].ratio == 0.0
    assert report.links[(3, 2)].in_flight == 1 and report.links[(3, 2)].delivered == 0
    assert report.latency.n == 2 and report.latency.min == pytest.approx(0.0112)
    assert report.delay.p50 == pytest.approx(0.01)
    assert report.rx_latency.max == pytest.approx(0.0121 - 0.0)
    text = format_report(report)
    assert text.startswith("accounting: OK") and "loss 1" in text and "burst 1" in text


# -- one broken rule, one kind of unexplained item -----------------------------------


def drop_rx(rec: RunRecords) -> None:
    """Agent 3 never lists 1:0, which the world delivered to it at t = 0.0115."""
    rec.agents[3][1]["rx"] = []


def phantom_rx(rec: RunRecords) -> None:
    """Agent 1 lists 2:1, which was out of range: never delivered."""
    rec.agents[1][2]["rx"] = [[2, 1, 0.501, 0.51]]


def lose_sent(rec: RunRecords) -> None:
    """The world never logs agent 1's tick 1 (all its copies were out of range)."""
    del rec.world[find(rec.world, kind="sent", src=1, seq=1)]


def unknown_sent(rec: RunRecords) -> None:
    """The world logs 2:1, which agent 2 never logged sending (its log goes on to tick 2)."""
    del rec.agents[2][1]


def lose_outcome(rec: RunRecords) -> None:
    del rec.world[find(rec.world, kind="msg", src=1, dst=2, seq=0)]


def outcome_out_of_range(rec: RunRecords) -> None:
    rec.world.insert(10, dropped(1, 2, 1, 0.5))


def orphan_outcome(rec: RunRecords) -> None:
    rec.world.insert(10, dropped(2, 3, 9, 0.3))


def deliver_twice(rec: RunRecords) -> None:
    """A second copy of 1:0 to agent 3 (and agent 3 received both): no duplication configured."""
    rec.world.insert(10, delivered(1, 3, 0, 0.0, 0.011, 0.0119, 0.01))
    rec.agents[3][1]["rx"].append([1, 0, 0.0, 0.0122])


def drop_and_deliver(rec: RunRecords) -> None:
    rec.world.insert(10, dropped(1, 3, 0, 0.0))


def deliver_early(rec: RunRecords) -> None:
    """2:0 reached the world at 0.002 with a 10 ms delay, but went out at 0.008."""
    i = find(rec.world, kind="msg", src=2, dst=1, seq=0)
    rec.world[i] = delivered(2, 1, 0, 0.001, 0.012, 0.008, 0.01)
    rec.agents[1][1]["rx"] = [[2, 0, 0.001, 0.0085]]


def restamp_rx(rec: RunRecords) -> None:
    rec.agents[1][1]["rx"] = [[2, 0, 0.004, 0.0125]]


def received_before_sent(rec: RunRecords) -> None:
    """Agent 3 says it got 1:0 before agent 1 sent it (and the stamp matches)."""
    rec.agents[3][1]["rx"] = [[1, 0, 0.0, -0.001]]


def restamp_copy(rec: RunRecords) -> None:
    """The world's record of a copy carries its own arrival time instead of the sender's stamp."""
    rec.world[find(rec.world, kind="msg", src=1, dst=3, seq=0)]["t_sent"] = 0.001


def bad_range_list(rec: RunRecords) -> None:
    rec.world[find(rec.world, kind="sent", src=1, seq=2)]["range"] = [1, 2, 3]


def tick_twice(rec: RunRecords) -> None:
    rec.agents[2].insert(2, tick(1, 0.51))


def unnamed_drop(rec: RunRecords) -> None:
    rec.world[find(rec.world, kind="msg", src=3, dst=1, seq=1)]["reason"] = None


def lose_target_copy(rec: RunRecords) -> None:
    del rec.world[find(rec.world, kind="msg", type="target", dst=2)]


@pytest.mark.parametrize(
    ("mutate", "kind", "count"),
    [
        (drop_rx, "delivery_not_received", 1),
        (phantom_rx, "phantom_rx", 1),
        (lose_sent, "sent_not_in_world", 1),
        (unknown_sent, "world_sent_unknown", 1),
        (lose_outcome, "missing_outcome", 1),
        (outcome_out_of_range, "range_and_outcome", 1),
        (orphan_outcome, "outcome_without_sent", 1),
        (deliver_twice, "unexpected_duplicate", 1),
        (drop_and_deliver, "conflicting_outcomes", 1),
        (deliver_early, "early_delivery", 1),
        (restamp_rx, "rx_mismatch", 1),
        (restamp_copy, "record_mismatch", 1),
        (received_before_sent, "acausal", 1),
        (bad_range_list, "bad_range", 1),
        (tick_twice, "duplicate_tick", 1),
        (unnamed_drop, "bad_outcome", 1),
        (lose_target_copy, "target_missing_outcome", 1),
    ],
)
def test_each_broken_rule_is_one_unexplained_item(mutate: Callable[[RunRecords], None], kind: str, count: int) -> None:
    rec = balanced()
    mutate(rec)
    report = check(rec)
    assert not report.ok
    assert {k: len(v) for k, v in report.unexplained.items()} == {kind: count}, format_report(report)
    assert report.explained == {}
    text = format_report(report)
    assert text.startswith("accounting: FAILED") and f"unexplained {kind}: {count}" in text
    assert UNEXPLAINED[kind] in text


def test_the_examples_name_the_message() -> None:
    rec = balanced()
    drop_rx(rec)
    (finding,) = check(rec).unexplained["delivery_not_received"]
    assert "1:0 -> 3" in finding.text
    assert finding.record["outcome"] == "delivered" and finding.record["dst"] == 3


# -- what the end of a run explains: classified, not hidden ---------------------------


def test_a_message_sent_after_the_world_stopped_is_classified() -> None:
    rec = balanced()
    rec.world[-1]["t"] = 1.05  # the world stopped early, before the agents' last ticks were heard
    for src in (1, 2, 3):
        del rec.world[find(rec.world, kind="sent", src=src, seq=2)]
    report = check(rec)
    assert report.ok, format_report(report)
    assert report.n_explained("sent_after_world_stop") == 3
    assert "classified sent_after_world_stop: 3" in format_report(report)


def test_a_lost_message_long_before_the_world_stopped_is_not_excused() -> None:
    rec = balanced()
    rec.world[-1]["t"] = 1.05
    del rec.world[find(rec.world, kind="sent", src=1, seq=1)]  # t = 0.5: 0.55 s before the stop
    assert check(rec).n_unexplained("sent_not_in_world") == 1


def test_messages_lost_with_the_router_are_classified() -> None:
    rec = balanced()
    del rec.world[find(rec.world, kind="sent", src=2, seq=2)]  # the router died with the launcher at t ~ 1.0
    rec.agents[2][-1]["reason"] = "the launcher is gone"
    report = check(rec)
    assert report.ok, format_report(report)
    assert report.n_explained("lost_with_the_router") == 1
    rec.agents[2][-1]["reason"] = "duration reached"
    assert check(rec).n_unexplained("sent_not_in_world") == 1


def test_target_states_lost_with_the_router_are_classified() -> None:
    rec = balanced()
    rec.target += [{"kind": "state", "t": 0.95, "seq": 1, "p": [0, 0, 0], "v": [0, 0, 0]},
                   {"kind": "event", "t": 1.0, "event": "stop", "reason": "the launcher is gone"}]
    report = check(rec)
    assert report.ok and report.n_explained("lost_with_the_router") == 3  # one per agent
    rec.target[-1]["reason"] = "duration reached"
    assert check(rec).n_unexplained("target_missing_outcome") == 3


def test_a_delivery_as_the_receiver_stopped_is_classified() -> None:
    rec = balanced()
    rec.world.insert(-1, delivered(3, 1, 2, 1.002, 1.013, 1.014, 0.01))
    rec.world[find(rec.world, kind="sent", src=3, seq=2)]["range"] = [2]
    report = check(rec)
    assert report.ok, format_report(report)
    assert report.n_explained("delivered_after_receiver_stop") == 1
    assert report.n_explained() == 1


def test_the_slack_decides_what_the_stop_explains() -> None:
    rec = balanced()
    drop_rx(rec)  # delivered at 0.0115; agent 3 ticked on until 1.002
    assert check(rec, slack=0.1).n_unexplained("delivery_not_received") == 1
    report = check(rec, slack=1.5)
    assert report.ok and report.n_explained("delivered_after_receiver_stop") == 1


def test_a_message_past_the_end_of_its_senders_log_is_classified() -> None:
    rec = balanced()
    rec.world.insert(-1, sent(2, 3, 1.021, 1.022, [1, 3]))  # agent 2 was killed before logging tick 3
    report = check(rec)
    assert report.ok and report.n_explained("sent_after_agent_log_end") == 1


def test_duplicates_are_flagged_when_the_link_duplicates() -> None:
    rec = balanced()
    deliver_twice(rec)
    rec.duplicate = 0.2
    report = check(rec)
    assert report.ok, format_report(report)
    assert report.n_explained("duplicate") == 1
    assert report.counts.duplicates == 1 and report.counts.delivered == 2


def test_a_world_without_a_stop_event_ends_at_its_last_record() -> None:
    rec = balanced()
    del rec.world[-1]  # the world was killed: no stop event; its last record is at 1.003
    for src in (1, 2, 3):
        del rec.world[find(rec.world, kind="sent", src=src, seq=2)]
    rec.world.insert(-1, sent(3, 2, 1.002, 1.003, [1, 2]))
    report = check(rec)
    assert report.world_stop is None
    assert report.ok, format_report(report)
    assert report.n_explained("sent_after_world_stop") == 2


def dense_run(gap: bool) -> RunRecords:
    """Two agents at 50 Hz for 1.2 s; agent 1 is killed at 0.2 s and restarted at 1.0 s
    (``gap``), or runs throughout.  Agent 2's tick 25 reaches agent 1 at 0.505 s,
    and the world heard agent 1's tick 11, which the killed process never logged."""
    ks1 = [*range(11), *range(50, 61)] if gap else list(range(61))
    agents = {1: [tick(k, 0.02 * k) for k in ks1], 2: [tick(k, 0.02 * k) for k in range(61)]}
    world: list[Rec] = []
    for i, ks in ((1, ks1), (2, range(61))):
        world += [sent(i, k, 0.02 * k, 0.02 * k + 0.001, [3 - i]) for k in ks]
    world[world.index(sent(2, 25, 0.5, 0.501, [1]))]["range"] = []
    world.append(delivered(2, 1, 25, 0.5, 0.501, 0.505, 0.0))
    if gap:
        world.append(sent(1, 11, 0.22, 0.221, [2]))
    else:
        agents[1][26]["rx"] = [[2, 25, 0.5, 0.506]]
    world.append({"kind": "event", "t": 1.8, "event": "stop"})
    return RunRecords(n=2, agents=agents, world=world)


def test_a_receiver_that_was_down_explains_what_it_missed() -> None:
    assert check(dense_run(gap=False)).ok
    report = check(dense_run(gap=True))
    assert report.ok, format_report(report)
    assert report.n_explained("delivered_while_receiver_down") == 1
    assert report.n_explained("sent_after_agent_log_end") == 1
    assert report.counts.skipped_ticks == 39


def test_a_receiver_that_ticked_on_does_not_explain_a_missed_delivery() -> None:
    rec = dense_run(gap=False)
    rec.agents[1][26]["rx"] = []
    assert {k: len(v) for k, v in check(rec).unexplained.items()} == {"delivery_not_received": 1}


def test_a_skewed_clock_is_trusted_only_to_within_its_offset() -> None:
    rec = balanced()
    received_before_sent(rec)  # 1 ms "before" it was sent, on agent 3's clock
    rec.agents[3].insert(0, {"kind": "event", "t": -0.1, "event": "fault_applied",
                             "fault": {"kind": "skew", "offset": -0.005, "agent": 3}})
    assert check(rec).ok


def test_a_duplicate_fault_allows_second_copies() -> None:
    rec = balanced()
    deliver_twice(rec)
    rec.world.insert(1, {"kind": "event", "t": 0.0, "event": "fault_applied", "fault": {"kind": "duplicate", "p": 0.5}})
    report = check(rec)
    assert report.ok and report.n_explained("duplicate") == 1


def test_every_kind_is_documented() -> None:
    assert not set(UNEXPLAINED) & set(EXPLAINED)
    assert all(text and not text.endswith(".") for text in (*UNEXPLAINED.values(), *EXPLAINED.values()))


# -- from a run directory -----------------------------------------------------------


def write_run(rec: RunRecords, path: Path) -> Path:
    run = rundir.create(load("quick"), kind="emulation", mode="emulated", out=path)
    run.update(status="finished")

    def dump(name: str, records: list[Rec]) -> None:
        with (run.logs / f"{name}.jsonl").open("w", encoding="utf-8") as f:
            for r in records:
                f.write(json.dumps(r) + "\n")

    for i, log in rec.agents.items():
        # load_run reads the tick records' fields: give them the ones it needs.
        full = [{**r, **_TICK_FIELDS} if r["kind"] == "tick" else r for r in log]
        dump(f"agent-{i}", full)
    dump("world", rec.world)
    dump("target", rec.target)
    return run.path


_TICK_FIELDS: Rec = {
    "p": [0.0, 0.0, 0.0], "u": [0.0, 0.0, 0.0], "u1": [0.0, 0.0, 0.0], "u2": [0.0, 0.0, 0.0],
    "u3": [0.0, 0.0, 0.0], "phi": [0.0, 1.0, 0.0], "plane": 0.0, "radial": 1.0, "nbrs": [],
    "pseudo": [], "violation": [], "saturated": [],
}


def test_check_run_reads_wait_and_sent_records_from_the_run_directory(tmp_path: Path) -> None:
    rec = balanced()
    path = write_run(rec, tmp_path / "run")
    data = load_run(path)
    assert len(data.agents[3].t) == 2  # load_run keeps ticks only: the wait record is read again
    report = check_run(data)
    assert report.ok, format_report(report)
    assert report.counts == check(rec).counts
    gathered = RunRecords.from_dir(path)
    assert gathered.n == 3 and gathered.duplicate == 0.0 and len(gathered.agents[3]) == 4


def test_check_run_finds_a_phantom_in_a_run_directory(tmp_path: Path) -> None:
    rec = copy.deepcopy(balanced())
    phantom_rx(rec)
    report = check_run(load_run(write_run(rec, tmp_path / "run")))
    assert {k: len(v) for k, v in report.unexplained.items()} == {"phantom_rx": 1}


# -- a live run ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def lossy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """quick with 30% loss and a 20 ms delay for 2 s.

    law.d = 10 puts every pair in range, so that the accounts have a few
    hundred deliveries and drops to balance instead of a handful.
    """
    from test_emulator_e2e import emulate

    return emulate(
        "accounting-lossy", "quick",
        "network.loss=0.3", "network.delay=0.02", "time.duration=2", "law.d=10",
        base=tmp_path_factory,
    )


@pytest.mark.e2e
def test_a_lossy_emulated_run_balances(lossy_run: Path) -> None:
    report = check_run(load_run(lossy_run))
    assert report.ok, format_report(report)
    c = report.counts
    assert c.ticks == c.sent > 0
    assert c.in_range > 300 and c.out_of_range == 0
    assert c.dropped.get("loss", 0) > 0 and c.delivered > 0
    assert c.received == c.delivered - report.n_explained("delivered_after_receiver_stop")
    assert set(report.explained) <= {"delivered_after_receiver_stop"}
    assert report.delay.min == pytest.approx(0.02) and report.delay.max == pytest.approx(0.02)


def test_a_copy_taken_in_while_draining_after_the_last_tick_is_received() -> None:
    """A world behind at the end relays the last ticks late: agent 3 takes 1:0 in after its last
    tick, in its ``drain`` record. That balances; without the record it is not received."""
    rec = balanced()
    rx = rec.agents[3][1]["rx"]
    rec.agents[3][1]["rx"] = []
    rec.agents[3].insert(3, {"kind": "drain", "t": 1.2, "rx": rx})
    report = check(rec)
    assert report.ok, format_report(report)
    assert report.counts.received == 2 and report.counts.ticks == 8
    del rec.agents[3][3]
    assert {k: len(v) for k, v in check(rec).unexplained.items()} == {"delivery_not_received": 1}


def test_from_dir_reads_the_drain_records(tmp_path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    (tmp_path / "manifest.json").write_text('{"n_agents": 1, "kind": "emulation"}')
    (logs / "agent-1.jsonl").write_text('{"kind": "tick", "k": 0, "t": 0.0, "rx": []}\n'
                                        '{"kind": "drain", "t": 0.3, "rx": [[2, 0, 0.0, 0.2]]}\n')
    import types

    rec = RunRecords.from_run(types.SimpleNamespace(path=tmp_path, manifest={"n_agents": 1}, scenario={}, ids=[1]))
    assert [r["kind"] for r in rec.agents[1]] == ["tick", "drain"]
