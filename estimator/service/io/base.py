"""Shared pieces of the log readers/writers: the error type, the message type, text opening, which
suffixes python-can's readers/writers take.

`LogMessage` (a can.Message) is made on first use: python-can is imported only where messages are
made, so a candump replay on the byte scanner (service/replay.py) starts without it (~0.1 s).
"""
from __future__ import annotations

from pathlib import Path

from estimator.errors import LogError  # noqa: F401 - the one LogError (estimator/errors.py)

#: what python-can reads / writes (io/pycan.py), by file extension
READ_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".mf4", ".db")
WRITE_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".mf4", ".db", ".txt")


def _suffix(path: str) -> str:
    sfx = Path(path).suffixes
    return sfx[-2].lower() if len(sfx) >= 2 and sfx[-1].lower() == ".gz" else (sfx[-1].lower() if sfx else "")


class Closeable:
    """Context-manager protocol for the readers/writers: ``with x: ...`` calls ``x.close()``."""

    def close(self) -> None:  # pragma: no cover - overridden
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _log_message_class():
    import can

    class LogMessage(can.Message):
        """A can.Message that also keeps the log's exact timestamp as integer nanoseconds (None if unknown)."""

        __slots__ = ("timestamp_ns",)

        def __init__(self, *args, timestamp_ns: int | None = None, **kwargs):
            super().__init__(*args, **kwargs)
            self.timestamp_ns = timestamp_ns

    LogMessage.__module__, LogMessage.__qualname__ = __name__, "LogMessage"    # (pickle finds it here)
    return LogMessage


def __getattr__(name: str):
    if name == "LogMessage":            # made once, on first use (module attribute from then on)
        cls = globals()["LogMessage"] = _log_message_class()
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def open_text(path: str):
    """Open a text log for reading: undecodable bytes become U+FFFD (then counted as garbage lines)."""
    try:
        return open(path, "r", encoding="utf-8", errors="replace", newline=None)
    except OSError as e:
        raise LogError(f"cannot open log {path}: {e.strerror or e}") from None


def count_special(stats, msg) -> None:
    """Count error, remote and CAN FD frames of an accepted message in a reader's `stats`."""
    if msg.is_error_frame:
        stats["error_frames"] += 1
    elif msg.is_remote_frame:
        stats["remote_frames"] += 1
    elif msg.is_fd:
        stats["fd_frames"] += 1
