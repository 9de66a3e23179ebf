"""Input stage of the pipeline: receive checks (rxcheck) + signal map -> canonical measurements.

Pure, deterministic, counted. Glue between `estimator.service.rxcheck.RxChecker` (DLC/CRC/counter/
range/timeout) and `estimator.service.signal_map` (DBC signal -> canonical measurement in SI), shaped
for the Pipeline:

    stage.is_input(arbitration_id) -> bool
    stage.on_frame(arbitration_id, data, t) -> [(measurement, value | None)] | None (rejected)
    stage.timeouts(now) -> (InputTimeoutMask, [measurements that just timed out])
"""
from __future__ import annotations

from estimator.service.rxcheck import RxChecker

# InputTimeoutMask bit per message (DBC comment of EstimatorStatus.InputTimeoutMask); messages of a
# foreign DBC get the next free bits in signal-map order.
MASK_BITS = {"EngineData": 0, "TransmissionSpeeds": 1, "TransmissionOutput": 2, "WheelSpeeds": 3,
             "ChassisData": 4}
# without these the observers cannot run (paper: engine, turbine, output-shaft and wheel speeds)
REQUIRED = frozenset({"omega_e", "omega_t", "omega_out", "v_w_fl", "v_w_fr", "v_w_rl", "v_w_rr"})


class InputStage:
    def __init__(self, codec, smap, *, no_e2e: bool = False, timeout_factor: float = 3.0):
        """`smap`: a `signal_map.SignalMap` whose messages exist in `codec`'s DBC (check_signal_map)."""
        self.codec = codec
        self.smap = smap.compile(codec)
        msgs = smap.messages
        timeouts = {m: timeout_factor * ct for m, ct in smap.cycle_times.items() if m in msgs}
        self.rx = RxChecker(codec, msgs, no_e2e=no_e2e, timeout_factor=timeout_factor, timeouts=timeouts,
                            counters=smap.counters)   # a production DBC's own alive counters (signal map)
        self._name_by_id = {codec.message(m).frame_id: m for m in msgs}
        self.input_ids = frozenset(self._name_by_id)
        self.extended = {i: codec.message(m).is_extended for i, m in self._name_by_id.items()}
        # message -> {signal: measurement}, for marking out-of-range signals invalid
        self._meas: dict[str, dict[str, str]] = {m: {} for m in msgs}
        for mp in smap.mappings.values():
            self._meas[mp.message][mp.signal] = mp.measurement
        self.bits: dict[str, int] = {}
        free = iter(b for b in range(8) if b not in MASK_BITS.values())
        for m in msgs:
            self.bits[m] = MASK_BITS[m] if m in MASK_BITS else next(free, 7)
        self.required_mask = 0
        for mp in smap.mappings.values():
            if mp.required or mp.measurement in REQUIRED:
                self.required_mask |= 1 << self.bits[mp.message]
        self._timed_out: set[str] = set(msgs)
        self.last_error = ""

    @classmethod
    def from_config(cls, config, codec) -> "InputStage":
        from estimator.service.signal_map import load_signal_map

        smap = load_signal_map(config.files.signal_map or None)
        return cls(codec, smap, no_e2e=not config.estimator.e2e, timeout_factor=config.timeouts.factor)

    # ----------------------------------------------------------------------------------------------
    def is_input(self, arbitration_id: int) -> bool:
        return arbitration_id in self.input_ids

    def on_frame(self, arbitration_id: int, data: bytes, t: float):
        """[(measurement, SI value or None = invalid)] of an accepted frame, None if rejected."""
        res = self.rx.check_raw(t, arbitration_id, data)
        if not res.ok:
            self.last_error = f"{res.message or hex(arbitration_id)}: {res.error_kind}"
            return None
        out = self.smap.apply(res.message, res.signals)
        if res.invalid_signals:
            self.last_error = f"{res.message}: {res.error_kind} ({', '.join(sorted(res.invalid_signals))})"
            meas = self._meas[res.message]
            out.extend((meas[s], None) for s in res.invalid_signals if s in meas)
        self._timed_out.discard(res.message)
        return out

    def timeouts(self, now: float) -> tuple[int, list[str]]:
        """(InputTimeoutMask, measurements of the messages that timed out since the last call)."""
        timed = self.rx.timed_out(now)
        mask = 0
        for m in timed:
            mask |= 1 << self.bits[m]
        newly = timed - self._timed_out
        self._timed_out = set(timed)
        invalid = [meas for m in sorted(newly) for meas in self._meas[m].values()]
        return mask, invalid

    def restart_time(self) -> None:
        """A new time base: every message timed out as at start (RxChecker.restart_time)."""
        self.rx.restart_time()
        self._timed_out = set(self.rx.messages)

    @property
    def e2e_errors(self) -> int:
        return self.rx.e2e_errors

    def error_counts(self) -> dict[str, int]:
        skip = {"frames", "ok", "ignored"}
        return {k: v for k, v in self.rx.counts.items() if k not in skip and v}
