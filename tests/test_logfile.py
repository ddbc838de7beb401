"""The JSON Lines logs: flushed while running, readable after a crash."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.clock import FakeWall
from swarm.logfile import JsonlWriter, LogFormatError, finite, iter_jsonl


def test_records_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "a.jsonl"
    with JsonlWriter(path) as w:
        w.write({"t": 0.5, "p": [1.0, 2.0, 3.0]})
        w.write({"t": 1.0, "kind": "tick"})
    assert list(iter_jsonl(path)) == [{"t": 0.5, "p": [1.0, 2.0, 3.0]}, {"t": 1.0, "kind": "tick"}]


def test_flushes_after_the_interval_so_a_reader_sees_records_while_it_runs(tmp_path: Path) -> None:
    wall = FakeWall()
    path = tmp_path / "a.jsonl"
    w = JsonlWriter(path, flush_interval=0.1, clock=wall)
    w.write({"k": 0})
    assert path.read_text() == ""  # buffered: within the interval
    wall.sleep(0.2)
    w.write({"k": 1})
    assert [r["k"] for r in iter_jsonl(path)] == [0, 1]
    w.close()


def test_non_finite_values_stay_valid_json(tmp_path: Path) -> None:
    """NaN is no JSON: the writer gives null, so the log stays readable (tick records refuse
    non-finite vectors earlier, with finite())."""
    path = tmp_path / "a.jsonl"
    with JsonlWriter(path) as w:
        w.write({"x": float("nan"), "y": [float("inf"), 1.0]})
    assert list(iter_jsonl(path)) == [{"x": None, "y": [None, 1.0]}]
    with pytest.raises(ValueError, match="non-finite"):
        finite([1.0, float("nan")])


def test_numpy_values_are_written_as_numbers(tmp_path: Path) -> None:
    import numpy as np

    path = tmp_path / "a.jsonl"
    with JsonlWriter(path) as w:
        w.write({"t": np.float64(0.5), "p": np.array([1.0, 2.0]), "k": np.int64(3), "ok": np.bool_(True)})
    assert list(iter_jsonl(path)) == [{"t": 0.5, "p": [1.0, 2.0], "k": 3, "ok": True}]


def test_a_killed_writer_loses_at_most_its_torn_last_line(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """A real process killed with SIGKILL mid-write: what it flushed stays readable."""
    path = tmp_path / "killed.jsonl"
    code = (
        "import os, signal, sys\n"
        "from pathlib import Path\n"
        "from swarm.logfile import JsonlWriter\n"
        f"w = JsonlWriter(Path({str(path)!r}), flush_interval=0.0)\n"
        "for k in range(100): w.write({'k': k})\n"
        "w._file.write(b'{\"k\": 100, \"torn')\n"
        "w._file.flush()\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], timeout=60)
    assert proc.returncode == -9
    with caplog.at_level(logging.WARNING):
        records = list(iter_jsonl(path))
    assert [r["k"] for r in records] == list(range(100))
    assert "torn last line" in caplog.text


def test_a_restarted_writer_cuts_its_predecessors_torn_line(tmp_path: Path) -> None:
    path = tmp_path / "agent-1.jsonl"
    path.write_text('{"k": 1}\n{"k": 2}\n{"k": 3, "p": [1.0,')
    with JsonlWriter(path) as w:
        w.write({"k": 4})
    assert [r["k"] for r in iter_jsonl(path)] == [1, 2, 4]


def test_a_bad_line_inside_a_log_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text('{"k": 1}\nnot json\n{"k": 3}\n')
    with pytest.raises(LogFormatError, match=r"bad\.jsonl:2: not a JSON record"):
        list(iter_jsonl(path))
    path.write_text('{"k": 1}\n[1, 2]\n')
    with pytest.raises(LogFormatError, match=r"bad\.jsonl:2: expected a JSON object, got list"):
        list(iter_jsonl(path))


def test_blank_lines_are_skipped(tmp_path: Path) -> None:
    path = tmp_path / "a.jsonl"
    path.write_text('{"k": 1}\n\n' + json.dumps({"k": 2}) + "\n")
    assert [r["k"] for r in iter_jsonl(path)] == [1, 2]
    assert os.path.getsize(path) > 0
