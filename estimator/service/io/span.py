"""The time span of candump `-L` logs from their first and last lines, without reading them whole
(progress bars: "how far into the log is the replay"). Other formats, gzip and stdin: None."""
from __future__ import annotations

import re
from pathlib import Path

_STAMP = re.compile(rb"^\s*\((\d+\.\d+)\)\s")
_CHUNK = 1 << 16


def _stamps(chunk: bytes) -> list[float]:
    out = []
    for line in chunk.splitlines():
        m = _STAMP.match(line)
        if m:
            out.append(float(m.group(1)))
    return out


def candump_span(path: str | Path) -> tuple[float, float] | None:
    """(first, last) timestamp of a candump `-L` log file, from its first and last 64 KiB; None when
    it is not one (other format, screen output, gzip, not a regular file)."""
    p = Path(path)
    if str(path) == "-" or p.suffix.lower() in (".gz", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db"):
        return None
    try:
        if not p.is_file():
            return None
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = _stamps(f.read(_CHUNK))
            f.seek(max(0, size - _CHUNK))
            tail = _stamps(f.read(_CHUNK))
    except OSError:
        return None
    if not head or not tail:
        return None
    return head[0], max(tail[-1], head[0])


def log_span(paths) -> tuple[float, float] | None:
    """(first, last) over logs replayed back to back; None when any of them has no known span."""
    spans = [candump_span(p) for p in paths]
    if not spans or any(s is None for s in spans):
        return None
    return min(s[0] for s in spans), max(s[1] for s in spans)
