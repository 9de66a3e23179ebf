"""Shared pieces of the log readers/writers: the error type, the message type, text opening."""
from __future__ import annotations

import can

from estimator.errors import LogError  # noqa: F401 - the one LogError (estimator/errors.py)


class Closeable:
    """Context-manager protocol for the readers/writers: ``with x: ...`` calls ``x.close()``."""

    def close(self) -> None:  # pragma: no cover - overridden
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LogMessage(can.Message):
    """A can.Message that also keeps the log's exact timestamp as integer nanoseconds (None if unknown)."""

    __slots__ = ("timestamp_ns",)

    def __init__(self, *args, timestamp_ns: int | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.timestamp_ns = timestamp_ns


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
