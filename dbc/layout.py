"""Bit layout of DBC messages: where the estimator's pipeline kernel (estimator/kernel) reads signal bits
from frame bytes and writes them (dbc/codec.py keeps its own generated decoders for the sim and the tools,
held equal to cantools by tests/test_bus_codec.py).

One source, two ways to run (docs/architecture.md, "Compiled kernel"): plain Python, or compiled by
Cython from this same file with the types of layout.pxd (built at install when a C compiler is there).

    lay = MessageLayout(spec)          # from a dbc.codec.MessageSpec
    decode(lay, data)                  # every SignalLayout of lay.signals gets .present / .raw / .value
    for s in lay.payload: s.value = ...
    encode(lay, counter, buf)          # buf (bytearray, lay.length bytes): signals saturated, counter, CRC

Bit positions: a signal occupies bits [pos, pos + length) of the frame read as one integer, little-endian
(Intel signals) or big-endian (Motorola signals; DBC start bit = MSB in sawtooth numbering), as cantools
reads it. Values are raw * scale + offset (floats); a signed field is two's complement. Multiplexed
signals are present only when their multiplexer (itself present) holds one of their multiplexer IDs.
IEEE float signals are read and written through `struct`.
"""
from __future__ import annotations

import struct

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

from .e2e import INIT, TABLE, XOR_OUT

if not cython.compiled:                 # compiled: libc's floor (layout.pxd), the same function
    from math import floor

_FLOAT_FMT = {32: ("<f", ">f"), 64: ("<d", ">d")}
_CRC = bytes(TABLE)


def bit_position(start: int, length: int, big_endian: bool, frame_length: int) -> int:
    """Position of the signal's LSB in the frame integer (little-endian for Intel, big-endian for Motorola)."""
    if not big_endian:
        return start
    msb_lin = (start // 8) * 8 + (7 - start % 8)
    lsb_lin = msb_lin + length - 1
    return 8 * frame_length - 1 - lsb_lin


class SignalLayout:
    """One signal: where its bits are, how raw maps to physical, its range and its multiplexer."""

    def __init__(self, spec, index: int, frame_length: int):
        self.name = spec.name
        self.index = index
        self.length = spec.length
        self.big_endian = spec.byte_order == "big_endian"
        self.pos = bit_position(spec.start, spec.length, self.big_endian, frame_length)
        self.first_byte = self.pos // 8
        self.last_byte = (self.pos + spec.length - 1) // 8
        self.frame_length = frame_length
        self.mask = (1 << spec.length) - 1
        self.signed = spec.is_signed
        self.is_float = spec.is_float
        self.exact = not self.is_float and self.length <= 52    # the raw value is exact in a double (raw_of)
        self.scale = float(spec.scale)
        self.offset = float(spec.offset)
        self.lo = float(spec.lo)
        self.hi = float(spec.hi)
        self.invalid = tuple(float(v) for v in sorted(spec.invalid_values))
        known = [v for v in self.invalid if v == v]     # (a NaN equals nothing)
        self.inv_lo = min(known) if known else float("inf")     # no invalid value outside [inv_lo, inv_hi]
        self.inv_hi = max(known) if known else float("-inf")
        self.mux_parent = -1            # index of the multiplexer signal (set by MessageLayout)
        self.mux_ids: tuple = ()
        self.present = False
        self.raw = 0
        self.value = 0.0
        self.saturations = 0

    def in_range(self, v: float) -> bool:
        """Inside the DBC range and not a value whose DBC choice means invalid / not available."""
        if not (self.lo <= v <= self.hi):
            return False
        if v < self.inv_lo or v > self.inv_hi:
            return True
        for bad in self.invalid:
            if v == bad:
                return False
        return True


class MessageLayout:
    """The layout of one message (the signals in DBC order, the E2E fields, the multiplexers)."""

    def __init__(self, spec):
        self.name = spec.name
        self.frame_id = spec.frame_id
        self.extended = spec.is_extended
        self.length = spec.length
        self.signals = [SignalLayout(s, i, spec.length) for i, s in enumerate(spec.signals)]
        by_name = {s.name: s for s in self.signals}
        self.has_e2e = spec.e2e is not None
        self.e2e_ids = tuple(spec.e2e.ids) if self.has_e2e else (0,) * 16
        self.payload = [s for s in self.signals if s.name not in (spec.crc_signal, spec.counter_signal)]
        self.muxed = False
        for s, cs in zip(self.signals, spec.signals):
            parent = getattr(cs, "mux_signal", None)
            if parent is not None:
                s.mux_parent = by_name[parent].index
                s.mux_ids = tuple(int(i) for i in cs.mux_ids)
                self.muxed = True
        # decode order: every multiplexer before the signals it selects (parents first)
        order, seen = [], set()

        def visit(s):
            if s.index in seen:
                return
            if s.mux_parent >= 0:
                visit(self.signals[s.mux_parent])
            seen.add(s.index)
            order.append(s)

        for s in self.signals:
            visit(s)
        self.decode_order = order
        # every signal inside the frame's bits (a non-strict DBC may have one beyond them): plain Python
        # then reads and writes the frame as one integer (decode / encode), the byte loops otherwise
        self.fits = all(0 <= s.pos and s.pos + s.length <= 8 * spec.length for s in self.signals)
        self.any_big = any(s.big_endian for s in self.signals)


def get_raw(s: SignalLayout, data) -> int:
    """The signal's raw field as an unsigned integer, from the frame bytes `data`."""
    raw = 0
    L = s.frame_length
    for j in range(s.first_byte, s.last_byte + 1):
        b = data[L - 1 - j] if s.big_endian else data[j]
        shift = j * 8 - s.pos
        if shift >= 0:
            raw |= b << shift
        else:
            raw |= b >> -shift
    return raw & s.mask


def physical(s: SignalLayout, raw: int) -> float:
    """raw * scale + offset, the field read as two's complement for a signed signal."""
    if s.signed and (raw >> (s.length - 1)) & 1:
        return -float(((~raw) & s.mask) + 1) * s.scale + s.offset
    return raw * s.scale + s.offset


def frame_word(data, length: int, big_endian: bool) -> int:
    """The first `length` bytes of `data` read as one unsigned integer, little- or big-endian: the frame
    integer that bit positions count in (compiled: a 64-bit word, so only for length <= 8)."""
    if not cython.compiled:
        return int.from_bytes(data[:length], "big" if big_endian else "little")
    w = 0
    for j in range(length):
        w = (w << 8) | data[j if big_endian else length - 1 - j]
    return w


def put_words(buf, length: int, le: int, be: int) -> None:
    """Write the frame integers `le` (little-endian fields) and `be` (big-endian fields) ORed into
    buf[0:length] (compiled: 64-bit words, length <= 8)."""
    if not cython.compiled:
        if be:
            le |= int.from_bytes(be.to_bytes(length, "big"), "little")
        buf[0:length] = le.to_bytes(length, "little")
        return
    for j in range(length):
        buf[j] = ((le >> (8 * j)) | (be >> (8 * (length - 1 - j)))) & 0xFF


def decode(lay: MessageLayout, data) -> None:
    """Fill .present / .raw / .value of every signal from `data` (at least lay.length bytes).

    The frame is read as one integer each way (frame_word) and each field is a shift and a mask of it;
    a frame whose fields do not all lie inside its bits (a non-strict DBC), or longer than 8 bytes
    compiled, is read field by field (get_raw): the same bits."""
    L = lay.length
    words = lay.fits and (L <= 8 or not cython.compiled)
    le = 0
    be = 0
    if words:
        le = frame_word(data, L, False)
        if lay.any_big:
            be = frame_word(data, L, True)
    for s in lay.decode_order:
        if s.mux_parent >= 0:
            parent = lay.signals[s.mux_parent]
            if not parent.present or parent.raw not in s.mux_ids:
                s.present = False
                continue
        s.present = True
        if words:
            raw = ((be if s.big_endian else le) >> s.pos) & s.mask
        else:
            raw = get_raw(s, data)
        s.raw = raw
        if s.is_float:
            s.value = _float_value(s, raw)
        elif s.signed:
            s.value = physical(s, raw)
        else:                       # physical() of an unsigned field, inlined (a call less in plain Python)
            s.value = raw * s.scale + s.offset


def decode_bytes(lay: MessageLayout, data: bytes) -> None:
    """decode() for Python callers (a bytes object of at least lay.length bytes)."""
    decode(lay, data)


def _float_value(s: SignalLayout, raw: int) -> float:
    fmt = _FLOAT_FMT[s.length]
    return struct.unpack(fmt[0], raw.to_bytes(s.length // 8, "little"))[0] * s.scale + s.offset


def put_raw(s: SignalLayout, buf, raw: int) -> None:
    """OR the raw field bits into the frame bytes `buf` (the field's bits must be 0 before)."""
    r = raw & s.mask
    L = s.frame_length
    for j in range(s.first_byte, s.last_byte + 1):
        shift = j * 8 - s.pos
        if shift >= 0:
            b = (r >> shift) & 0xFF
        else:
            b = (r << -shift) & 0xFF
        if s.big_endian:
            buf[L - 1 - j] |= b
        else:
            buf[j] |= b


def raw_of(s: SignalLayout, v: float) -> int:
    """The raw field bits of a physical value already inside [lo, hi] (cantools' rounding)."""
    if s.is_float:
        fmt = _FLOAT_FMT[s.length]
        return int.from_bytes(struct.pack(fmt[0], (v - s.offset) / s.scale), "little")
    x = (v - s.offset) / s.scale
    if s.exact:                         # the raw value is exact in a double: the C path
        if not cython.compiled:         # (plain Python: the builtin round() of a float is round_half_even)
            return round(x) & s.mask
        return round_half_even(x) & s.mask   # (a negative field: its two's complement bits)
    r = round(x)
    return r & s.mask


def round_half_even(x: float) -> int:
    """Python's round(x) of a float (ties to even) in exact steps, so that it runs the same compiled
    (|x| < 2**52: x - floor(x) is exact there)."""
    f = floor(x)
    d = x - f
    # (plain Python: math.floor is an int already; Cython's shadow cast() would cost ~10 % of a replay)
    r = cython.cast(cython.longlong, f) if cython.compiled else f
    if d > 0.5 or (d == 0.5 and r & 1):
        return r + 1
    return r


def encode(lay: MessageLayout, counter: int, buf) -> None:
    """Frame bytes of lay's payload signals (their .value) into `buf` (lay.length bytes, zeroed here).

    A value outside [lo, hi] saturates at the limit and counts in the signal's .saturations (what a
    production sender does at full scale); NaN never reaches here (the callers check). E2E messages get
    the alive counter (low nibble of byte 1) and the profile-2 CRC (byte 0). The fields are ORed into one
    integer each way and written at once (put_words), or field by field (put_raw) where decode() reads
    field by field."""
    L = lay.length
    words = lay.fits and (L <= 8 or not cython.compiled)
    if not words:
        for j in range(L):
            buf[j] = 0
    le = 0
    be = 0
    for s in lay.payload:
        v = s.value
        if v < s.lo:
            v = s.lo
            s.saturations += 1
        elif v > s.hi:
            v = s.hi
            s.saturations += 1
        if s.exact:                 # raw_of()'s C path, inlined (a call less per signal in plain Python)
            x = (v - s.offset) / s.scale
            r = (round_half_even(x) if cython.compiled else round(x)) & s.mask
        else:
            r = raw_of(s, v)
        if not words:
            put_raw(s, buf, r)
        elif s.big_endian:
            be |= r << s.pos
        else:
            le |= r << s.pos
    if words:
        put_words(buf, L, le, be)
    if lay.has_e2e:
        c = counter & 0x0F
        buf[1] = (buf[1] & 0xF0) | c
        buf[0] = profile2_crc(buf, L, lay.e2e_ids[c])


def encode_bytes(lay: MessageLayout, counter: int) -> bytes:
    """encode() for Python callers: the frame as bytes."""
    buf = bytearray(lay.length)
    encode(lay, counter, buf)
    return bytes(buf[:lay.length])


def profile2_crc(data, length: int, data_id: int) -> int:
    """AUTOSAR E2E profile-2 CRC-8H2F over data[1:length] then the data-ID byte (dbc/e2e.py)."""
    crc = INIT
    tbl = _CRC                          # (compiled: the table's bytes)
    if cython.compiled:
        for j in range(1, length):
            crc = tbl[crc ^ data[j]]
    else:                               # (plain Python: iterating the bytes is faster than indexing them)
        for b in data[1:length]:
            crc = tbl[crc ^ b]
    return tbl[crc ^ data_id] ^ XOR_OUT


def profile2_crc_bytes(data: bytes, data_id: int) -> int:
    """profile2_crc() for Python callers."""
    return profile2_crc(data, len(data), data_id)


def e2e_ok(lay: MessageLayout, data) -> bool:
    """Byte 0 is the CRC of the frame with the data ID its counter selects."""
    return data[0] == profile2_crc(data, lay.length, lay.e2e_ids[data[1] & 0x0F])
