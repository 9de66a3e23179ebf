"""Receive checks of input frames (pure, deterministic, counted): DLC, E2E CRC, alive counter, value
range, per-message timeout.

    rx = RxChecker(codec, ids=None, no_e2e=False, timeout_factor=3.0)
    res = rx.check(frame)          # frame: anything with timestamp, arbitration_id, data (a can.Message)
    res = rx.check_raw(t, arbitration_id, data)
    rx.timed_out(now) -> set[str]  # messages silent for > timeout at `now` (caller's clock, never the wall clock)
    rx.counts                      # Counter of every kind below, rx.counts_by_message[name][kind]

Order of the checks on one frame and what each does (docs/dbc.md, "Receive checks"):

1. ID not among the checked messages (or a 29-bit frame with the number of an 11-bit one, and vice
   versa) -> ``ignored`` (not an error: a real bus carries other traffic);
   remote frames -> ``remote``; error frames -> ``error_frame``. Rejected.
2. DLC: data length != DBC length -> ``dlc``. Rejected.
3. CRC (E2E messages, unless `no_e2e`): byte 0 != CRC-8H2F -> ``crc``. Rejected; the counter history is
   not touched (a corrupted counter must not resynchronise it).
4. Alive counter (E2E messages, unless `no_e2e`), delta = (counter - previous) mod 16:
   * 1 -> fine;
   * 0 -> ``counter_repeated`` (rejected: no new data); when the same value arrives `stuck_after` (default 3)
     or more times in a row, each of those frames counts as ``counter_stuck`` instead (a frozen sender);
   * 2..max_delta -> ``counter_skipped``: accepted (CRC good, data new), ``frames_lost`` += delta - 1;
   * above max_delta (default ceil(timeout_factor): more frames missing than fit before a timeout, so an
     old, reordered or foreign frame, or a sender restart) -> ``counter_sequence``: rejected, and its
     counter becomes the reference (a restarted sender is back with its next frame), as AUTOSAR's
     MaxDeltaCounter / WRONGSEQUENCE.
   The first frame, and the first frame after a timeout, only (re)synchronise the counter — except that
   an unchanged counter is never new data, so a frozen sender stays rejected (and times out).
5. Range, per signal: a value outside its DBC [min, max] or equal to a DBC choice named invalid/SNA/error
   is left out of ``RxResult.signals`` and named in ``invalid_signals``; the other signals of the frame stay
   valid. Counted once per signal in ``range`` (and ``range_by_signal``).
   Messages of a production DBC (no E2EDataID) may name their own alive-counter signal
   (``counters={message: signal or [signals, LSB part first]}``, from the signal map's ``[messages.X]
   counter``): the same counter rules, modulo 2^bits of that counter (max_delta capped at 2^bits - 1);
   no CRC.
6. Timeout: per message, default `timeout_factor` × GenMsgCycleTime (or `timeouts[name]` in s). A message
   never received is timed out. `timed_out(now)` counts each transition into timeout in ``timeout``.

``e2e_errors`` = dlc + crc + counter_repeated + counter_skipped + counter_stuck + counter_sequence (the
status frame's E2EErrorCount).
"""
from __future__ import annotations

import math
from collections import Counter
from typing import Iterable, NamedTuple

from dbc.codec import Codec, MessageSpec
from dbc.e2e import profile2_crc

E2E_KINDS = ("dlc", "crc", "counter_repeated", "counter_skipped", "counter_stuck", "counter_sequence")


class RxResult(NamedTuple):
    ok: bool                      # frame accepted: its `signals` may be used
    message: str | None           # message name (None: not a checked ID)
    signals: dict                 # decoded physical values of the valid signals (empty when rejected)
    invalid_signals: frozenset    # signals out of range / flagged invalid (frame still ok)
    error_kind: str | None        # None, or the kind counted for this frame (see module docstring)
    t: float = 0.0


class _State:
    __slots__ = ("spec", "last_counter", "same_count", "last_t", "timeout", "timed_out", "check_e2e", "range",
                 "counts", "ids", "dec", "length", "name", "ok", "counter_sig", "counter_parts", "counter_mod",
                 "max_delta")

    def __init__(self, spec: MessageSpec, timeout: float | None, check_e2e: bool, codec: Codec,
                 counter, max_delta: int):
        self.spec = spec
        self.last_counter: int | None = None
        self.same_count = 0
        self.last_t: float | None = None
        self.timeout = timeout
        self.timed_out = True
        self.check_e2e = check_e2e and spec.e2e is not None
        # (name, lo, hi, invalid values) of every signal whose raw field can hold an invalid value: DBC range
        # narrower than the field, or DBC choices meaning invalid (the others cannot be out of range)
        self.range = tuple((s.name, s.lo, s.hi, s.invalid_values) for s in spec.signals
                           if s.name not in (spec.crc_signal, spec.counter_signal) and _checkable(s))
        self.counts: Counter[str] = Counter()
        self.ok = 0
        self.ids = spec.e2e.ids if spec.e2e is not None else ()
        self.dec = spec._dec if spec._dec is not None else (lambda data, _s=spec: codec.decode_spec(_s, data))
        self.length = spec.length
        self.name = spec.name
        self.counter_sig = None                 # production alive counter: signal name(s), LSB part first
        self.counter_parts: tuple = ()          # (signal, scale, offset, shift) per part
        self.counter_mod = 16
        if self.check_e2e:
            counter = None                      # our own scheme: the low nibble of byte 1
        elif counter is not None and check_e2e:
            names = (counter,) if isinstance(counter, str) else tuple(counter)
            parts, shift = [], 0
            for name in names:
                cs = spec.by_name.get(name)
                if cs is None or cs.is_float or cs.is_signed or cs.length > 16:
                    raise ValueError(f"{spec.name}.{name}: not an unsigned integer signal of the message "
                                     "(alive counter)")
                parts.append((name, cs.scale, cs.offset, shift))
                shift += cs.length
            if not parts or shift > 16:
                raise ValueError(f"{spec.name}: alive counter of 1..16 bits expected, got {names}")
            self.counter_sig = names
            self.counter_parts = tuple(parts)
            self.counter_mod = 1 << shift
        self.max_delta = min(max_delta, self.counter_mod - 1)


def _checkable(s) -> bool:
    if s.invalid_values or s.is_float:
        return True
    if s.is_signed:
        raw_lo, raw_hi = -(1 << (s.length - 1)), (1 << (s.length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << s.length) - 1
    a, b = raw_lo * s.scale + s.offset, raw_hi * s.scale + s.offset
    half = abs(s.scale) / 2            # float noise of the limits is far below half a bit
    return s.lo > min(a, b) + half or s.hi < max(a, b) - half


_EMPTY: frozenset = frozenset()


class RxChecker:
    def __init__(self, codec: Codec, ids: Iterable[str | int] | None = None, *, no_e2e: bool = False,
                 timeout_factor: float = 3.0, timeouts: dict[str, float] | None = None, stuck_after: int = 3,
                 max_delta: int | None = None, counters: dict | None = None):
        if timeout_factor <= 0:
            raise ValueError(f"timeout_factor must be > 0, got {timeout_factor}")
        if stuck_after < 2:
            raise ValueError(f"stuck_after must be >= 2, got {stuck_after}")
        if max_delta is None:
            max_delta = max(2, math.ceil(timeout_factor))
        if not 1 <= max_delta <= 15:
            raise ValueError(f"max_delta must be in 1..15, got {max_delta}")
        self.max_delta = max_delta
        self.codec = codec
        self.no_e2e = no_e2e
        self.stuck_after = stuck_after
        self._counts: Counter[str] = Counter()      # every kind but the two hot ones below
        self._frames = 0
        self._ok = 0
        self.range_by_signal: Counter[str] = Counter()
        timeouts = dict(timeouts or {})
        counters = dict(counters or {})
        specs = codec.messages if ids is None else [codec.message(i) for i in ids]
        self._states: dict[int, _State] = {}
        for spec in specs:
            to = timeouts.pop(spec.name, None)
            if to is None and spec.cycle_time:
                to = timeout_factor * spec.cycle_time
            self._states[spec.frame_id] = _State(spec, to, not no_e2e, codec, counters.pop(spec.name, None),
                                                 max_delta)
        if timeouts:
            raise ValueError(f"timeouts given for unchecked message(s): {', '.join(sorted(timeouts))}")
        if counters:
            raise ValueError(f"counters given for unchecked message(s): {', '.join(sorted(counters))}")

    @property
    def counts(self) -> Counter:
        """Counts of every kind (a fresh Counter: frames, ok, ignored, dlc, crc, counter_*, range, ...)."""
        c = Counter(self._counts)
        c["frames"] += self._frames
        c["ok"] += self._ok
        return c

    @property
    def counts_by_message(self) -> dict[str, Counter]:
        out = {}
        for st in self._states.values():
            c = Counter(st.counts)
            c["ok"] += st.ok
            out[st.name] = c
        return out

    # ------------------------------------------------------------------------------------------------
    @property
    def messages(self) -> list[str]:
        return [st.spec.name for st in self._states.values()]

    @property
    def e2e_errors(self) -> int:
        c = self._counts
        return sum(c[k] for k in E2E_KINDS)

    def timeout_of(self, message: str) -> float | None:
        for st in self._states.values():
            if st.spec.name == message:
                return st.timeout
        raise KeyError(message)

    def check(self, frame) -> RxResult:
        t = frame.timestamp
        if getattr(frame, "is_error_frame", False):
            self._frames += 1
            self._counts["error_frame"] += 1
            return RxResult(False, None, {}, _EMPTY, "error_frame", t)
        if getattr(frame, "is_remote_frame", False):
            self._frames += 1
            self._counts["remote"] += 1
            return RxResult(False, None, {}, _EMPTY, "remote", t)
        st = self._states.get(frame.arbitration_id)
        if st is not None and getattr(frame, "is_extended_id", st.spec.is_extended) != st.spec.is_extended:
            self._frames += 1                 # same number, other ID type (11 vs 29 bit): another frame
            self._counts["ignored"] += 1
            return RxResult(False, None, {}, _EMPTY, "ignored", t)
        return self.check_raw(t, frame.arbitration_id, frame.data)

    def check_raw(self, t: float, arbitration_id: int, data) -> RxResult:
        self._frames += 1
        st = self._states.get(arbitration_id)
        if st is None:
            self._counts["ignored"] += 1
            return RxResult(False, None, {}, _EMPTY, "ignored", t)
        if len(data) != st.length:
            return self._reject(st, "dlc", t)
        kind = None
        if st.check_e2e:
            if data[0] != profile2_crc(data, st.ids[data[1] & 0x0F]):
                return self._reject(st, "crc", t)
            kind = self._alive(st, data[1] & 0x0F, t)
            if kind is not None and kind != "counter_skipped":
                return self._reject(st, kind, t)
            sig = st.dec(data)
        elif st.counter_sig is not None:                # a production DBC's alive counter (signal map)
            sig = st.dec(data)
            c = 0
            for name, sc, off, shift in st.counter_parts:
                v = sig.get(name)
                if v is None:                            # a multiplexed counter absent from this frame
                    c = -1
                    break
                c |= round((v - off) / sc) << shift
            if c < 0:
                if st.timeout is not None and st.last_t is not None and t - st.last_t > st.timeout:
                    self._silent_before(st, t)
            else:
                kind = self._alive(st, c % st.counter_mod, t)
                if kind is not None and kind != "counter_skipped":
                    return self._reject(st, kind, t)
        else:
            if st.timeout is not None and st.last_t is not None and t - st.last_t > st.timeout:
                self._silent_before(st, t)
            sig = st.dec(data)
        invalid = _EMPTY
        for name, lo, hi, bad in st.range:
            v = sig.get(name)  # absent: a multiplexed signal of another mux value
            if v is None:
                continue
            if not (lo <= v <= hi) or (bad and v in bad):
                if invalid is _EMPTY:
                    invalid = set()
                invalid.add(name)
        if invalid:
            invalid = frozenset(invalid)
            for name in invalid:
                del sig[name]
                self.range_by_signal[name] += 1
            self._count(st, "range", len(invalid))
            kind = kind or "range"
        st.last_t = t
        st.timed_out = False
        self._ok += 1
        st.ok += 1
        return RxResult(True, st.name, sig, invalid, kind, t)

    def _alive(self, st: _State, c: int, t: float) -> str | None:
        """Alive-counter check of an accepted-so-far frame: None (in sequence), "counter_skipped"
        (accepted, lost frames counted) or the kind to reject it with."""
        last = st.last_counter
        silent = st.timed_out or (st.timeout is not None and t - st.last_t > st.timeout
                                  and self._silent_before(st, t))
        kind = None
        if last is not None:
            delta = (c - last) % st.counter_mod
            if delta == 0:  # never new data, not even after a timeout (a frozen sender stays stuck)
                st.same_count += 1
                return "counter_stuck" if st.same_count >= self.stuck_after else "counter_repeated"
            if delta != 1 and not silent:
                if delta > st.max_delta:
                    st.last_counter = c
                    st.same_count = 1
                    return "counter_sequence"
                kind = "counter_skipped"
                self._count(st, kind)
                self._count(st, "frames_lost", delta - 1)
        st.last_counter = c
        st.same_count = 1
        return kind

    def _count(self, st: _State, kind: str, n: int = 1) -> None:
        self._counts[kind] += n
        st.counts[kind] += n

    def _reject(self, st: _State, kind: str, t: float) -> RxResult:
        self._count(st, kind)
        return RxResult(False, st.spec.name, {}, _EMPTY, kind, t)

    def _silent_before(self, st: _State, t: float) -> bool:
        """True when the message was timed out before the frame at `t` (counter then only resyncs).

        Evaluated from the frame's own timestamp too, so the result does not depend on how often the caller
        polls `timed_out(now)` (live and replay count the same).
        """
        if st.timed_out:
            return True
        if st.timeout is not None and st.last_t is not None and t - st.last_t > st.timeout:
            st.timed_out = True
            self._count(st, "timeout")
            return True
        return False

    def restart_time(self) -> None:
        """The caller's time base restarted (a confirmed discontinuity): every message is timed out as
        before its first frame (no timeout counted) and its counter only resynchronises at its next frame."""
        for st in self._states.values():
            st.last_t = None
            st.timed_out = True

    def timed_out(self, now: float) -> set[str]:
        """Messages whose last accepted frame is older than their timeout at `now` (or never received)."""
        out = set()
        for st in self._states.values():
            if st.last_t is None:
                out.add(st.spec.name)
                continue
            if st.timeout is not None and now - st.last_t > st.timeout:
                if not st.timed_out:
                    st.timed_out = True
                    self._count(st, "timeout")
                out.add(st.spec.name)
        return out

    def last_seen(self, message: str) -> float | None:
        for st in self._states.values():
            if st.spec.name == message:
                return st.last_t
        raise KeyError(message)
