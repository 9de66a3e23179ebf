"""Robust candump reader and canplayer-compatible candump log writer.

Reader (`CandumpReader`, usually through `estimator.service.io.open_log`) accepts

* the log format of ``candump -L`` / ``candump -l``: ``(1797140510.945989) vcan0 0A0#0011223344556677``
  with an optional `` R``/`` T`` direction suffix, CAN FD ``123##5<data>`` (flags nibble: 1 BRS, 2 ESI,
  4 FDF), remote frames ``#R`` / ``#R3``, zero-length ``0C0#``, classic frames with a raw DLC above 8
  (``..._E``), 8-digit extended IDs, error frames (8-digit ID with CAN_ERR_FLAG 0x20000000 set);
* the screen formats: ``candump vcan0`` (no time), ``-ta``/``-tA`` (absolute, with date), ``-tz``
  (zero-based), ``-td`` (deltas; summed from 0), ``-x`` (TX/RX, BRS/ESI columns), ``-a`` (ASCII column),
  ``[16]``-style two-digit lengths marking CAN FD, ``remote request``, ``ERRORFRAME``;
* ``DROPCOUNT: dropped N CAN frame(s) ...`` lines of ``candump -d`` (python-can 4.6.1's reader raises
  ValueError at them): counted in ``stats["dropped_frames"]``, never yielded.

Garbage and truncated lines are counted (``stats["garbage"]``, ``stats["truncated"]``) and skipped; the
first few are logged with their line number, then one summary line at the end (count-based rate
limiting, deterministic), never a traceback.

Timestamps are parsed exactly into integer nanoseconds (``LogMessage.timestamp_ns``; digits beyond the
9th are truncated); ``timestamp`` is the float seconds value of the same instant (float carries ~0.2 µs
at epoch values, hence the integer). The writer uses ``timestamp_ns`` when present, so reading and
writing a log keeps its time base to the microsecond. Screen output without time gets timestamp 0;
``-tA`` dates are read as UTC (candump prints local time, and the file does not say which zone).

Writer (`CandumpWriter`): ``(%d.%06d) iface id#data`` lines exactly as ``candump -L`` writes them
(classic, FD ``##<flags>``, ``#R<len>``, error frames), which ``canplayer`` replays and python-can's
``CanutilsLogReader`` reads; timestamps are written as given (the input time base is preserved).
"""
from __future__ import annotations

import calendar
import logging
import re
from collections import Counter
from typing import IO, Iterator

from .base import Closeable, LogError, count_special, open_text

log = logging.getLogger("estimator.io.candump")

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_ERR_MASK = 0x1FFFFFFF
CANFD_BRS, CANFD_ESI = 0x01, 0x02
WARN_FIRST = 5          # bad lines reported one by one, then only counted
_NS = 1_000_000_000
_HEX = frozenset("0123456789abcdefABCDEF")
_DROP_RE = re.compile(r"DROPCOUNT: dropped (\d+) CAN frames?")
_DATE_RE = re.compile(r"^(\d{4})-(\d\d)-(\d\d) (\d\d):(\d\d):(\d\d)\.(\d+)$")
_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")
_BLOCK = 1 << 20        # characters read per block
# a classic data frame in candump's log format, one whole line (error frames re-checked in Python)
_FAST_RE = re.compile(r"\((\d+)\.(\d+)\) (\S+) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#((?:[0-9A-Fa-f]{2}){0,8})( [RT])?\r?\n")
# one line of a block: a classic data frame in candump's log format, whole (groups 1-7; an odd number of hex
# digits and error frames are re-checked in Python), or any other line (group 8)
_LINE_RE = re.compile(r"\((\d+)\.(\d+)\) (\S+) ([0-9A-Fa-f]{3}(?:[0-9A-Fa-f]{5})?)#([0-9A-Fa-f]{0,16})( [RT])?(\r?)\n"
                      r"|([^\n]*\n|[^\n]+)")
_FD_LEN = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


class _Bad(Exception):
    """A line that is not a frame: kind is 'garbage' or 'truncated'."""

    def __init__(self, kind: str, why: str):
        self.kind, self.why = kind, why


def parse_ns(text: str) -> int:
    """'1797140510.945989' -> integer ns, exactly (digits beyond ns truncated). Raises _Bad."""
    sec, dot, frac = text.partition(".")
    if not sec.isdigit() or (dot and not frac.isdigit()):
        m = _DATE_RE.match(text)
        if m is None:
            raise _Bad("garbage", f"bad timestamp {text!r}")
        y, mo, d, h, mi, s, frac = m.groups()
        sec = str(calendar.timegm((int(y), int(mo), int(d), int(h), int(mi), int(s))))
    return int(sec) * _NS + int((frac + "000000000")[:9] or 0)


def _hexbytes(s: str) -> bytes:
    if len(s) % 2:
        raise _Bad("truncated", "odd number of hex digits")
    try:
        return bytes.fromhex(s)
    except ValueError:
        raise _Bad("garbage", "non-hex data") from None


def _is_relative(ts_text: str) -> bool:
    """-td/-tz stamps print as %03d.%06d (few integer digits); absolute ones carry 10-digit epochs or a date."""
    sec = ts_text.partition(".")[0]
    return sec.isdigit() and len(sec) < 9


def _parse_id(s: str) -> tuple[int, bool, bool]:
    """Returns (arbitration_id or error class, is_extended, is_error)."""
    if not s or not all(c in _HEX for c in s):
        raise _Bad("garbage", f"bad CAN ID {s!r}")
    n = len(s)
    v = int(s, 16)
    if n <= 3:
        return v, False, False
    if n == 8:
        if v & CAN_ERR_FLAG:
            return v & CAN_ERR_MASK, True, True
        return v & CAN_ERR_MASK, True, False
    raise _Bad("garbage", f"CAN ID {s!r} has {n} digits (3 or 8)")


_KNOWN_SLOTS = {"__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc",
                "error_state_indicator", "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx",
                "timestamp"}
LogMessage = None       # io/base.py's can.Message subclass, bound with _DIRECT when the first frame is made
_DIRECT = False         # (python-can is imported then: a candump replay on the byte scanner makes none)


def _bind_message_type() -> None:
    global LogMessage, _DIRECT
    import can

    from . import base

    _DIRECT = set(can.Message.__slots__) == _KNOWN_SLOTS   # else go through can.Message.__init__
    LogMessage = base.LogMessage


def _make(ts_ns, channel, arb, ext, err, data, *, fd=False, brs=False, esi=False, remote=False, dlc=None,
          is_rx=True) -> LogMessage:
    if LogMessage is None:
        _bind_message_type()
    if not _DIRECT:
        return LogMessage(timestamp=ts_ns / _NS, timestamp_ns=ts_ns, arbitration_id=arb, is_extended_id=ext,
                          is_error_frame=err, is_remote_frame=remote, is_fd=fd, bitrate_switch=brs,
                          error_state_indicator=esi, dlc=len(data) if dlc is None else dlc, data=data,
                          channel=channel, is_rx=is_rx, check=False)
    # what can.Message.__init__ stores, without its argument handling (3x faster; same attributes)
    m = _new(LogMessage)
    m.timestamp = ts_ns / _NS
    m.timestamp_ns = ts_ns
    m.arbitration_id = arb
    m.is_extended_id = ext
    m.is_error_frame = err
    m.is_remote_frame = remote
    m.is_fd = fd
    m.bitrate_switch = brs
    m.error_state_indicator = esi
    m.is_rx = is_rx
    m.channel = channel
    m.data = bytearray(data)
    m.dlc = len(data) if dlc is None else dlc
    return m


_new = object.__new__


def parse_log_frame(ts_ns: int, channel: str, frame: str, is_rx: bool = True) -> LogMessage:
    """One ``id#data`` token of the log format."""
    idp, sep, rest = frame.partition("#")
    if not sep:
        raise _Bad("garbage", "no '#' in frame")
    arb, ext, err = _parse_id(idp)
    if rest[:1] == "#":                                      # CAN FD: ##<flags><data>
        if len(rest) < 2 or rest[1] not in _HEX:
            raise _Bad("truncated", "CAN FD frame without flags")
        flags = int(rest[1], 16)
        data = _hexbytes(rest[2:])
        if len(data) not in _FD_LEN:
            raise _Bad("truncated", f"CAN FD length {len(data)} is not a valid FD length")
        return _make(ts_ns, channel, arb, ext, err, data, fd=True, brs=bool(flags & CANFD_BRS),
                     esi=bool(flags & CANFD_ESI), is_rx=is_rx)
    if rest[:1] in ("R", "r"):                               # remote: #R or #R<len> (or #R_<dlc>)
        d = rest[1:].lstrip("_")
        if d and (len(d) != 1 or d not in _HEX):
            raise _Bad("garbage", f"bad remote length {rest[1:]!r}")
        return _make(ts_ns, channel, arb, ext, err, b"", remote=True, dlc=int(d, 16) if d else 0, is_rx=is_rx)
    dlc = None
    if "_" in rest:                                          # classic with raw DLC 9..15: data_<dlc>
        rest, _, d = rest.partition("_")
        if len(d) != 1 or d not in _HEX:
            raise _Bad("garbage", f"bad raw DLC {d!r}")
        dlc = int(d, 16)
    data = _hexbytes(rest)
    if len(data) > 8:
        raise _Bad("garbage", f"{len(data)} data bytes in a classic frame")
    return _make(ts_ns, channel, arb, ext, err, data, dlc=dlc, is_rx=is_rx)


def _parse_screen(tokens: list[str], ts_ns: int) -> LogMessage:
    """Tokens after the timestamp of a screen line: iface [TX|RX B|- E|-] id [len] bytes... [ascii]."""
    if len(tokens) < 3:
        raise _Bad("garbage", "too few fields")
    channel = tokens[0]
    i = 1
    is_rx, brs, esi = True, False, False
    if tokens[1] in ("TX", "RX"):
        if len(tokens) < 6:
            raise _Bad("garbage", "too few fields")
        is_rx = tokens[1] == "RX"
        brs, esi = tokens[2] == "B", tokens[3] == "E"
        i = 4
    arb, ext, err = _parse_id(tokens[i])
    ln = tokens[i + 1]
    if not (ln.startswith("[") and ln.endswith("]") and ln[1:-1].isdigit()):
        raise _Bad("garbage", f"bad length field {ln!r}")
    n = int(ln[1:-1])
    fd = len(ln) == 4                # candump prints [%02d] for CAN FD frames, [%d] for classic ones
    rest = tokens[i + 2:]
    if rest[:2] == ["remote", "request"]:
        return _make(ts_ns, channel, arb, ext, err, b"", remote=True, dlc=n, is_rx=is_rx)
    data = []
    for t in rest:
        if len(t) == 2 and t[0] in _HEX and t[1] in _HEX:
            data.append(t)
        else:
            break
    if len(data) != n:
        if len(data) < n and len(data) == len(rest):
            raise _Bad("truncated", f"{len(data)} of {n} data bytes")
        if len(data) < min(n, 8):
            raise _Bad("garbage", f"{len(data)} of {n} data bytes")
    raw = bytes.fromhex("".join(data[:n]))
    if not fd and n > 8:
        raise _Bad("garbage", f"length {n} in a classic frame")
    return _make(ts_ns, channel, arb, ext, err, raw, fd=fd, brs=brs, esi=esi, is_rx=is_rx)


def _lines_of(text: str) -> Iterator[str]:
    """Lines of `text` split at '\n' only, ends kept (str.splitlines also splits at \x0c, \x85, ...)."""
    start, n = 0, len(text)
    while start < n:
        nl = text.find("\n", start)
        end = n if nl < 0 else nl + 1
        yield text[start:end]
        start = end


class CandumpReader(Closeable):
    """Iterate a candump text log (any of the formats above) as `LogMessage`s; counts in `stats`.

    `channel`: only frames of that interface are yielded (others counted in ``stats["other_channel"]``).
    `time_mode` for the 3-digit relative stamps of the screen formats: "auto" (deltas if any stamp in the
    first 200 is below its predecessor, zero-based otherwise), "delta" or "zero".
    """

    def __init__(self, source: str | IO[str], channel: str | None = None, time_mode: str = "auto",
                 name: str | None = None, quiet: bool = False, close_file: bool = False):
        if time_mode not in ("auto", "delta", "zero"):
            raise ValueError(f"time_mode must be auto|delta|zero, got {time_mode!r}")
        self._own = isinstance(source, str) or close_file
        self.name = name or (source if isinstance(source, str) else getattr(source, "name", "<stream>"))
        self._file = open_text(source) if isinstance(source, str) else source
        self.channel = channel
        self.time_mode = time_mode
        self.stats: Counter[str] = Counter()
        self.channels: Counter[str] = Counter()
        self.formats: Counter[str] = Counter()
        self.quiet = quiet

    def close(self) -> None:
        if self._own:
            self._file.close()

    def _bad(self, lineno: int, kind: str, why: str, line: str) -> None:
        self.stats[kind] += 1
        nbad = self.stats["garbage"] + self.stats["truncated"]
        if nbad <= WARN_FIRST and not self.quiet:
            log.warning("%s:%d: %s line skipped (%s): %.60r", self.name, lineno, kind, why, line)
            if nbad == WARN_FIRST:
                log.warning("%s: further bad lines are only counted", self.name)

    def _relative_mode(self, lines: list[str]) -> str:
        prev = None
        for ln in lines:
            s = ln.lstrip()
            if not s.startswith("("):
                continue
            close = s.find(")")
            text = s[1:close]
            if not _is_relative(text):
                continue
            try:
                t = parse_ns(text)
            except _Bad:
                continue
            if prev is not None and t < prev:
                return "delta"
            prev = t
        return "zero"

    def __iter__(self) -> Iterator[LogMessage]:
        return self.messages()

    def messages(self, raw=None) -> Iterator[LogMessage]:
        """The log's frames as messages; with `raw`, those of the common log-format lines are handed to
        `raw(timestamp_ns, channel, arbitration_id, is_extended, data)` instead, in order with the others (no
        message object each: the plain-Python replay's path into the kernel). Same counts either way."""
        f = self._file
        head: list[str] = []
        for _ in range(200):
            ln = f.readline()
            if not ln:
                break
            head.append(ln)
        self.begin(head)
        try:
            yield from self._chunks("".join(head), f, raw)
        finally:
            self.finish()
            self.close()

    # -------------------------------------------- for a front end that scans the bytes itself (replay)
    def begin(self, head: list[str]) -> None:
        """Start a log: the time mode of the relative stamps from its first lines (`time_mode` "auto"),
        the line and frame counts from 0."""
        mode = self.time_mode
        if mode == "auto":
            mode = self._relative_mode(head)
        self._delta = mode == "delta"
        self._acc = 0
        self._lineno = 0
        self._nframes = 0

    def parse_lines(self, text: str, lineno: int) -> Iterator[LogMessage]:
        """The frames of whole lines `text` (the careful path: every line classified, bad ones counted
        and warned about with their number), the first of them line `lineno` + 1 of the log."""
        self._lineno = lineno
        yield from self._slow(text)

    @property
    def lineno(self) -> int:
        """Lines read so far (the last line's number)."""
        return self._lineno

    @property
    def frames(self) -> int:
        """Frames taken so far (of the wanted channel)."""
        return self._nframes

    def finish(self, lines: int | None = None, frames: int | None = None) -> None:
        """End of the log: line and frame counts into `stats` (`lines`/`frames`: the totals where a
        front end read lines past this reader), then the summary warnings."""
        self.stats["lines"] = self._lineno if lines is None else lines
        self.stats["frames"] = self._nframes if frames is None else frames
        self._summary()

    def _chunks(self, head: str, f, raw=None) -> Iterator[LogMessage]:
        """Blocks of whole lines, every line one match of `_LINE_RE` over the block (findall: no match object
        per line): the common log-format lines (fast path) field by field, every other line (and an error
        frame, an odd number of hex digits) through `_slow` (the careful path, which classifies errors), in
        order. The fast lines' counts are kept in locals and added to the reader's (`_count`) before every
        slow line, every message yielded and at the end."""
        stats, want = self.stats, self.channel
        if LogMessage is None:
            _bind_message_type()
        make, fromhex, findall, new, direct = _make, bytes.fromhex, _LINE_RE.findall, _new, _DIRECT
        n_lines = n_frames = 0              # fast lines and frames not yet counted in _lineno / _nframes
        ch_last, ch_n, ch_ok = None, 0, True    # the last fast line's channel, its lines not yet counted, wanted
        rest = head
        try:
            while True:
                block = f.read(_BLOCK)
                text = rest + block
                if not block:
                    rest = ""
                    cut = len(text)
                else:
                    cut = text.rfind("\n") + 1
                    rest = text[cut:]
                slow = []                   # consecutive other lines, taken before the next fast one
                for sec, frac, ch, idp, hexdata, dirn, cr, other in findall(text, 0, cut):
                    if not other:
                        arb = int(idp, 16)
                        ext = len(idp) == 8
                        if len(hexdata) & 1 or (ext and arb & CAN_ERR_FLAG):    # careful path: the line as read
                            other = f"({sec}.{frac}) {ch} {idp}#{hexdata}{dirn}{cr}\n"
                    if other:
                        slow.append(other)
                        continue
                    if slow:
                        self._count(n_lines, n_frames, ch_last, ch_n)
                        n_lines = n_frames = ch_n = 0
                        yield from self._slow("".join(slow))
                        slow = []
                    n_lines += 1
                    if ch != ch_last:
                        if ch_n:
                            self.channels[ch_last] += ch_n
                        ch_last, ch_n, ch_ok = ch, 0, want is None or ch == want
                    ch_n += 1
                    if not ch_ok:
                        stats["other_channel"] += 1
                        continue
                    n_frames += 1
                    ts_ns = int(sec + (frac + "000000000")[:9])     # (sec * 1e9 + the fraction's first 9 digits)
                    if raw is not None:              # (counted as below, no message made)
                        raw(ts_ns, ch, arb & CAN_ERR_MASK, ext, fromhex(hexdata))
                        continue
                    if direct:           # _make inlined (the hot loop of every replay)
                        msg = new(LogMessage)
                        msg.timestamp = ts_ns / _NS
                        msg.timestamp_ns = ts_ns
                        msg.arbitration_id = arb & CAN_ERR_MASK
                        msg.is_extended_id = ext
                        msg.is_error_frame = msg.is_remote_frame = msg.is_fd = False
                        msg.bitrate_switch = msg.error_state_indicator = False
                        msg.is_rx = dirn != " T"
                        msg.channel = ch
                        msg.data = data = bytearray(fromhex(hexdata))
                        msg.dlc = len(data)
                    else:
                        msg = make(ts_ns, ch, arb & CAN_ERR_MASK, ext, False, fromhex(hexdata), is_rx=dirn != " T")
                    self._count(n_lines, n_frames, ch_last, ch_n)
                    n_lines = n_frames = ch_n = 0
                    yield msg
                if slow:
                    self._count(n_lines, n_frames, ch_last, ch_n)
                    n_lines = n_frames = ch_n = 0
                    yield from self._slow("".join(slow))
                if not block:
                    return
        finally:
            self._count(n_lines, n_frames, ch_last, ch_n)

    def _count(self, lines: int, frames: int, channel, channel_lines: int) -> None:
        """Fast lines and frames the block loop counted in locals, `channel_lines` of them on `channel`."""
        self._lineno += lines
        self._nframes += frames
        if channel_lines:
            self.channels[channel] += channel_lines

    def _slow(self, text: str) -> Iterator[LogMessage]:
        stats, channels, want = self.stats, self.channels, self.channel
        for line in _lines_of(text):
            self._lineno += 1
            msg = self._line(line, self._lineno)
            if msg is None:
                continue
            ch = msg.channel
            channels[ch] += 1
            if want is not None and ch != want:
                stats["other_channel"] += 1
                continue
            self._nframes += 1
            count_special(stats, msg)
            yield msg

    def _line(self, line: str, lineno: int) -> LogMessage | None:
        """One line the fast path did not take: a frame, or None (counted: blank, DROPCOUNT, bad)."""
        stats = self.stats
        s = line.strip()
        if not s:
            stats["blank"] += 1
            return None
        if "\x1b" in s:                                      # candump -c colours
            s = _ANSI_RE.sub("", s).strip()
        try:
            if s[0] == "(":
                close = s.find(")")
                if close < 0:
                    raise _Bad("truncated", "unterminated timestamp")
                ts_text = s[1:close]
                body = s[close + 1:]
                if not body.strip():
                    raise _Bad("truncated", "nothing after the timestamp")
                ts_ns = parse_ns(ts_text)
                if body[:1] == " " and "#" in body and "[" not in body:   # log format (-L / -l)
                    parts = body.split()
                    if len(parts) == 3 and parts[2] in ("R", "T"):
                        return parse_log_frame(ts_ns, parts[0], parts[1], parts[2] == "R")
                    if len(parts) == 2:
                        return parse_log_frame(ts_ns, parts[0], parts[1])
                    raise _Bad("garbage", "log line with %d fields" % len(parts))
                if self._delta and _is_relative(ts_text):
                    self._acc += ts_ns
                    ts_ns = self._acc
                return _parse_screen(body.split(), ts_ns)
            if s.startswith("DROPCOUNT:"):
                m = _DROP_RE.match(s)
                stats["dropcount_lines"] += 1
                if m:
                    stats["dropped_frames"] += int(m.group(1))
                return None
            return _parse_screen(s.split(), 0)
        except _Bad as e:
            kind = e.kind
            if kind == "garbage" and not line.endswith("\n"):
                kind = "truncated"
            self._bad(lineno, kind, e.why, line.rstrip("\n"))
        except (ValueError, IndexError) as e:          # anything else odd in a line: garbage, not fatal
            self._bad(lineno, "garbage", str(e) or type(e).__name__, line.rstrip("\n"))
        return None

    def _summary(self) -> None:
        stats, channels, want = self.stats, self.channels, self.channel
        nbad = stats["garbage"] + stats["truncated"]
        if nbad > WARN_FIRST and not self.quiet:
            log.warning("%s: %d bad lines skipped in total (%d garbage, %d truncated)", self.name, nbad,
                        stats["garbage"], stats["truncated"])
        if want is not None and not channels.get(want) and channels and not self.quiet:
            log.warning("%s: no frames on channel %s (channels in the log: %s)", self.name, want,
                        ", ".join(sorted(channels)))


def format_frame(ts_ns: int, channel: str, arbitration_id: int, data: bytes, *, is_extended_id: bool = False,
                 is_fd: bool = False, brs: bool = False, esi: bool = False, is_remote: bool = False,
                 is_error: bool = False, dlc: int | None = None) -> str:
    """One candump -L line (with '\\n'), µs resolution like candump (rounded to the nearest µs)."""
    us = (ts_ns + 500) // 1000
    if is_error:
        ident = f"{CAN_ERR_FLAG | (arbitration_id & CAN_ERR_MASK or 0x80):08X}"
    elif is_extended_id:
        ident = f"{arbitration_id & CAN_ERR_MASK:08X}"
    else:
        ident = f"{arbitration_id & 0x7FF:03X}"
    if is_remote:
        body = f"R{dlc:X}" if dlc else "R"
        sep = "#"
    elif is_fd:
        sep = "##"
        body = f"{(CANFD_BRS if brs else 0) | (CANFD_ESI if esi else 0) | 0x04:X}{data.hex().upper()}"
    else:
        sep = "#"
        body = data.hex().upper()
        if dlc is not None and dlc > 8 and len(data) == 8:
            body += f"_{dlc:X}"
    return f"({us // 1_000_000}.{us % 1_000_000:06d}) {channel} {ident}{sep}{body}\n"


class CandumpWriter(Closeable):
    """Write frames as ``candump -L`` lines. ``write(msg)`` takes a can.Message (``timestamp_ns`` used when
    present); ``write_frame(t, arbitration_id, data, ...)`` is the allocation-free path."""

    def __init__(self, path_or_file: str | IO[str], channel: str = "vcan0"):
        self.channel = channel
        self._own = isinstance(path_or_file, str)
        if self._own:
            try:
                self._f = open(path_or_file, "w", encoding="ascii", newline="\n")
            except OSError as e:
                raise LogError(f"cannot write log {path_or_file}: {e.strerror or e}") from None
        else:
            self._f = path_or_file
        self.count = 0

    def write(self, msg: can.Message) -> None:
        ns = getattr(msg, "timestamp_ns", None)
        if ns is None:
            ns = round((msg.timestamp or 0.0) * _NS)
        ch = msg.channel if msg.channel not in (None, "") else self.channel
        if isinstance(ch, int):
            ch = f"can{ch}"
        self._f.write(format_frame(ns, ch, msg.arbitration_id, bytes(msg.data or b""),
                                   is_extended_id=msg.is_extended_id, is_fd=msg.is_fd, brs=msg.bitrate_switch,
                                   esi=msg.error_state_indicator, is_remote=msg.is_remote_frame,
                                   is_error=msg.is_error_frame, dlc=msg.dlc))
        self.count += 1

    on_message_received = write       # python-can Listener-style

    def write_frame(self, t: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                    channel: str | None = None) -> None:
        us = round(t * 1e6)
        ident = f"{arbitration_id:08X}" if is_extended_id else f"{arbitration_id:03X}"
        self._f.write(f"({us // 1_000_000}.{us % 1_000_000:06d}) {channel or self.channel} {ident}#"
                      f"{data.hex().upper()}\n")
        self.count += 1

    def close(self) -> None:
        if self._own:
            self._f.close()
        else:
            self._f.flush()

    stop = close
