"""The one stepping path of the service: CAN frames + "now" in, CAN frames out. Pure, deterministic.

    p = Pipeline(config, calibration, codec, variant)
    out = p.on_frame(msg)     # rx checks -> signal map -> core.update -> core.advance -> frames
    out = p.on_tick(now)      # timeouts, silence, status, periodic estimates up to `now`

Used unchanged by the live daemon and by replay, so both give the same frames for the same input.

Time (all in the *input time base*, i.e. the frames' own timestamps; docs/service.md "Time"):
- Every timestamp is quantised to whole microseconds on entry (what a candump log keeps), so a
  recording replays to the same floats.
- Event time is non-decreasing: a frame stamped before the last processed instant (a *late* frame,
  counted in `stats["late_frames"]`) is taken at that instant; `frame_time` tells the shell which
  stamp was used, so the recording stores exactly what the pipeline saw.
- Periodic work (timeouts, silence, estimate frames in period mode, status) runs on a fixed grid
  k * tx.period of input time. The grid instants up to a frame's time are processed *before* that
  frame; `on_tick(now)` processes the instants <= now. The output therefore depends only on the
  sequence of (effective) frame timestamps + contents and on how far the last tick reached, never on
  when the shell happened to call `on_tick` -> replaying a recording reproduces the frames bit for bit.
- Output frames are stamped with the grid instant (ticks) or the frame time (every_input mode).
- Before the first input frame there is no time base: nothing is sent (a sleeping bus stays asleep).
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any, Callable

import can

from estimator.service.inputs import InputStage

STATE_INIT, STATE_OK, STATE_DEGRADED, STATE_FAULT, STATE_SILENT = range(5)
STATE_NAMES = ("init", "ok", "degraded", "fault", "silent")
VARIANT_CODES = {"paper": 0, "improved": 1, "kalman": 2}

CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG = "ClutchTorqueEst", "OutputTorqueEst", "EstimatorStatus"


def file_hash8(path: str | Path) -> int:
    """First byte of the SHA-256 of a file (DbcHash / CalibrationHash)."""
    return hashlib.sha256(Path(path).read_bytes()).digest()[0]


def _make_core(calibration, variant: str, dt: float):
    from estimator.core import EstimatorCore

    return EstimatorCore(calibration, variant=variant, dt=dt)


class Pipeline:
    def __init__(self, config, calibration, codec, variant: str | None = None, *,
                 inputs: InputStage | None = None, dbc_hash: int | None = None,
                 core_factory: Callable[..., Any] | None = None, out_codec=None,
                 timer: Callable[[], int] | None = None):
        """`codec`: the input DBC's codec; `out_codec`: our output messages' (default: `codec` if its
        DBC has them, else the packaged DBC / config files.output_dbc). `timer`: an ns clock the shell
        may inject to measure observer step time for metrics (never read otherwise: the pipeline itself
        sees no clock)."""
        self.config = config
        self.calibration = calibration
        self.codec = codec
        if out_codec is None:
            if CLUTCH_MSG in codec and not config.files.output_dbc:
                out_codec = codec
            else:
                from dbc.codec import Codec

                out_codec = Codec(config.files.output_dbc or None)
        self.out_codec = out_codec
        self.variant = variant or config.estimator.variant
        if self.variant not in VARIANT_CODES:
            raise ValueError(f"unknown variant {self.variant!r} (paper, improved, kalman)")
        self._core_factory = core_factory or _make_core
        self.inputs = inputs if inputs is not None else InputStage.from_config(config, codec)
        tx = config.tx
        self.tx_ids = {CLUTCH_MSG: tx.clutch_id, OUTPUT_MSG: tx.output_id, STATUS_MSG: tx.status_id}
        self._own_ids = frozenset(self.tx_ids.values())
        self.every_input = tx.mode == "every_input"
        self.period_us = round(tx.period * 1e6)
        self.status_every = round(tx.status_period * 1e6) // self.period_us
        self.silence_us = round(config.timeouts.silence * 1e6)
        self.dbc_hash = dbc_hash if dbc_hash is not None else getattr(codec, "dbc_hash8", None)
        if self.dbc_hash is None:
            self.dbc_hash = self._dbc_hash(config)
        self.cal_hash = int(getattr(calibration, "hash", "00")[:2] or "0", 16)
        self.stats: dict[str, int] = {
            "frames_rx": 0, "frames_input": 0, "frames_rejected": 0, "frames_ignored": 0,
            "frames_own": 0, "late_frames": 0, "frames_tx": 0, "estimates": 0, "steps": 0,
            "resumes": 0, "resets": 0, "time_outliers": 0, "time_jumps": 0,
        }
        self.horizon_us = round(config.timeouts.horizon * 1e6)
        self._held: tuple[can.Message, int] | None = None   # a frame beyond the horizon, until the next
        self._t_end_us: int | None = None  # latest stamp seen within the horizon (incl. our own frames)
        self._base_start_us: int | None = None  # first input frame of the current time base
        self._covered_us = 0                     # input time covered by earlier time bases
        self.step_time_ns = 0          # time spent in core.advance, if the shell gave a timer (metrics)
        self._timer = timer
        self.core = self._core_factory(calibration, self.variant, config.estimator.dt)
        self.last_estimate = None
        self.ever_valid = False
        self.state = STATE_INIT
        self.silent = False
        self.timeout_mask = 0
        self._last_us: int | None = None   # last processed event instant (frame or grid)
        self._next_k: int | None = None    # next grid index to process
        self._last_input_us: int | None = None
        self._counters = {CLUTCH_MSG: 0, OUTPUT_MSG: 0, STATUS_MSG: 0}
        self._sent_step: int | None = None
        self._e2e_at_status = 0            # E2EErrorCount at the previous status frame
        self.frame_time: float | None = None

    # ----------------------------------------------------------------------------------- setup
    @staticmethod
    def _dbc_hash(config) -> int:
        import dbc

        return file_hash8(config.files.dbc or dbc.DBC_PATH)

    def reset_observers(self) -> None:
        """Fresh observer state (after silence, or a calibration change); re-converges, invalid meanwhile."""
        self.core = self._core_factory(self.calibration, self.variant, self.config.estimator.dt)
        self.last_estimate = None
        self.ever_valid = False
        self._sent_step = None
        self.stats["resets"] += 1

    # ------------------------------------------------------------------------------ public API
    @property
    def transmitting(self) -> bool:
        return self._last_us is not None and not self.silent

    def on_frame(self, msg: can.Message) -> list[can.Message]:
        """One received frame. Returns the frames to send (grid instants up to it, then its own).

        Period mode hands the frame's measurements to the core and advances it only at the grid
        instants (the core's result does not depend on how advance calls are split); every_input mode
        advances on every input frame."""
        stats = self.stats
        stats["frames_rx"] += 1
        t_us = round(msg.timestamp * 1e6)
        if msg.arbitration_id in self._own_ids:
            # our own estimates (a recording's ` T` lines, a twin on the bus): never inputs, and they
            # do not move the time base (live, the daemon never receives its own frames)
            stats["frames_own"] += 1
            self._note_end(t_us)
            return []
        last = self._last_us
        if last is not None and abs(t_us - last) > self.horizon_us:
            return self._discontinuity(msg, t_us)
        if self._held is not None:      # back within the horizon: the held frame was an outlier
            self._held = None
            stats["time_outliers"] += 1
        return self._take(msg, t_us)

    def finish(self) -> list[can.Message]:
        """End of the input (replay): tick to the end of the time base (the latest stamp seen within the
        horizon, our own frames' included, as the live daemon's last tick); a held frame was an outlier."""
        if self._held is not None:
            self._held = None
            self.stats["time_outliers"] += 1
        end = self.end_time
        return [] if end is None else self.on_tick(end)

    @property
    def end_time(self) -> float | None:
        """Latest stamp (s) of a frame within the horizon of the time base (None before the first input)."""
        if self._last_us is None:
            return None
        return max(self._last_us, self._t_end_us or self._last_us) / 1e6

    @property
    def covered(self) -> float:
        """Seconds of input time covered by the time base(s) so far (a discontinuity starts a new one)."""
        cur = 0 if self._base_start_us is None else round(self.end_time * 1e6) - self._base_start_us
        return (self._covered_us + cur) / 1e6

    def _note_end(self, t_us: int) -> None:
        last = self._last_us
        if last is not None and abs(t_us - last) <= self.horizon_us and \
                (self._t_end_us is None or t_us > self._t_end_us):
            self._t_end_us = t_us

    def _discontinuity(self, msg: can.Message, t_us: int) -> list[can.Message]:
        """A frame beyond the horizon of the time base (docs/service.md, "Time discontinuities"). It is held;
        the next frame decides: back near the time base -> the held one was an outlier (dropped, counted);
        near the held one -> the time base restarts there (counted): the old one is finished as the live
        daemon would have (its grid up to silence), then both frames are taken on the new one."""
        self.frame_time = t_us / 1e6
        held = self._held
        if held is not None and abs(t_us - held[1]) <= self.horizon_us:
            self._held = None
            out = self._restart_time_base()
            out += self._take(*held)
            out += self._take(msg, t_us)
            return out
        if held is not None:
            self.stats["time_outliers"] += 1
        self._held = (msg, t_us)
        return []

    def _restart_time_base(self) -> list[can.Message]:
        out = []
        self._covered_us += round(self.end_time * 1e6) - self._base_start_us    # (before finishing it)
        if self._last_input_us is not None and not self.silent:
            out = self._run_grid(self._last_input_us + self.silence_us + self.period_us)
        self.stats["time_jumps"] += 1
        self._base_start_us = None
        self._last_us = self._next_k = self._last_input_us = self._t_end_us = None
        self.inputs.restart_time()
        if not self.silent:         # (a resume resets them otherwise)
            self.reset_observers()
        return out

    def _take(self, msg: can.Message, t_us: int) -> list[can.Message]:
        """A frame on the time base (within the horizon): grid instants up to it, then the frame."""
        stats = self.stats
        aid = msg.arbitration_id
        last = self._last_us
        if last is not None:
            if t_us < last:
                stats["late_frames"] += 1
                t_us = last
            out = self._run_grid(t_us) if self._next_k * self.period_us <= t_us else []
            self._last_us = t_us
        else:
            out = []
        t = t_us / 1e6
        self.frame_time = t
        if last is not None and (self._t_end_us is None or t_us > self._t_end_us):
            self._t_end_us = t_us
        if aid not in self.inputs.input_ids or msg.is_extended_id != self.inputs.extended[aid]:
            stats["frames_ignored"] += 1     # not ours (11/29-bit IDs are different frames)
            return out
        meas = self.inputs.on_frame(aid, bytes(msg.data), t)
        if meas is None:
            stats["frames_rejected"] += 1
            return out
        stats["frames_input"] += 1
        if last is None:                # the input time base starts with the first input frame
            self._base_start_us = t_us
            self._last_us = t_us
            self._next_k = t_us // self.period_us + 1
        self._last_input_us = t_us
        if self.silent:
            self.silent = False
            stats["resumes"] += 1
            self.reset_observers()
        core = self.core
        for name, value in meas:
            if value is None:
                self._advance(t)        # apply the pending samples before invalidating (order kept)
                core.mark_invalid(name)
            else:
                core.update(name, t, value)
        if self.every_input and self._advance(t):
            self._update_state(t_us)
            out.extend(self._estimate_frames(t))
        return out

    def on_tick(self, now: float) -> list[can.Message]:
        """Process the grid instants <= now (input time base). Nothing before the first input frame.

        The live shell passes now - tick_margin so that a frame still queued in the socket (stamped
        earlier than now) is normally not overtaken by a grid instant (it would count as late)."""
        if self._last_us is None:
            return []
        return self._run_grid(round(now * 1e6))

    def next_deadline(self) -> float | None:
        """Input-time instant of the next grid instant (where on_tick has work), or None."""
        if self._next_k is None:
            return None
        return self._next_k * self.period_us / 1e6

    def status_text(self) -> str:
        s = self.stats
        return (f"state={STATE_NAMES[self.state]} rx={s['frames_rx']} tx={s['frames_tx']} "
                f"rejected={s['frames_rejected']} e2e={self.inputs.e2e_errors} "
                f"timeouts=0x{self.timeout_mask:02X}")

    # ------------------------------------------------------------------------------- internals
    def _advance(self, t: float) -> bool:
        timer = self._timer
        if timer is None:
            ests = self.core.advance(t)
        else:
            t0 = timer()
            ests = self.core.advance(t)
            self.step_time_ns += timer() - t0
        if not ests:
            return False
        self.stats["steps"] += len(ests)
        self.last_estimate = ests[-1]
        if self.last_estimate.valid:
            self.ever_valid = True
        return True

    def _run_grid(self, until_us: int) -> list[can.Message]:
        out: list[can.Message] = []
        if self._next_k is None:
            return out
        while self._next_k * self.period_us <= until_us:
            if self.silent:         # nothing happens at a silent instant: skip to the last one
                k_last = until_us // self.period_us
                self._next_k = k_last + 1
                self._last_us = k_last * self.period_us
                break
            k = self._next_k
            self._next_k += 1
            self._tick(k, out)
            self._last_us = k * self.period_us
        return out

    def _tick(self, k: int, out: list[can.Message]) -> None:
        g_us = k * self.period_us
        g = g_us / 1e6
        if self.silent:
            return
        mask, invalid = self.inputs.timeouts(g)
        self.timeout_mask = mask
        if invalid:
            self._advance(self._last_us / 1e6)    # steps up to the last event see the samples as valid
            for name in invalid:
                self.core.mark_invalid(name)
        if self._last_input_us is None or g_us - self._last_input_us >= self.silence_us:
            # every input silent for `silence`: one last status (state silent), then quiet
            self.silent = True
            self.state = STATE_SILENT
            out.append(self._status_frame(g))
            return
        self._advance(g)
        self._update_state(g_us)
        if not self.every_input:
            out.extend(self._estimate_frames(g))
        elif mask and self.last_estimate is not None and self._sent_step is not None:
            # every_input mode: inputs missing -> keep telling the bus "invalid" each period
            out.extend(self._estimate_frames(g, force=True))
        if k % self.status_every == 0:
            out.append(self._status_frame(g))

    def _update_state(self, t_us: int) -> None:
        est = self.last_estimate
        if est is None or (not self.ever_valid and not self.timeout_mask):
            self.state = STATE_INIT
        elif not self._valid(est):
            self.state = STATE_FAULT
        elif self.timeout_mask or self.inputs.e2e_errors != self._e2e_at_status:
            self.state = STATE_DEGRADED
        else:
            self.state = STATE_OK

    def _valid(self, est) -> bool:
        return bool(est.valid) and not (self.timeout_mask & self.inputs.required_mask)

    def _frame(self, name: str, signals: dict, t: float) -> can.Message:
        c = self._counters[name]
        self._counters[name] = (c + 1) & 0x0F
        data = self.out_codec.encode(name, signals, c)
        self.stats["frames_tx"] += 1
        return can.Message(timestamp=t, arbitration_id=self.tx_ids[name], data=data,
                           is_extended_id=self.tx_ids[name] > 0x7FF, is_rx=False)

    def _estimate_frames(self, t: float, force: bool = False) -> list[can.Message]:
        est = self.last_estimate
        if est is None:
            return []
        if self.every_input and not force and est.step == self._sent_step:
            return []
        self._sent_step = est.step
        self.stats["estimates"] += 1
        vals = (est.T_c, est.T_c1, est.T_c2, est.T_o, est.T_L)
        finite = all(map(math.isfinite, vals))
        valid = 1 if finite and self._valid(est) else 0
        if not finite:          # never put NaN/inf on the bus: zeros, marked invalid
            vals = tuple(v if math.isfinite(v) else 0.0 for v in vals)
        step = est.step & 0xFF
        # out-of-range values saturate at the DBC limits in the codec (counted in codec.saturations)
        return [
            self._frame(CLUTCH_MSG, {
                "EstimateValid": valid, "ClutchEstStep": step, "ClutchTorqueLumpedEst": vals[0],
                "Clutch1TorqueEst": vals[1], "Clutch2TorqueEst": vals[2]}, t),
            self._frame(OUTPUT_MSG, {
                "OutputEstValid": valid, "OutputEstStep": step, "OutputShaftTorqueEst": vals[3],
                "LoadTorqueEst": vals[4]}, t),
        ]

    def _status_frame(self, t: float) -> can.Message:
        self._e2e_at_status = self.inputs.e2e_errors
        return self._frame(STATUS_MSG, {
            "EstimatorState": self.state, "EstimatorVariant": VARIANT_CODES[self.variant],
            "InputTimeoutMask": self.timeout_mask & 0xFF,
            "E2EErrorCount": min(self.inputs.e2e_errors, 65535),
            "DbcHash": self.dbc_hash, "CalibrationHash": self.cal_hash}, t)
