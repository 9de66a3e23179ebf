"""Receive checks of one input message (pure, deterministic, counted): DLC, E2E CRC, alive counter,
value range, timeout. The order of the checks on one frame and what each does (docs/dbc.md, "Receive
checks"):

1. DLC: data length != DBC length -> ``dlc``. Rejected.
2. CRC (E2E messages, unless e2e is off): byte 0 != CRC-8H2F -> ``crc``. Rejected; the counter history is
   not touched (a corrupted counter must not resynchronise it).
3. Alive counter (E2E messages: the low nibble of byte 1; a production DBC's own counter signal(s) named
   in the signal map, LSB part first, modulo 2^bits), delta = (counter - previous) mod modulus:
   * 1 -> fine;
   * 0 -> ``counter_repeated`` (rejected: no new data); when the same value arrives `stuck_after` (3) or
     more times in a row, each of those frames counts as ``counter_stuck`` instead (a frozen sender);
   * 2..max_delta -> ``counter_skipped``: accepted (CRC good, data new), ``frames_lost`` += delta - 1;
   * above max_delta (default ceil(timeout factor): more frames missing than fit before a timeout, so an
     old, reordered or foreign frame, or a sender restart) -> ``counter_sequence``: rejected, and its
     counter becomes the reference (a restarted sender is back with its next frame), as AUTOSAR's
     MaxDeltaCounter / WRONGSEQUENCE.
   The first frame, and the first frame after a timeout, only (re)synchronise the counter — except that
   an unchanged counter is never new data, so a frozen sender stays rejected (and times out).
4. Range, per signal: a value outside its DBC [min, max] or equal to a DBC choice named invalid/SNA/error
   is invalid; the frame's other signals stay valid. Counted once per signal in ``range``, except a DBC
   choice (a not-available pattern), which the plausibility of the measurement counts (plausibility.py).
5. Timeout: the message's last accepted frame is older than its timeout (timeout factor x cycle time, or
   the signal map's cycle time). Evaluated from frame stamps too, so counts do not depend on how often the
   caller polls (live and replay count the same). Each transition into timeout counts ``timeout``.

``e2e errors`` = dlc + crc + counter_repeated + counter_skipped + counter_stuck + counter_sequence.
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import (K_COUNTER_REPEATED, K_COUNTER_SEQUENCE, K_COUNTER_SKIPPED,
                                           K_COUNTER_STUCK, K_CRC, K_DLC, K_FRAMES_LOST, K_OK, K_RANGE,
                                           K_TIMEOUT, N_KINDS)
from dbc.layout import MessageLayout

if not cython.compiled:                # compiled: cimported C functions (checks.pxd)
    from dbc.layout import decode, e2e_ok

#: counter modes
NO_COUNTER, E2E_COUNTER, SIGNAL_COUNTER = 0, 1, 2


class CounterPart:
    """One part of a production DBC's alive counter: its signal and where its bits go (LSB part first)."""

    def __init__(self, signal, shift: int):
        self.signal = signal            # dbc.layout.SignalLayout
        self.shift = shift


class MessageCheck:
    """Receive-check state and counts of one input message (see the module docstring)."""

    def __init__(self, lay: MessageLayout, timeout: float, e2e: bool, counter, max_delta: int,
                 stuck_after: int = 3):
        """`timeout` in s (< 0: none); `counter`: None, or the message's own counter signal name(s),
        LSB part first (ignored for E2E messages, whose counter is the low nibble of byte 1)."""
        self.layout = lay
        self.name = lay.name
        self.length = lay.length
        self.timeout = timeout
        self.last_t = 0.0
        self.has_last = False
        self.timed_out = True
        self.stuck_after = stuck_after
        self.last_counter = -1
        self.same_count = 0
        self.lost = 0                   # frames the receiver itself lost since the last one (note_lost)
        self.e2e = 0                    # its E2E errors (dlc .. counter_sequence: the kinds 4..9)
        self.counter_mode = NO_COUNTER
        self.check_crc = e2e and lay.has_e2e
        self.parts = []
        self.counter_mod = 16
        if self.check_crc:
            self.counter_mode = E2E_COUNTER
        elif counter is not None and e2e:
            names = (counter,) if isinstance(counter, str) else tuple(counter)
            by_name = {s.name: s for s in lay.signals}
            shift = 0
            for name in names:
                s = by_name.get(name)
                if s is None or s.is_float or s.signed or s.length > 16:
                    raise ValueError(f"{lay.name}.{name}: not an unsigned integer signal of the message "
                                     "(alive counter)")
                self.parts.append(CounterPart(s, shift))
                shift += s.length
            if not self.parts or shift > 16:
                raise ValueError(f"{lay.name}: alive counter of 1..16 bits expected, got {names}")
            self.counter_mode = SIGNAL_COUNTER
            self.counter_mod = 1 << shift
        self.max_delta = min(max_delta, self.counter_mod - 1)
        # signals whose raw field can hold an invalid value (DBC range narrower than the field, or DBC
        # choices meaning invalid); the others cannot be out of range
        self.ranged = [s for s in lay.payload if _checkable(s)]
        if not cython.compiled:
            self.counts = [0] * N_KINDS         # (compiled: a C array of the same size)
        for k in range(N_KINDS):
            self.counts[k] = 0
        self.range_by_signal = {}
        self.bad = []                           # signals of the last frame that failed the range check

    # ------------------------------------------------------------------------------------ one frame
    def check(self, t: float, data, n: int) -> int:
        """Check one frame of this message (`n` data bytes, stamp `t` s). Returns K_OK (accepted; the
        layout's signals are decoded and `invalid` lists what failed its range), K_COUNTER_SKIPPED
        (accepted, frames lost) or the kind it was rejected with."""
        if n != self.length:
            return self._reject(K_DLC)
        kind = K_OK
        mode = self.counter_mode
        if mode == E2E_COUNTER:
            if not e2e_ok(self.layout, data):
                return self._reject(K_CRC)
            kind = self._alive(data[1] & 0x0F, t)
            if kind != K_OK and kind != K_COUNTER_SKIPPED:
                return self._reject(kind)
            decode(self.layout, data)
        elif mode == SIGNAL_COUNTER:           # a production DBC's alive counter (signal map)
            decode(self.layout, data)
            c = self._signal_counter()
            if c < 0:                          # a multiplexed counter absent from this frame
                if self.timeout >= 0.0 and self.has_last and t - self.last_t > self.timeout:
                    self._silent_before(t)
            else:
                kind = self._alive(c % self.counter_mod, t)
                if kind != K_OK and kind != K_COUNTER_SKIPPED:
                    return self._reject(kind)
        else:
            if self.timeout >= 0.0 and self.has_last and t - self.last_t > self.timeout:
                self._silent_before(t)
            decode(self.layout, data)
        self.last_t = t
        self.has_last = True
        self.timed_out = False
        self.counts[K_OK] += 1
        return kind

    def range_check(self) -> int:
        """After an accepted frame: out-of-range signals become not present and are listed in `bad`;
        returns how many (each counted in ``range``)."""
        bad = 0
        for s in self.ranged:
            v = s.value
            if not s.present or (s.lo <= v <= s.hi and (v < s.inv_lo or v > s.inv_hi)):   # in_range's quick case
                continue
            if not s.in_range(s.value):
                s.present = False
                if bad == 0:
                    self.bad = []
                self.bad.append(s)
                bad += 1
                if s.invalid and s.value in s.invalid:      # a not-available pattern (DBC value table):
                    continue                                # counted by the plausibility of its measurement
                self.counts[K_RANGE] += 1
                self.range_by_signal[s.name] = self.range_by_signal.get(s.name, 0) + 1
        return bad

    def _signal_counter(self) -> int:
        c = 0
        for p in self.parts:
            s = p.signal
            if not s.present:
                return -1
            c |= (cython.cast(cython.longlong, s.raw) if cython.compiled else s.raw) << p.shift
        return c

    def _alive(self, c: int, t: float) -> int:
        """Alive-counter check of an accepted-so-far frame: K_OK (in sequence), K_COUNTER_SKIPPED
        (accepted, lost frames counted) or the kind to reject it with."""
        last = self.last_counter
        if self.lost and last >= 0:     # frames we lost ourselves (note_lost) are no gap of the sender's
            last = self.last_counter = (last + self.lost) % self.counter_mod
        self.lost = 0
        silent = self.timed_out or (self.timeout >= 0.0 and t - self.last_t > self.timeout
                                    and self._silent_before(t))
        kind = K_OK
        if last >= 0:
            delta = (c - last) % self.counter_mod
            if delta == 0:  # never new data, not even after a timeout (a frozen sender stays stuck)
                self.same_count += 1
                return K_COUNTER_STUCK if self.same_count >= self.stuck_after else K_COUNTER_REPEATED
            if delta != 1 and not silent:
                if delta > self.max_delta:
                    self.last_counter = c
                    self.same_count = 1
                    return K_COUNTER_SEQUENCE
                kind = K_COUNTER_SKIPPED
                self.counts[K_COUNTER_SKIPPED] += 1
                self.e2e += 1
                self.counts[K_FRAMES_LOST] += delta - 1
        self.last_counter = c
        self.same_count = 1
        return kind

    def not_data(self, kind: int) -> None:
        """A remote or error frame on this ID (K_REMOTE / K_ERROR_FRAME): counted, no data, no E2E error."""
        self.counts[kind] += 1

    def _reject(self, kind: int) -> int:
        self.counts[kind] += 1
        if K_DLC <= kind <= K_COUNTER_SEQUENCE:     # (contract: the E2E kinds are 4..9)
            self.e2e += 1
        return kind

    def _silent_before(self, t: float) -> bool:
        """True when the message was timed out before the frame at `t` (its counter then only resyncs)."""
        if self.timed_out:
            return True
        if self.timeout >= 0.0 and self.has_last and t - self.last_t > self.timeout:
            self.timed_out = True
            self.counts[K_TIMEOUT] += 1
            return True
        return False

    # ------------------------------------------------------------------------------------- timeouts
    def poll_timeout(self, now: float) -> bool:
        """Timed out at `now` (never received counts as timed out); counts the transition."""
        if not self.has_last:
            return True
        if self.timeout >= 0.0 and now - self.last_t > self.timeout:
            if not self.timed_out:
                self.timed_out = True
                self.counts[K_TIMEOUT] += 1
            return True
        return False

    def note_lost(self, n: int, resync: bool) -> None:
        """`n` frames of this message were lost by the receiver itself (socket queue overflow, load
        shedding), not by the sender, before its next frame: its next counter is expected `n` further on,
        so only a gap beyond that is the sender's. `resync` (which message was lost is unknown), or a loss
        that cannot be told apart from a counter wrap: the counter resynchronises at the next frame."""
        if n <= 0:
            return
        if resync or self.lost + n >= self.counter_mod - 1:
            self.last_counter = -1
            self.lost = 0
        elif self.last_counter >= 0:
            self.lost += n

    def restart_time(self) -> None:
        """A new time base: timed out as before the first frame (nothing counted); the counter resyncs."""
        self.has_last = False
        self.timed_out = True

    def count(self, kind: int) -> int:
        return self.counts[kind]


def _checkable(s) -> bool:
    """Can the raw field of signal `s` hold a value the range check rejects?"""
    if s.invalid or s.is_float:
        return True
    if s.signed:
        raw_lo, raw_hi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << s.length) - 1
    a, b = raw_lo * s.scale + s.offset, raw_hi * s.scale + s.offset
    half = abs(s.scale) / 2            # float noise of the limits is far below half a bit
    return s.lo > min(a, b) + half or s.hi < max(a, b) - half
