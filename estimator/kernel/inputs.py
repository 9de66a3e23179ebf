"""Input stage: receive checks (checks.py) + the signal map -> canonical measurement samples. Pure,
deterministic, counted.

    stage = InputStage(codec, smap, no_e2e=False, timeout_factor=3.0)
    n = stage.take(arbitration_id, data, length, t)   # kernel: -1 rejected, else n samples in
                                                      # sample_meas/sample_val/sample_ok[0:n]
    stage.on_frame(arbitration_id, data, t)           # Python: [(measurement, SI value | None)] | None
    stage.timeouts(now) -> (InputTimeoutMask, [measurements whose message just timed out])

A sample with ok = False marks its measurement invalid (a signal out of range, a not-available pattern of
the DBC's value table or the signal map, or a value the plausibility checks reject: plausibility.py).
Samples of one frame come in the signal map's order, the invalid ones last. Remote and error frames on an
input ID carry no data: `not_data` counts them (``remote`` / ``error_frame``), never as a DLC error.
"""
from __future__ import annotations

import math

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import K_COUNTER_SKIPPED, K_OK, K_RANGE, MAX_SAMPLES, N_KINDS
from dbc.layout import MessageLayout

if not cython.compiled:                # compiled: cimported C functions (inputs.pxd)
    from math import fabs

    round_half_even = round            # the builtin round() of a float is dbc.layout.round_half_even, in C
from estimator.kernel.checks import MessageCheck
from estimator.kernel.contract import E2E_KINDS, KIND_NAMES, MEASUREMENT_INDEX, MEASUREMENT_NAMES
from estimator.kernel.plausibility import Plausibility

# InputTimeoutMask bit per message (DBC comment of EstimatorStatus.InputTimeoutMask); messages of a
# foreign DBC get the next free bits in signal-map order.
MASK_BITS = {"EngineData": 0, "TransmissionSpeeds": 1, "TransmissionOutput": 2, "WheelSpeeds": 3,
             "ChassisData": 4}
# without these the observers cannot run (paper: engine, turbine, output-shaft and wheel speeds)
REQUIRED = frozenset({"omega_e", "omega_t", "omega_out", "v_w_fl", "v_w_fr", "v_w_rl", "v_w_rr"})
INTEGER_MEASUREMENTS = frozenset({"gear_actual", "gear_target"})
assert tuple(KIND_NAMES.index(k) for k in E2E_KINDS) == tuple(range(4, 10))   # checks.MessageCheck.e2e


class MapEntry:
    """One mapped measurement: SI = factor * DBC value + offset (integers rounded, optionally remapped)."""

    def __init__(self, signal, meas: int, factor: float, offset: float, is_int: bool, invalid, remap):
        self.signal = signal                    # dbc.layout.SignalLayout
        self.meas = meas
        self.factor = factor
        self.offset = offset
        self.is_int = is_int
        self.invalid = tuple(invalid)           # DBC values (rounded to 1e-6) meaning "no valid value"
        self.remap = dict(remap) if remap else None


def _maybe_invalid(v: float, invalid: tuple) -> bool:
    """False only where round(v, 6) cannot be one of `invalid` (so that round() runs only near them).

    round(v, 6) == w implies |v - w| <= 5e-7 + ulp(w) / 2 (v to 6 decimals, then to the nearest double):
    inside 1e-6 + 1e-12 |w|. An infinite w matches only v == w; a NaN never matches (as `in` with a new
    float: never the same object). (round(v, 6) goes through a decimal conversion: ~6x this in plain Python.)"""
    for w in invalid:
        if v == w or fabs(v - w) <= 1e-6 + 1e-12 * fabs(w):
            return True
    return False


class InputMessage:
    """An input message: its receive checks, its mapped measurements, its timeout-mask bit."""

    def __init__(self, check: MessageCheck, entries: list, bit: int):
        self.check = check
        self.name = check.name
        self.frame_id = check.layout.frame_id
        self.extended = check.layout.extended
        self.entries = entries
        self.bit = bit
        self.was_timed_out = True


class InputStage:
    def __init__(self, codec, smap, *, no_e2e: bool = False, timeout_factor: float = 3.0,
                 max_delta: int | None = None, calibration=None):
        """`smap`: a `signal_map.SignalMap` whose messages exist in `codec`'s DBC (check_signal_map);
        `max_delta`: the largest counter gap accepted as lost frames (default ceil(timeout_factor), >= 2);
        `calibration`: the thresholds and car data of the plausibility checks (None: only the
        not-available patterns are checked)."""
        if timeout_factor <= 0:
            raise ValueError(f"timeout_factor must be > 0, got {timeout_factor}")
        if max_delta is None:
            max_delta = max(2, math.ceil(timeout_factor))
        if not 1 <= max_delta <= 15:
            raise ValueError(f"max_delta must be in 1..15, got {max_delta}")
        self.smap = smap
        self.no_e2e = no_e2e
        msgs = smap.messages
        extra = sorted(set(smap.counters) - set(msgs))
        if extra:
            raise ValueError(f"counters given for unchecked message(s): {', '.join(extra)}")
        free = iter(b for b in range(8) if b not in MASK_BITS.values())
        self.messages = []
        self.by_id = {}
        self.required_mask = 0
        for name in msgs:
            spec = codec.message(name)
            lay = MessageLayout(spec)
            to = smap.cycle_times.get(name)
            to = timeout_factor * to if to is not None else (timeout_factor * spec.cycle_time if spec.cycle_time
                                                             else -1.0)
            check = MessageCheck(lay, to, not no_e2e, smap.counters.get(name), max_delta)
            by_sig = {s.name: s for s in lay.signals}
            entries = []
            for mp in smap.mappings.values():
                if mp.message == name:
                    entries.append(MapEntry(by_sig[mp.signal], MEASUREMENT_INDEX[mp.measurement], mp.factor,
                                            mp.offset, mp.measurement in INTEGER_MEASUREMENTS, mp.invalid,
                                            mp.values))
            bit = MASK_BITS[name] if name in MASK_BITS else next(free, 7)
            m = InputMessage(check, entries, bit)
            for mp in smap.mappings.values():
                if mp.message == name and (mp.required or mp.measurement in REQUIRED):
                    self.required_mask |= 1 << bit
            self.messages.append(m)
            self.by_id[spec.frame_id] = m
        mapped = sorted({e.meas for m in self.messages for e in m.entries})
        stale = calibration.validity.timeout if calibration is not None else 0.1
        self.plaus = Plausibility(calibration, mapped, stale)
        self.input_ids = frozenset(self.by_id)
        if cython.compiled:                 # 11-bit IDs -> 1 + index in messages (0: not an input)
            for j in range(2048):
                self.slot[j] = 0
            for j in range(len(self.messages)):
                fid = self.messages[j].frame_id
                if 0 <= fid < 2048:
                    self.slot[fid] = j + 1
        self.extended = {i: m.extended for i, m in self.by_id.items()}
        self.bits = {m.name: m.bit for m in self.messages}
        self.timeout_order = sorted(self.messages, key=lambda m: m.name)
        self.frames = 0
        self.last_error = ""
        self.last_kind = K_OK       # the verdict on the last frame taken (K_OK, K_RANGE, ... a reject kind)
        self.n_samples = 0
        self.n_invalid = 0
        if not cython.compiled:
            self.sample_meas = [0] * MAX_SAMPLES
            self.sample_val = [0.0] * MAX_SAMPLES
            self.sample_ok = [False] * MAX_SAMPLES
            self.invalid_meas = [0] * MAX_SAMPLES
            self.pend = [0] * MAX_SAMPLES

    @classmethod
    def from_config(cls, config, codec, smap=None, calibration=None) -> "InputStage":
        if smap is None:
            from estimator.service.signal_map import load_signal_map

            smap = load_signal_map(config.files.signal_map or None)
        return cls(codec, smap, no_e2e=not config.estimator.e2e, timeout_factor=config.timeouts.factor,
                   calibration=calibration)

    # ------------------------------------------------------------------------------------ frames
    def is_input(self, arbitration_id: int) -> bool:
        return arbitration_id in self.by_id

    def message_of(self, arbitration_id: int):
        """The input message of this ID, or None (its 11/29-bit kind unchecked: InputMessage.extended).
        Compiled, an 11-bit ID is a C table look-up (no int object, no dict)."""
        if cython.compiled:
            if 0 <= arbitration_id < 2048:
                j = self.slot[arbitration_id]
                return self.messages[j - 1] if j else None
        return self.by_id.get(arbitration_id)

    def take(self, m: InputMessage, data, n: int, t: float) -> int:
        """Check and map one frame of input message `m`: -1 if rejected, else the number of samples
        written to sample_meas / sample_val / sample_ok (plausible ones first, then the invalid ones)."""
        self.frames += 1
        chk = m.check
        kind = chk.check(t, data, n)
        self.last_kind = kind
        if kind != K_OK and kind != K_COUNTER_SKIPPED:
            self.last_error = f"{m.name}: {KIND_NAMES[kind]}"
            return -1
        bad = chk.range_check()
        plaus = self.plaus
        k = 0
        n_pend = 0
        for e in m.entries:
            s = e.signal
            if not s.present:
                if bad and s in chk.bad:        # out of range, or a DBC not-available pattern
                    if s.invalid and s.value in s.invalid:
                        plaus.not_available(e.meas, t)
                    self.pend[n_pend] = e.meas
                    n_pend += 1
                continue
            v = s.value
            if e.invalid and _maybe_invalid(v, e.invalid) and round(v, 6) in e.invalid:
                # the signal map's not-available values (round() only near one of them)
                plaus.not_available(e.meas, t)
                self.pend[n_pend] = e.meas
                n_pend += 1
                continue
            if e.is_int:
                iv = round_half_even(e.factor * v + e.offset)
                if e.remap is not None:
                    iv = e.remap.get(iv, iv)
                x = iv
            else:
                x = e.factor * v + e.offset
            if plaus.sample(e.meas, t, x) >= 0:             # rate, frozen or inconsistent
                self.pend[n_pend] = e.meas
                n_pend += 1
                continue
            self.sample_val[k] = x
            self.sample_meas[k] = e.meas
            self.sample_ok[k] = True
            k += 1
        nx = plaus.cross(t)                 # measurements (of any message) that turned inconsistent
        for j in range(nx):
            if n_pend < MAX_SAMPLES:
                self.pend[n_pend] = plaus.newly[j]
                n_pend += 1
        if bad:
            if kind == K_OK:
                self.last_kind = K_RANGE
            self.last_error = (f"{m.name}: {KIND_NAMES[kind] if kind != K_OK else 'range'} "
                               f"({', '.join(sorted(s.name for s in chk.bad))})")
        for j in range(n_pend):
            if k < MAX_SAMPLES:
                self.sample_meas[k] = self.pend[j]
                self.sample_val[k] = 0.0
                self.sample_ok[k] = False
                k += 1
        m.was_timed_out = False
        return k

    def not_data(self, m: InputMessage, kind: int) -> None:
        """A remote or error frame on input message `m`'s ID (K_REMOTE / K_ERROR_FRAME): counted, no data."""
        self.frames += 1
        m.check.not_data(kind)
        self.last_kind = kind
        self.last_error = f"{m.name}: {KIND_NAMES[kind]}"

    @property
    def last_verdict(self) -> str:
        """The kind of the last frame taken: "ok", "counter_skipped", "range" (accepted) or a reject kind."""
        return KIND_NAMES[self.last_kind]

    def on_frame(self, arbitration_id: int, data, t: float):
        """[(measurement, SI value or None = invalid)] of an accepted frame, None if rejected (Python)."""
        m = self.by_id.get(arbitration_id)
        if m is None:
            return None
        data = bytes(data)
        n = self.take(m, data, len(data), t)
        if n < 0:
            return None
        return [(MEASUREMENT_NAMES[self.sample_meas[j]], self.sample_val[j] if self.sample_ok[j] else None)
                for j in range(n)]

    # ---------------------------------------------------------------------------------- timeouts
    def poll_timeouts(self, now: float) -> int:
        """InputTimeoutMask at `now`; the measurements of the messages that timed out since the last
        call go to invalid_meas[0:n_invalid] (messages by name, measurements in map order)."""
        mask = 0
        k = 0
        for m in self.timeout_order:
            timed = m.check.poll_timeout(now)
            if timed:
                mask |= 1 << m.bit
                if not m.was_timed_out:
                    for e in m.entries:
                        self.invalid_meas[k] = e.meas
                        k += 1
            m.was_timed_out = timed
        self.n_invalid = k
        return mask

    def timeouts(self, now: float) -> tuple[int, list[str]]:
        """(InputTimeoutMask, measurements of the messages that timed out since the last call)."""
        mask = self.poll_timeouts(now)
        return mask, [MEASUREMENT_NAMES[self.invalid_meas[j]] for j in range(self.n_invalid)]

    def note_lost(self, n: int, arbitration_id: int | None = None) -> None:
        """The receiver lost `n` frames of `arbitration_id` (None: of unknown messages, e.g. a kernel socket
        overflow) before the next it hands over: their counter gaps are ours (MessageCheck.note_lost)."""
        if arbitration_id is None:
            for m in self.messages:
                m.check.note_lost(n, True)
        elif arbitration_id in self.by_id:
            self.by_id[arbitration_id].check.note_lost(n, False)

    def restart_time(self) -> None:
        """A new time base: every message timed out as at start (checks.MessageCheck.restart_time)."""
        for m in self.messages:
            m.check.restart_time()
            m.was_timed_out = True
        self.plaus.restart()

    # ------------------------------------------------------------------------------------ counts
    @property
    def e2e_errors(self) -> int:
        return self.e2e_total()

    def e2e_total(self) -> int:
        """dlc + crc + counter_* over all input messages (the status frame's E2EErrorCount)."""
        n = 0
        for m in self.messages:
            n += m.check.e2e
        return n

    def counts(self) -> dict[str, int]:
        """Counts of every kind over all input messages (+ frames: every input-ID frame checked)."""
        out = {"frames": self.frames}
        for k, name in enumerate(KIND_NAMES):
            out[name] = sum(m.check.count(k) for m in self.messages)
        out.update(self.plaus.totals())
        return out

    def counts_by_message(self) -> dict[str, dict[str, int]]:
        return {m.name: {name: m.check.count(k) for k, name in enumerate(KIND_NAMES) if m.check.count(k)}
                for m in self.messages}

    def range_by_signal(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for m in self.messages:
            for name, n in m.check.range_by_signal.items():
                out[name] = out.get(name, 0) + n
        return out

    def implausible_mask(self) -> int:
        """Bit per input message (InputTimeoutMask's bits) with a measurement implausible now."""
        mask = 0
        for m in self.messages:
            for e in m.entries:
                if self.plaus.implausible(e.meas):
                    mask |= 1 << m.bit
                    break
        return mask

    def plausibility_counts(self) -> dict:
        """Onsets per kind, per measurement and per cross check (plausibility.py)."""
        return {"total": self.plaus.totals(), "by_measurement": self.plaus.by_measurement(),
                "by_check": self.plaus.by_check()}

    def error_counts(self) -> dict[str, int]:
        skip = {"frames", "ok", "ignored"}
        return {k: v for k, v in self.counts().items() if k not in skip and v}

    def timeout_of(self, message: str) -> float | None:
        for m in self.messages:
            if m.name == message:
                return None if m.check.timeout < 0 else m.check.timeout
        raise KeyError(message)
