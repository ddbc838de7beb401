"""Append-only JSON Lines logs: one record per line, flushed often.

Every process writes its own log into the run directory while it runs.  The
writer flushes at least every ``flush_interval`` seconds of wall time, so a
process that is killed loses at most that much; the reader skips a torn last
line (the one being written at the kill) and says so.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import orjson

log = logging.getLogger(__name__)


class LogFormatError(ValueError):
    """A log line that is not a JSON object, with file and line number."""


_ORJSON = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS | orjson.OPT_APPEND_NEWLINE


class JsonlWriter:
    """Write records to ``path`` as JSON lines; flush every ``flush_interval`` s."""

    def __init__(
        self, path: Path, *, flush_interval: float = 0.1, clock: Callable[[], float] = time.monotonic
    ) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        _drop_torn_tail(path)
        self._file: IO[bytes] = path.open("ab")
        self._clock = clock
        self._interval = flush_interval
        self._last_flush = clock()
        self.count = 0

    def write(self, record: dict[str, Any]) -> None:
        # orjson: 10-15x faster than json.dumps on these records, and the world writes one per
        # message copy.  A non-finite float is written as null (valid JSON, read back as None/NaN);
        # the tick records refuse them before this point (see finite()).
        self._file.write(orjson.dumps(record, option=_ORJSON))
        self.count += 1
        now = self._clock()
        if now - self._last_flush >= self._interval:
            self.flush()
            self._last_flush = now

    @property
    def closed(self) -> bool:
        return self._file.closed

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        """Flush and close; if the flush fails (disk full) the file is closed all the same, and
        the error raised."""
        if self._file.closed:
            return
        try:
            self._file.flush()
        finally:
            try:
                self._file.close()
            except OSError:  # (its buffer could not be written out: close the file under it)
                raw = getattr(self._file, "raw", None)
                if raw is not None:
                    raw.close()

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: tuple[type[BaseException] | None, BaseException | None, TracebackType | None]) -> None:
        self.close()


def _drop_torn_tail(path: Path) -> None:
    """Before appending to a log (a restarted agent continues its predecessor's),
    cut a torn last line left by a kill, so the file stays one record per line."""
    try:
        with path.open("rb+") as f:
            size = f.seek(0, 2)
            if size == 0:
                return
            f.seek(size - 1)
            if f.read(1) == b"\n":
                return
            back = min(size, 1 << 16)
            f.seek(size - back)
            tail = f.read(back)
            cut = size - back + tail.rfind(b"\n") + 1 if b"\n" in tail else 0
            f.truncate(cut)
            log.warning("%s: dropped a torn last line of %d bytes before appending", path, size - cut)
    except FileNotFoundError:
        return


def iter_jsonl(path: Path) -> Iterator[dict[str, Any]]:
    """Records of a JSON Lines log.  A torn final line is skipped with a warning;
    a bad line elsewhere raises :class:`LogFormatError` naming file and line."""
    for _, record in iter_jsonl_lines(path):
        yield record


def iter_jsonl_lines(path: Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """:func:`iter_jsonl` with each record's line number (from 1), for messages that name it."""
    with path.open("r", encoding="utf-8", errors="replace") as f:
        lines = f.readlines()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = orjson.loads(line)
        except json.JSONDecodeError as exc:
            if number == len(lines) and not line.endswith("\n"):
                log.warning("%s:%d: skipping a torn last line (the process stopped while writing it)", path, number)
                return
            raise LogFormatError(f"{path}:{number}: not a JSON record ({exc.msg})") from None
        if not isinstance(record, dict):
            raise LogFormatError(f"{path}:{number}: expected a JSON object, got {type(record).__name__}")
        yield number, record


# -- what a reader needs of a record ----------------------------------------------------------


def is_num(x: Any) -> bool:
    """A finite JSON number (not a bool)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def is_int(x: Any) -> bool:
    """A JSON integer (not a bool)."""
    return isinstance(x, int) and not isinstance(x, bool)


def _is_vec(x: Any) -> bool:
    return isinstance(x, list) and len(x) == 3 and all(is_num(v) for v in x)


def _is_ids(x: Any) -> bool:
    return isinstance(x, list) and all(is_int(v) for v in x)


def _is_rx(x: Any) -> bool:
    return isinstance(x, list) and all(
        isinstance(c, list) and len(c) == 4 and is_int(c[0]) and is_int(c[1]) and is_num(c[2]) and is_num(c[3])
        for c in x
    )


def _is_nums(x: Any) -> bool:
    return isinstance(x, list) and all(is_num(v) for v in x)


SHAPES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "num": (is_num, "a finite number"),
    "int": (is_int, "an integer"),
    "vec": (_is_vec, "3 finite numbers"),
    "nums": (_is_nums, "a list of numbers"),
    "ids": (_is_ids, "a list of agent ids"),
    "rx": (_is_rx, "a list of [src, seq, t_sent, t_recv]"),
}
"""The shapes a field can be required to have, by name: (test, what it is, for the message)."""


def check_fields(where: str, record: Mapping[str, Any], fields: Mapping[str, str]) -> None:
    """Raise :class:`LogFormatError` for the first of ``fields`` (name -> a shape of :data:`SHAPES`)
    that ``record`` lacks or has in another shape.

    Every reader of the logs checks what it reads this way, so that a damaged record gives one
    line naming the file and line (``where``, e.g. ``logs/agent-1.jsonl:204``), the record and the
    field, instead of a ``KeyError`` from deep inside the reader.
    """
    for name, shape in fields.items():
        test, what = SHAPES[shape]
        if not test(record.get(name)):
            kind = record.get("kind")
            k = f" (k={record['k']})" if is_int(record.get("k")) else ""
            problem = "has no field" if name not in record else "has a malformed field"
            value = "" if name not in record else f": {str(record[name])[:60]} (expected {what})"
            raise LogFormatError(f"{where}: {kind} record{k} {problem} {name!r}{value}")


def check_kind(where: str, record: Mapping[str, Any]) -> str:
    """A record's ``kind`` (every record of every log has one), or :class:`LogFormatError` naming it."""
    kind = record.get("kind")
    if not isinstance(kind, str):
        problem = "has no field 'kind'" if "kind" not in record else f"has a malformed field 'kind': {str(kind)[:60]}"
        raise LogFormatError(f"{where}: record {problem}")
    return kind


def finite(values: Any) -> list[float]:
    """A vector as a list of floats for a log record (raises on NaN or inf)."""
    out = [float(v) for v in values]
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"non-finite value in log record: {out}")
    return out
