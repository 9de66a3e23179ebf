# cython: cdivision=True
# (compiled with C division: every operand of // and % in this module is >= 0, where C and Python agree)
"""The batch front end of replay for candump logs: lines of the log format are scanned straight from
the file's bytes into the pipeline kernel (`Pipeline.take_raw`), every other line goes, in order and with
its line number, through `CandumpReader`'s own code (`_line`) — so frames, counts and warnings are the
reader's exactly (tests/test_kernel_replay.py: compiled, this scan; plain, the reader). Compiled with the kernel (dbc/_compiled.py).

A fast line: ``(SECONDS.FRACTION) CHANNEL ID#DATA`` + optional `` R``/`` T``, ``\\n`` or ``\\r\\n``: ASCII,
ID of 3 or 8 hex digits (no error flag), 0..8 data bytes. Its stamp is taken as the reader takes it
(``ns / 1e9`` rounded like Python's int / int, then to whole µs as the pipeline does).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / cimported functions (candump_scan.pxd)
    from dbc.layout import round_half_even
    from estimator.kernel.contract import F_EXTENDED
from estimator.kernel.outputs import RECORD_HEAD

CAN_ERR_FLAG = 0x20000000
CAN_ERR_MASK = 0x1FFFFFFF
TWO_53 = 9007199254740992             # 2**53 (a C constant compiled: no int object per line)


def _hex(c: int) -> int:
    """Value of an ASCII hex digit, -1 if it is none."""
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


#: _hex of every byte value, 255 for a non-digit (the scanner's table look-up)
_HEX_VALUE = bytes(_hex(c) & 0xFF for c in range(256))


def ns_to_seconds(sec: int, fns: int) -> float:
    """(sec * 10**9 + fns) / 10**9 rounded like Python's int / int (correctly, half to even)."""
    n = sec * 1000000000 + fns
    if n < TWO_53:                     # both operands exact doubles, IEEE division is exact-rounded
        return n / 1e9
    # the quotient lies in sec's binade [2**e, 2**(e+1)): k = round(n / 1e9 * 2**s), s = 53 - e
    e = 0                              # the bit length of sec (math.frexp(float(sec))[1], exactly)
    x = sec
    while x:
        e += 1
        x >>= 1
    s = 53 - e
    num = fns << s
    q = num // 1000000000
    r = num - q * 1000000000
    k = (sec << s) + q
    if 2 * r > 1000000000 or (2 * r == 1000000000 and (k & 1) == 1):
        k += 1
    return k * (2.0 ** -s)


class CandumpScan:
    """Counts of one log's fast lines, and the slow-line hook (a Python callable taking the line bytes)."""

    def __init__(self, slow, want: bytes | None):
        self.slow = slow
        self.want = want            # only frames of this channel (None: all)
        self.lines = 0
        self.frames = 0
        self.other_channel = 0
        self.channels = {}          # channel bytes -> frames seen on it (fast lines)
        self.first_channel = None
        self.run_channel = b""      # the channel of the current run of lines and its count
        self.run_count = 0
        if not cython.compiled:
            self.data = bytearray(8)

    def flush_channels(self) -> None:
        if self.run_count:
            self.channels[self.run_channel] = self.channels.get(self.run_channel, 0) + self.run_count
            self.run_count = 0

    def scan(self, pipe, buf: bytes, start: int, end: int) -> None:
        """Every line of buf[start:end] (whole lines; the last may lack its newline at the end of a file)."""
        b = buf                             # compiled: the bytes' own memory (no bounds-checked index)
        i = start
        while i < end:
            j = self._fast(pipe, b, i, end)     # a fast line is found to its end as it is parsed
            slow = j < 0
            if slow:
                j = i
                while j < end and b[j] != 10 and b[j] != 13:
                    j += 1
            nxt = j + 1
            if j < end and b[j] == 13:
                if j + 1 < end and b[j + 1] == 10:
                    nxt = j + 2
                else:                       # a lone \r: the reader's universal newlines split there
                    nxt = self._next_newline(b, j, end)
            if nxt > end:
                nxt = end
            if slow:
                self.slow(pipe, buf[i:nxt])
            i = nxt

    def _next_newline(self, buf, j: int, end: int) -> int:
        """A lone \\r at j: the slow path gets everything up to the next \\n (it splits like the reader)."""
        k = j + 1
        while k < end and buf[k] != 10:
            k += 1
        return k + 1

    def _fast(self, pipe, buf, i: int, end: int) -> int:
        """Take the line at buf[i:end] if it is a fast line (see module docstring): the index of its end (its
        first \\n or \\r, or `end`), else -1 (nothing taken). Every character class of the line excludes
        \\n and \\r, so the line ends where the grammar meets the first of them."""
        if end - i < 10 or buf[i] != 40:                   # "("
            return -1
        p = i + 1
        sec = 0
        nd = 0
        while p < end and 48 <= buf[p] <= 57:
            if nd >= 18:
                return -1
            sec = sec * 10 + (buf[p] - 48)
            nd += 1
            p += 1
        if nd == 0 or p >= end or buf[p] != 46:            # "."
            return -1
        p += 1
        fns = 0
        nf = 0
        while p < end and 48 <= buf[p] <= 57:
            if nf < 9:
                fns = fns * 10 + (buf[p] - 48)
            nf += 1
            p += 1
        if nf == 0 or p + 1 >= end or buf[p] != 41 or buf[p + 1] != 32:     # ") "
            return -1
        while nf < 9:                                      # (digits beyond the 9th were dropped)
            fns *= 10
            nf += 1
        p += 2
        c0 = p
        while p < end and buf[p] != 32:
            if buf[p] < 33 or buf[p] > 126:
                return -1
            p += 1
        c1 = p
        if c1 == c0 or p >= end:
            return -1
        p += 1
        h0 = p
        arb = 0
        hv = _HEX_VALUE
        while p < end and buf[p] != 35:                    # "#"
            d = hv[buf[p]]
            if d == 255:
                return -1
            arb = (arb << 4) | d
            p += 1
        nh = p - h0
        if (nh != 3 and nh != 8) or p >= end:
            return -1
        ext = nh == 8
        if ext:
            if arb & CAN_ERR_FLAG:                         # an error frame: the careful path
                return -1
            arb &= CAN_ERR_MASK
        p += 1
        n = 0
        while p + 1 < end and buf[p] != 32 and buf[p] != 13 and buf[p] != 10:
            hi = hv[buf[p]]
            lo = hv[buf[p + 1]]
            if hi == 255 or lo == 255 or n >= 8:
                return -1
            self.data[n] = (hi << 4) | lo
            n += 1
            p += 2
        if p < end and buf[p] != 10 and buf[p] != 13:
            if buf[p] != 32:
                return -1
            # " R" / " T" and nothing after
            if p + 1 >= end or (buf[p + 1] != 82 and buf[p + 1] != 84) or \
                    (p + 2 < end and buf[p + 2] != 10 and buf[p + 2] != 13):
                return -1
            p += 2
        # ---- a frame: count it as the reader does, then into the pipeline
        self.lines += 1
        if self.run_count == 0 or not _same(buf, c0, c1, self.run_channel):
            self.flush_channels()
            self.run_channel = buf[c0:c1]
        self.run_count += 1
        if self.want is not None and self.run_channel != self.want:
            self.other_channel += 1
            return p
        if self.first_channel is None:
            self.first_channel = self.run_channel
        self.frames += 1
        ts = ns_to_seconds(sec, fns)
        if cython.compiled:
            pipe.take_raw(round_half_even(ts * 1e6), arb, F_EXTENDED if ext else 0, self.data, n)
        else:
            pipe.take_raw(round_half_even(ts * 1e6), arb, F_EXTENDED if ext else 0, bytes(self.data[:n]), n)
        return p


def _same(buf, a: int, b: int, name: bytes) -> bool:
    """buf[a:b] == name."""
    if b - a != len(name):
        return False
    nm = name                          # compiled: the bytes' own memory
    for k in range(b - a):
        if buf[a + k] != nm[k]:
            return False
    return True


_HEX_DIGITS = b"0123456789ABCDEF"


def format_frames_text(frames: list, channel: str) -> str:
    """format_frames with Python's string formatting (what plain Python runs; the compiled one's reference)."""
    parts = []
    for t_us, aid, ext, data in frames:
        ident = f"{aid:08X}" if ext else f"{aid & 0x7FF:03X}"
        parts.append(f"({t_us // 1000000}.{t_us % 1000000:06d}) {channel} {ident}#{data.hex().upper()}\n")
    return "".join(parts)


class _Stamps:
    """The seconds' digits of the last stamp a formatter wrote (most lines repeat them)."""

    def __init__(self):
        self.last_sec = -1
        self.ns = 0                    # its digits are dg[24 - ns:24]
        if not cython.compiled:
            self.dg = bytearray(24)


def _put_line(o, p: int, st: _Stamps, t_us: int, aid: int, ext: bool, d, d0: int, n: int, cp, nch: int) -> int:
    """One candump -L line (data d[d0:d0 + n]) written at o[p:] (room for 48 + nch + 2 n bytes); the position
    after it."""
    hx = _HEX_DIGITS
    t = t_us
    neg = t < 0
    if neg:
        t = -t
    sec = t // 1000000
    frac = t - sec * 1000000
    if neg and frac:                   # floor division of a negative stamp, as Python's // and %
        sec += 1
        frac = 1000000 - frac
    o[p] = 40                          # (
    p += 1
    if neg:
        o[p] = 45                      # -
        p += 1
    if sec != st.last_sec:
        st.last_sec = sec
        ns = 0
        while True:
            st.dg[23 - ns] = 48 + sec % 10
            ns += 1
            sec //= 10
            if sec == 0:
                break
        st.ns = ns
    ns = st.ns
    for k in range(ns):
        o[p + k] = st.dg[24 - ns + k]
    p += ns
    o[p] = 46                          # .
    k = 5
    while k >= 0:
        o[p + 1 + k] = 48 + frac % 10
        frac //= 10
        k -= 1
    o[p + 7] = 41                      # )
    o[p + 8] = 32
    p += 9
    for k in range(nch):
        o[p + k] = cp[k]
    p += nch
    o[p] = 32
    p += 1
    a = aid if ext else aid & 0x7FF
    nd = 8 if ext else 3
    k = nd - 1
    while k >= 0:
        o[p + k] = hx[a & 15]
        a >>= 4
        k -= 1
    p += nd
    o[p] = 35                          # #
    p += 1
    for k in range(n):
        b = d[d0 + k]
        o[p] = hx[b >> 4]
        o[p + 1] = hx[b & 15]
        p += 2
    o[p] = 10
    return p + 1


def format_frames(frames: list, channel: str) -> str:
    """candump -L lines of output frames (t_us, arbitration_id, is_extended, data), as CandumpWriter writes
    them for the same can.Message (stamps whole µs): ``(SEC.USEC) CHANNEL ID#DATA``, the ID in 3 (or 8, when
    extended) upper-case hex digits, the data in upper-case hex. Written byte by byte into one buffer (no
    string per field: compiled, ~0.1 µs a frame). Plain Python takes the f-string twin (4x faster there),
    held equal to this one by tests/test_candump_format.py."""
    if not cython.compiled:
        return format_frames_text(frames, channel)
    ch = channel.encode("ascii", "replace")
    nch = len(ch)
    out = bytearray(len(frames) * (48 + nch))
    o = out                            # compiled: pointers into the buffers (no bounds-checked index)
    st = _Stamps()
    p = 0
    for t_us, aid, ext, data in frames:
        n = len(data)
        if p + 48 + nch + 2 * n > len(out):
            out.extend(bytes(len(out) + 48 + nch + 2 * n))
            o = out                    # (moved)
        p = _put_line(o, p, st, t_us, aid, ext, data, 0, n, ch, nch)
    return out[:p].decode("ascii")


def format_records(records, count: int, channel: str) -> str:
    """format_frames() of the compiled kernel's output records (estimator/kernel/outputs.py RECORD_HEAD:
    `count` frames, no Python object each): the same lines (tests/test_candump_format.py)."""
    ch = channel.encode("ascii", "replace")
    nch = len(ch)
    head = RECORD_HEAD
    out = bytearray(count * (48 + nch) + 2 * len(records))
    o = out
    r = records
    st = _Stamps()
    p = 0
    q = 0
    for _ in range(count):
        u = 0
        for k in range(8):
            u = (u << 8) | r[q + 7 - k]
        aid = r[q + 8] | (r[q + 9] << 8) | (r[q + 10] << 16) | (r[q + 11] << 24)
        n = r[q + 13]
        p = _put_line(o, p, st, cython.cast(cython.longlong, u), aid, r[q + 12] != 0, r, q + head, n, ch, nch)
        q += head + n
    return out[:p].decode("ascii")
