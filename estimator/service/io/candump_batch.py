"""Batch candump I/O: a whole log into `FrameArrays`, arrays of frames into candump ``-L`` bytes.

``read_candump_arrays(path)`` returns exactly what ``list(CandumpReader(path))`` yields (same frames, same
order, every attribute equal) plus the reader's ``stats`` and ``channels`` afterwards, including its
warnings about bad lines. How:

* the file's bytes are scanned whole (memory-mapped); lines end where the reader's text file (universal
  newlines) ends them: ``\\n``, ``\\r\\n``, ``\\r``; undecodable bytes are left to the reader's own code;
* a compiled scanner (numba) takes exactly the lines the reader's fast regex ``_FAST_RE`` takes: classic
  log-format lines ``(sec.frac) iface ID#HEX`` with an optional `` R``/`` T``, 3- or 8-digit IDs (not error
  frames), 0-8 data bytes, ending in a newline, ASCII; timestamps parsed as integers the same way, and
  ``timestamp = ts_ns / 1e9`` rounded exactly as Python's int / int;
* every other line (screen formats, FD, remote, error frames, DROPCOUNT, blank, garbage, a last line
  without newline, any line with a non-ASCII byte) goes, in order and with its line number, through a
  `CandumpReader` instance's own block code (``_chunks`` -> ``_slow`` -> ``_line``), so classification,
  counting, relative-time modes (``time_mode="auto"`` decided by the reader's ``_relative_mode`` on the
  first 200 lines), DROPCOUNT and the rate-limited warnings are the reader's own.

Without numba (or for text file objects) it iterates the reader itself and builds the arrays with
`FrameArrays.from_messages` (same result, per-message speed).

``format_candump_arrays(...)`` writes classic data frames exactly as `CandumpWriter.write` does.
"""
from __future__ import annotations

import io
import math
import mmap
import os

import numpy as np

from estimator.compiled._jit import HAVE_NUMBA, njit

from .base import LogError
from .candump import CandumpReader, _lines_of, format_frame
from .frames import MAX_CHANNELS, FrameArrays

__all__ = ["format_candump_arrays", "read_candump_arrays"]

_ERR_FLAG = 0x20000000
_ERR_MASK = 0x1FFFFFFF
_HEXV = np.full(256, -1, np.int64)
for _i, _c in enumerate(b"0123456789abcdef"):
    _HEXV[_c] = _i
for _i, _c in enumerate(b"ABCDEF"):
    _HEXV[_c] = 10 + _i
_WS = np.zeros(256, np.bool_)          # what `\s` matches among ASCII characters (str pattern)
_WS[[9, 10, 11, 12, 13, 0x1C, 0x1D, 0x1E, 0x1F, 0x20]] = True
_SEC_MAX = 9223372035                  # larger whole seconds do not fit int64 ns: the reader's own code
_MIN_FAST = len(b"(0.0) a 000#\n")    # the shortest line the scanner takes
_HEXCHARS = np.frombuffer(b"0123456789ABCDEF", np.uint8).copy()


@njit
def _shift(sec):
    """52 - the binade of sec (>= 2**23): the quotient's bits below the point, see _ns_to_seconds."""
    return 53 - math.frexp(float(sec))[1]


@njit
def _ns_to_seconds(sec, fns, s):
    """(sec * 10**9 + fns) / 10**9 rounded like Python's int / int (correctly, half to even); s =
    _shift(sec) (only used from 2**53 ns on)."""
    n = sec * 1000000000 + fns
    if n < 9007199254740992:           # 2**53: both operands exact doubles, IEEE division is exact-rounded
        return n / 1e9
    # the quotient lies in sec's binade [2**e, 2**(e+1)): k = round(n / 1e9 * 2**s), s = 52 - e
    num = fns << s
    q = num // 1000000000
    r = num - q * 1000000000
    k = (sec << s) + q
    if 2 * r > 1000000000 or (2 * r == 1000000000 and (k & 1) == 1):
        k += 1
    return k * (2.0 ** -s)


@njit
def _same(buf, a, b, c, d):
    if b - a != d - c:
        return False
    for j in range(b - a):
        if buf[a + j] != buf[c + j]:
            return False
    return True


@njit
def _parse(buf, i, hexv, ws, f_data, nf, out):
    """The fast regex at buf[i:] (a line start; the line must end in \\n or \\r, every loop stops there).
    Returns the end of the line's content if it is a frame, else -1; the frame's fields go to out (sec,
    fns, arb, ext, rx, nb, channel start, channel end), its data to f_data[nf] (zero-filled after)."""
    if buf[i] != 40:                                   # (
        return -1
    i += 1
    st = i
    sec = 0
    d = np.int64(buf[i]) - 48
    while 0 <= d <= 9:
        sec = sec * 10 + d
        i += 1
        d = np.int64(buf[i]) - 48
    if i == st or i - st > 18 or sec > _SEC_MAX or buf[i] != 46:
        return -1
    i += 1
    st = i
    fns = 0
    d = np.int64(buf[i]) - 48
    while 0 <= d <= 9 and i - st < 9:
        fns = fns * 10 + d
        i += 1
        d = np.int64(buf[i]) - 48
    k = i - st
    while 0 <= d <= 9:
        i += 1
        d = np.int64(buf[i]) - 48
    if i == st or buf[i] != 41 or buf[i + 1] != 32:
        return -1
    while k < 9:
        fns *= 10
        k += 1
    i += 2
    cha = i
    c = buf[i]
    while not ws[c]:
        if c >= 128:                                   # Unicode rules of \S: the reader's own regex decides
            return -1
        i += 1
        c = buf[i]
    chb = i
    if chb == cha or c != 32:
        return -1
    i += 1
    st = i
    arb = 0
    h = hexv[buf[i]]
    while h >= 0 and i - st < 9:
        arb = arb * 16 + h
        i += 1
        h = hexv[buf[i]]
    nh = i - st
    if not ((nh == 3 or nh == 8) and buf[i] == 35):
        return -1
    ext = nh == 8
    if ext and (arb & _ERR_FLAG) != 0:                 # error frame: the reader's careful path
        return -1
    i += 1
    nb = 0
    while nb < 8:
        hi = hexv[buf[i]]
        if hi < 0:
            break
        lo = hexv[buf[i + 1]]
        if lo < 0:
            break
        f_data[nf, nb] = hi * 16 + lo
        nb += 1
        i += 2
    rx = True
    c = buf[i]
    if c == 32 and (buf[i + 1] == 82 or buf[i + 1] == 84):
        rx = buf[i + 1] != 84
        i += 2
        c = buf[i]
    if c == 10 or c == 13:                             # the regex needs the newline
        for j in range(nb, 8):
            f_data[nf, j] = 0
        out[0] = sec
        out[1] = fns
        out[2] = arb
        out[3] = ext
        out[4] = rx
        out[5] = nb
        out[6] = cha
        out[7] = chb
        return i
    return -1


@njit
def _scan(buf, cap, hexv, ws, max_ch):
    """One pass over the log's bytes (lines end at \\n, \\r\\n or \\r, as in a text file read with
    universal newlines). Fast lines -> frame columns; other lines -> runs (start, end, first line index)
    for the reader's own code."""
    n = len(buf)
    f_line = np.empty(cap, np.int64)
    f_ns = np.empty(cap, np.int64)
    f_ts = np.empty(cap, np.float64)
    f_arb = np.empty(cap, np.int64)
    f_ext = np.empty(cap, np.bool_)
    f_rx = np.empty(cap, np.bool_)
    f_len = np.empty(cap, np.int64)
    f_ch = np.empty(cap, np.int32)
    f_data = np.empty((cap, 8), np.uint8)     # rows written whole (zeros after the data)
    runs = np.empty((cap + 1, 3), np.int64)
    tab = np.empty((max_ch, 3), np.int64)  # channel table: start, end (in buf), first line
    nch = 0
    nf = 0
    nr = 0
    lineno = 0
    last = -1
    out = np.zeros(8, np.int64)
    last_sec = -1
    shift = 0
    lim = n                                # lines starting before lim end in \\n or \\r
    while lim > 0 and buf[lim - 1] != 10 and buf[lim - 1] != 13:
        lim -= 1
    pos = 0
    while pos < n:
        e = _parse(buf, pos, hexv, ws, f_data, nf, out) if pos < lim else -1   # (a last line without
        ok = e >= 0                                                            # newline: not for the regex)
        if not ok:
            e = pos
            while e < n and buf[e] != 10 and buf[e] != 13:
                e += 1
        end = e + 1
        if e < n and buf[e] == 13 and e + 1 < n and buf[e + 1] == 10:
            end = e + 2
        end = min(end, n)
        if ok:
            sec, fns, arb, ext, rx, nb, cha, chb = out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7]
            c = -1
            if last >= 0 and _same(buf, tab[last, 0], tab[last, 1], cha, chb):
                c = last
            else:
                for j in range(nch):
                    if _same(buf, tab[j, 0], tab[j, 1], cha, chb):
                        c = j
                        break
                if c < 0:
                    if nch == len(tab):    # more channels than FrameArrays can number: caller raises
                        return (nf, f_line, f_ns, f_ts, f_arb, f_ext, f_rx, f_len, f_ch, f_data, runs[:nr],
                                tab, -1)
                    tab[nch, 0] = cha
                    tab[nch, 1] = chb
                    tab[nch, 2] = lineno
                    c = nch
                    nch += 1
            last = c
            f_line[nf] = lineno
            f_ns[nf] = sec * 1000000000 + fns
            if sec != last_sec:
                last_sec = sec
                shift = _shift(sec) if sec >= 8388608 else 0
            f_ts[nf] = _ns_to_seconds(sec, fns, shift)
            f_arb[nf] = arb & _ERR_MASK
            f_ext[nf] = ext
            f_rx[nf] = rx
            f_len[nf] = nb
            f_ch[nf] = c
            nf += 1
        else:
            if nr > 0 and runs[nr - 1, 1] == pos:
                runs[nr - 1, 1] = end
            else:
                runs[nr, 0] = pos
                runs[nr, 1] = end
                runs[nr, 2] = lineno
                nr += 1
        lineno += 1
        pos = end
    return (nf, f_line, f_ns, f_ts, f_arb, f_ext, f_rx, f_len, f_ch, f_data, runs[:nr], tab[:nch], lineno)


class _Empty:
    @staticmethod
    def read(_n=-1):
        return ""


def _text(raw) -> str:
    """Bytes of whole lines -> the text the reader's file would give (UTF-8 with U+FFFD, universal
    newlines)."""
    text = bytes(raw).decode("utf-8", errors="replace")
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text


def _head_lines(raw, n: int = 200) -> list[str]:
    """The first n lines as the reader's readline() gives them."""
    k = 1 << 16
    while True:
        chunk = raw[:k + 1] if raw[k - 1:k] == b"\r" else raw[:k]   # never split a \r\n
        text = _text(chunk)
        if k >= len(raw) or text.count("\n") >= n:
            break
        k *= 4
    return list(_lines_of(text))[:n]     # (a chunk short of the file holds n whole lines)


def _fallback(reader: CandumpReader):
    return FrameArrays.from_messages(reader), reader.stats, reader.channels


def read_candump_arrays(path_or_file, channel=None, time_mode: str = "auto", quiet: bool = False):
    """(frames, stats, channels) of a candump log: exactly ``list(CandumpReader(path, channel, time_mode))``
    as `FrameArrays`, and the reader's ``stats`` / ``channels`` afterwards.

    `path_or_file`: a path (str / os.PathLike), a binary file object (read as the reader reads a text file
    opened with universal newlines, UTF-8, errors="replace") or a text file object (read through the
    reader itself)."""
    if isinstance(path_or_file, (str, os.PathLike)):
        path = os.fspath(path_or_file)
        if not HAVE_NUMBA:
            return _fallback(CandumpReader(path, channel=channel, time_mode=time_mode, quiet=quiet))
        reader = CandumpReader(io.StringIO(), channel=channel, time_mode=time_mode, name=path, quiet=quiet)
        try:
            with open(path, "rb") as f:
                try:                     # the page cache scanned in place (no copy of a 60 MB log)
                    raw = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
                except (OSError, ValueError):  # empty file, pipe, special file
                    raw = f.read()
        except OSError as e:
            raise LogError(f"cannot open log {path}: {e.strerror or e}") from None
        try:
            return _read_bytes(raw, reader)
        finally:
            if isinstance(raw, mmap.mmap):
                try:
                    raw.close()
                except BufferError:      # still exported by a traceback's frame: the GC closes it
                    pass
    f = path_or_file
    name = getattr(f, "name", "<stream>")
    if isinstance(f, io.TextIOBase) or not HAVE_NUMBA:
        if not isinstance(f, io.TextIOBase):
            f = io.TextIOWrapper(f, encoding="utf-8", errors="replace")
        return _fallback(CandumpReader(f, channel=channel, time_mode=time_mode, name=str(name), quiet=quiet))
    reader = CandumpReader(io.StringIO(), channel=channel, time_mode=time_mode, name=str(name), quiet=quiet)
    return _read_bytes(f.read(), reader)


def _read_bytes(raw: bytes, reader: CandumpReader):
    """The batch path over a whole log's bytes, with `reader` (fresh, not iterated) doing every line the
    scanner does not take."""
    buf = np.frombuffer(raw, np.uint8)
    (nf, f_line, f_ns, f_ts, f_arb, f_ext, f_rx, f_len, f_ch, f_data, runs, tab,
     nlines) = _scan(buf, len(buf) // _MIN_FAST + 1, _HEXV, _WS, MAX_CHANNELS)
    del buf                              # (an mmap cannot close while exported)
    if nlines < 0:
        raise ValueError(f"more than {MAX_CHANNELS} channels in one log")
    f_line, f_ch = f_line[:nf], f_ch[:nf]
    names = [raw[a:b].decode("ascii") for a, b, _ in tab]
    stats, channels, want = reader.stats, reader.channels, reader.channel

    # the reader's state as its __iter__ sets it up
    mode = reader.time_mode
    if mode == "auto":
        mode = reader._relative_mode(_head_lines(raw))
    reader._delta = mode == "delta"
    reader._acc = 0
    reader._lineno = 0
    reader._nframes = 0

    counts = np.bincount(f_ch, minlength=len(names)) if nf else np.zeros(len(names), np.int64)
    want_idx = names.index(want) if want is not None and want in names else -1
    if want is None:
        keep = None
    else:
        keep = f_ch == want_idx
    # Counter keys in the order the reader would create them: a fast line's channel / other_channel key
    # is created at its first occurrence, interleaved with the careful lines' keys
    events = [(int(first), channels, nm) for nm, (_, _, first) in zip(names, tab)]
    if keep is not None and not keep.all():
        events.append((int(f_line[np.argmin(keep)]), stats, "other_channel"))
    events.sort(key=lambda ev: ev[0])
    ev = 0
    slow_msgs, slow_lines = [], []
    empty = _Empty()
    for start, end, first in runs:
        while ev < len(events) and events[ev][0] < first:
            events[ev][1][events[ev][2]] += 0
            ev += 1
        reader._lineno = int(first)
        for msg in reader._chunks(_text(raw[start:end]), empty):
            slow_msgs.append(msg)
            slow_lines.append(reader._lineno - 1)
    for _, counter, key in events[ev:]:
        counter[key] += 0
    for nm, k in zip(names, counts):
        channels[nm] += int(k)
    nkeep = nf if keep is None else int(keep.sum())
    if nkeep < nf:
        stats["other_channel"] += nf - nkeep
    reader._lineno = nlines
    reader._nframes += nkeep
    stats["lines"], stats["frames"] = reader._lineno, reader._nframes
    reader._summary()

    fast = FrameArrays(ts_ns=f_ns[:nf], timestamp=f_ts[:nf], arbitration_id=f_arb[:nf], is_extended=f_ext[:nf],
                       is_rx=f_rx[:nf], is_error=np.zeros(nf, bool), is_remote=np.zeros(nf, bool),
                       is_fd=np.zeros(nf, bool), brs=np.zeros(nf, bool), esi=np.zeros(nf, bool),
                       dlc=f_len[:nf], length=f_len[:nf].copy(), data=f_data[:nf],
                       channel=f_ch.astype(np.int16), channels=names)
    if keep is not None and nkeep < nf:
        fast = fast.take(keep)
        f_line = f_line[keep]
    if not slow_msgs:                    # the table is in order of first appearance already
        return fast, stats, channels
    slow = FrameArrays.from_messages(slow_msgs)
    both = FrameArrays.concat([fast, slow])
    order = np.argsort(np.concatenate([f_line, np.array(slow_lines, np.int64)]), kind="stable")
    return both.take(order), stats, channels


@njit
def _format(sec, frac, arb, ext, data, length, ch, hexchars):
    n = len(sec)
    size = 0
    for r in range(n):
        s = sec[r]
        nd = 1
        if s < 0:
            nd += 1
            s = -s
        while s >= 10:
            s //= 10
            nd += 1
        size += 1 + nd + 1 + 6 + 2 + len(ch) + 1 + (8 if ext[r] else 3) + 1 + 2 * length[r] + 1
    out = np.empty(size, np.uint8)
    p = 0
    for r in range(n):
        out[p] = 40
        p += 1
        s = sec[r]
        if s < 0:
            out[p] = 45
            p += 1
            s = -s
        nd = 1
        t = s
        while t >= 10:
            t //= 10
            nd += 1
        for j in range(nd - 1, -1, -1):
            out[p + j] = 48 + s % 10
            s //= 10
        p += nd
        out[p] = 46
        p += 1
        f = frac[r]
        for j in range(5, -1, -1):
            out[p + j] = 48 + f % 10
            f //= 10
        p += 6
        out[p] = 41
        out[p + 1] = 32
        p += 2
        for j in range(len(ch)):
            out[p + j] = ch[j]
        p += len(ch)
        out[p] = 32
        p += 1
        if ext[r]:
            v = arb[r] & 0x1FFFFFFF
            nh = 8
        else:
            v = arb[r] & 0x7FF
            nh = 3
        for j in range(nh - 1, -1, -1):
            out[p + j] = hexchars[v & 15]
            v >>= 4
        p += nh
        out[p] = 35
        p += 1
        for j in range(length[r]):
            b = data[r, j]
            out[p] = hexchars[b >> 4]
            out[p + 1] = hexchars[b & 15]
            p += 2
        out[p] = 10
        p += 1
    return out


def format_candump_arrays(timestamp, arbitration_id, is_extended, data, length, channel: str) -> bytes:
    """Classic data frames as ``candump -L`` lines: byte for byte what ``CandumpWriter.write(can.Message(
    timestamp=t, arbitration_id=.., data=data[i, :length[i]], is_extended_id=.., channel=channel))``
    writes for each row, concatenated (ns = round(t * 1e9), then rounded to the nearest µs).
    An empty `channel` is the writer's default, ``vcan0``."""
    t = np.asarray(timestamp, dtype=np.float64)
    arb = np.asarray(arbitration_id, dtype=np.int64)
    ext = np.asarray(is_extended, dtype=bool)
    data = np.asarray(data, dtype=np.uint8)
    length = np.asarray(length, dtype=np.int64)
    n = len(t)
    if data.ndim != 2 or len(data) != n or len(arb) != n or len(ext) != n or len(length) != n:
        raise ValueError("timestamp, arbitration_id, is_extended, data (n, W) and length must have n rows")
    if n and (length.min() < 0 or length.max() > data.shape[1]):
        raise ValueError("length outside 0..data.shape[1]")
    channel = channel or "vcan0"
    if not n:
        return b""
    if not np.isfinite(t).all():
        raise ValueError("non-finite timestamp")
    if not HAVE_NUMBA:
        return "".join(format_frame(round(float(t[i]) * 1_000_000_000), channel, int(arb[i]),
                                    data[i, :length[i]].tobytes(), is_extended_id=bool(ext[i]))
                       for i in range(n)).encode("ascii")
    ns = np.rint(t * 1e9)
    if np.abs(ns).max() >= 2.0 ** 63 - 1024:
        raise ValueError("timestamp beyond the int64 nanosecond range")
    us = (ns.astype(np.int64) + 500) // 1000
    sec, frac = np.divmod(us, 1_000_000)
    ch = np.frombuffer(channel.encode("ascii"), np.uint8).copy()
    return _format(sec, frac, arb, ext, data, length, ch, _HEXCHARS).tobytes()
