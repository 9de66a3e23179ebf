"""python-can's other log formats (asc, blf, trc, csv, mf4 with asammdf, sqlite .db) read and written
through can.LogReader / can.Logger, chosen by file extension.

Errors while reading end the iteration with one counted, logged line (``stats["read_errors"]``), never a
traceback; a missing file or a format python-can cannot open raises `LogError` at open time.

mf4 (python-can's MF4Reader/MF4Writer on asammdf): an MDF4 file is written in one piece when the writer
stops, so a read error there is a corrupt file, not a capture cut short: `LogError` (one line), at open
when asammdf reports it (asammdf decodes the CAN data at open and logs a traceback: caught here), else
while iterating. MF4 keeps the bus channel as a number only (python-can writes ``channel2int``: vcan0 ->
0), so a channel filter by name matches that number. Timestamps are stored as float64 seconds relative
to the header's start time (python-can: the wall clock at writer open): epoch timestamps come back bit
for bit, timestamps from 0 (vehicle-sim) within 2**-23 s (half a float64 ulp at ~1.8e9 s, 119 ns).
"""
from __future__ import annotations

import gc
import logging
import sys
from collections import Counter
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from typing import Iterator

import can

from .base import READ_SUFFIXES, WRITE_SUFFIXES, Closeable, LogError, _suffix, count_special  # noqa: F401

log = logging.getLogger("estimator.io.pycan")

def _mf4_hint(e: Exception) -> str:
    return ("mf4 needs asammdf: pip install 'clutch-torque-estimator[mf4]'"
            if isinstance(e, ImportError) or "asammdf" in str(e) else str(e).splitlines()[0] if str(e) else
            type(e).__name__)


def _first_line(e: Exception) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


@contextmanager
def _asammdf_quiet(errors: list[str]):
    """While opening an mf4: asammdf's error records (with their tracebacks) go into `errors` as their last
    line instead of asammdf's own stderr handler, and the unraisable noise of a half-built MDF4's
    ``__del__`` is swallowed (it fires when the failed open's traceback is dropped)."""

    class _Keep(logging.Handler):
        def emit(self, record):
            lines = [ln for ln in record.getMessage().splitlines() if ln.strip()]
            errors.append(lines[-1].strip() if lines else record.levelname)

    alog = logging.getLogger("asammdf")
    handlers, propagate, hook = alog.handlers[:], alog.propagate, sys.unraisablehook
    alog.handlers, alog.propagate = [_Keep()], False
    sys.unraisablehook = lambda u: log.debug("asammdf: ignored %s in %r", u.exc_type.__name__, u.object)
    try:
        yield
    finally:
        alog.handlers, alog.propagate, sys.unraisablehook = handlers, propagate, hook


def _open_mf4(path: str):
    errors: list[str] = []
    msg = reader = None
    with _asammdf_quiet(errors):
        try:
            reader = can.LogReader(path)
        except Exception as e:
            msg = f"cannot open log {path}: {_mf4_hint(e)}"
        if reader is None:
            gc.collect()                  # the half-built MDF4 is in a reference cycle: its __del__ runs here
        elif errors:
            reader.stop()
            msg = f"cannot read log {path}: corrupt mf4: {errors[0]}"
    if msg:                               # raised here: no context that keeps the half-built MDF4 alive
        raise LogError(msg)
    return reader


class PyCanReader(Closeable):
    def __init__(self, path: str, channel: str | None = None):
        self.name = path
        self.channel = None if channel is None else str(channel)
        self.stats: Counter[str] = Counter()
        self.channels: Counter[str] = Counter()
        if not Path(path).is_file():
            raise LogError(f"cannot open log {path}: No such file")
        self._mf4 = _suffix(path) == ".mf4"
        if self._mf4:
            n = can.util.channel2int(self.channel)
            self.channel = None if channel is None else str(n if n is not None else channel)
            self._reader = _open_mf4(path)
            return
        try:
            self._reader = can.LogReader(path)
        except Exception as e:  # python-can raises ValueError/ImportError/OSError/format-specific errors
            raise LogError(f"cannot open log {path}: {_mf4_hint(e)}") from None

    def __iter__(self) -> Iterator[can.Message]:
        stats, channels, want = self.stats, self.channels, self.channel
        it = iter(self._reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as e:
                if self._mf4:
                    self.close()
                    raise LogError(f"cannot read log {self.name}: corrupt mf4 after {stats['frames']} "
                                   f"frames: {_first_line(e)}") from None
                stats["read_errors"] += 1
                log.warning("%s: reading stopped after %d frames: %s", self.name, stats["frames"],
                            _first_line(e))
                break
            ch = "" if msg.channel is None else str(msg.channel)
            channels[ch] += 1
            if want is not None and ch != want:
                stats["other_channel"] += 1
                continue
            stats["frames"] += 1
            count_special(stats, msg)
            yield msg
        self.close()

    def close(self) -> None:
        try:
            self._reader.stop()
        except Exception:  # already closed / partial file
            pass


class PyCanWriter(Closeable):
    """can.Logger by extension, with the same write/write_frame/close API as the candump writer."""

    def __init__(self, path: str, channel: str = "vcan0"):
        self.channel = channel
        self.count = 0
        try:
            self._w = can.Logger(path)
        except Exception as e:
            raise LogError(f"cannot write log {path}: {_mf4_hint(e)}") from None
        mdf, t0 = getattr(self._w, "_mdf", None), getattr(self._w, "_start_time", None)
        if mdf is not None and t0 is not None:
            # python-can's MF4Writer stores its start time as naive local time: a reader in another time
            # zone shifts every frame by the zone difference. The same instant, in UTC, is unambiguous.
            mdf.header.start_time = datetime.fromtimestamp(t0, UTC)

    def write(self, msg: can.Message) -> None:
        self._w.on_message_received(msg)
        self.count += 1

    on_message_received = write

    def write_frame(self, t: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                    channel: str | None = None) -> None:
        self.write(can.Message(timestamp=t, arbitration_id=arbitration_id, data=data,
                               is_extended_id=is_extended_id, channel=channel or self.channel, is_rx=False))

    def close(self) -> None:
        self._w.stop()

    stop = close
