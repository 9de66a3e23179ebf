"""Log readers/writers, one module per format: candump.py (robust candump reader + writer), pycan.py
(python-can's asc/blf/trc/csv/mf4/db through can.LogReader / can.Logger).

    src = open_log(path, channel=None)   # LogSource: iterable of can.Message (+ .stats, .channels, .format)
    w = open_writer(path)                # .write(msg), .write_frame(t, id, data), .close(); by extension

Dispatch: .asc .blf .trc .csv .mf4 .db (optionally .gz) -> python-can; everything else (.log, .txt,
.candump, no extension) is sniffed and read by the candump reader, which takes every candump output
format (log and screen). A missing/unreadable file or an unknown format raises `LogError` (one line).
"-" is stdin for `open_log` (candump lines, read as they arrive) and stdout for `open_writer` (candump).
"""
from __future__ import annotations

import gzip
import io
import sys
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

from .base import READ_SUFFIXES, WRITE_SUFFIXES, Closeable, LogError, _suffix
from .candump import _FAST_RE, CAN_ERR_FLAG, CandumpReader, CandumpWriter

if TYPE_CHECKING:
    import can

__all__ = ["open_log", "open_writer", "LogSource", "LogError", "LogMessage", "CandumpReader",
           "CandumpWriter"]

_SNIFF_BYTES = 65536


def __getattr__(name: str):
    if name == "LogMessage":            # (python-can imported on first use: io/base.py)
        from . import base

        return base.LogMessage
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class LogSource(Closeable):
    """An opened log: iterate it for can.Message objects; `stats` and `channels` fill while iterating
    (complete when an iteration ends). Iterating again re-reads the file from the start (fresh stats)."""

    def __init__(self, factory, fmt: str, path: str):
        self._factory = factory
        self._reader = factory()
        self._used = False
        self.format = fmt
        self.path = path

    @property
    def stats(self) -> Counter:
        return self._reader.stats

    @property
    def channels(self) -> Counter:
        return self._reader.channels

    def __iter__(self) -> Iterator[can.Message]:
        if self._used:
            self._reader.close()
            self._reader = self._factory()
        self._used = True
        return iter(self._reader)

    def close(self) -> None:
        self._reader.close()


class LineStream:
    """A pipe as the candump reader's text file: `read(n)` returns the whole lines available now (at
    least one; "" at the end) instead of waiting for n characters, so frames are processed as they
    arrive. `raw`: a binary buffered stream (sys.stdin.buffer)."""

    def __init__(self, raw):
        self._raw = raw

    def readline(self) -> str:
        return self._raw.readline().decode("utf-8", errors="replace")

    def read(self, n: int = -1) -> str:
        data = self._raw.read1(n if n and n > 0 else 1 << 16)
        if data and not data.endswith(b"\n"):
            data += self._raw.readline()          # complete the last line (a UTF-8 boundary too)
        return data.decode("utf-8", errors="replace")

    def close(self) -> None:
        pass


def _looks_like_candump(text: str) -> bool:
    """True when the first lines hold at least one frame or DROPCOUNT line the candump reader accepts."""
    head = "".join(text.splitlines(keepends=True)[:200])
    for m in _FAST_RE.finditer(head):   # a plain frame line, which the reader yields: no message made
        if (m.start() == 0 or head[m.start() - 1] == "\n") and not (len(m[4]) == 8 and int(m[4], 16) & CAN_ERR_FLAG):
            return True
    r = CandumpReader(io.StringIO(head), quiet=True, name="<sniff>")
    for _ in r:
        return True
    return r.stats["dropcount_lines"] > 0


def open_log(path: str | Path, channel: str | None = None, *, time_mode: str = "auto") -> LogSource:
    """Open a CAN log by extension/content; `channel` keeps only that interface's frames."""
    path = str(path)
    if path == "-":     # a stream: candump lines as they arrive (`candump -L can0 | estimator replay -`)
        return LogSource(lambda: CandumpReader(LineStream(sys.stdin.buffer), channel=channel, time_mode=time_mode,
                                               name="<stdin>"), "candump", path)
    p = Path(path)
    if not p.is_file():
        raise LogError(f"cannot open log {path}: {'is a directory' if p.is_dir() else 'no such file'}")
    sfx = _suffix(path)
    if sfx in READ_SUFFIXES:
        from .pycan import PyCanReader

        return LogSource(lambda: PyCanReader(path, channel), sfx[1:], path)
    gz = path.lower().endswith(".gz")

    def text():
        try:
            if gz:
                return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", errors="replace")
            return open(path, "r", encoding="utf-8", errors="replace")
        except OSError as e:
            raise LogError(f"cannot open log {path}: {e.strerror or e}") from None

    try:
        with (gzip.open(path, "rb") if gz else open(path, "rb")) as fb:
            raw = fb.read(_SNIFF_BYTES)
    except (OSError, EOFError) as e:
        raise LogError(f"cannot open log {path}: {getattr(e, 'strerror', None) or e}") from None
    head = raw.decode("utf-8", errors="replace")
    if head.strip() and not _looks_like_candump(head):
        raise LogError(f"cannot read log {path}: not a candump log (and no python-can extension: "
                       f"{', '.join(READ_SUFFIXES)})")
    return LogSource(lambda: CandumpReader(text(), channel=channel, time_mode=time_mode, name=path,
                                           close_file=True), "candump", path)


def open_writer(path: str | Path, channel: str = "vcan0"):
    """A log writer by extension: .log/.candump (or none) -> candump -L lines; asc/blf/trc/csv/mf4/db/txt ->
    python-can's writer."""
    path = str(path)
    if path == "-":
        return CandumpWriter(sys.stdout, channel)
    sfx = _suffix(path)
    if sfx in WRITE_SUFFIXES:
        from .pycan import PyCanWriter

        return PyCanWriter(path, channel)
    return CandumpWriter(path, channel)
