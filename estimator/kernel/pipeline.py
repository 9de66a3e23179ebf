"""The one stepping path of the service: CAN frames + "now" in, CAN frames out. Pure, deterministic.

    p = Pipeline.from_setup(setup)          # or Pipeline(config, calibration, codec, variant, out_codec=...)
    out = p.on_frame(msg)     # rx checks -> signal map -> core.update -> core.advance -> frames
    out = p.on_tick(now)      # timeouts, silence, status, periodic estimates up to `now`
    out = p.finish()          # end of a replay: tick to the end of the time base

Two front ends over the same kernel entry `take_raw(t_us, id, flags, data, n)`: the scalar one above
(python-can messages in and out: the live daemon, python-can log formats) and the batch one of replay
(estimator/service/io/candump_scan.py feeds decoded candump lines straight in; `take_frames()` hands the
output frames over as (t_us, id, is_extended, bytes)). Both give the same frames for the same input.

Time (all in the *input time base*, i.e. the frames' own timestamps; docs/service.md "Time"):
- Every timestamp is quantised to whole microseconds on entry (what a candump log keeps), so a
  recording replays to the same floats.
- Event time is non-decreasing: a frame stamped before the last processed instant (a *late* frame,
  counted in `stats["late_frames"]`) is taken at that instant; `frame_time` tells the shell which
  stamp was used, so the recording stores exactly what the pipeline saw.
- A stamp beyond `timeouts.horizon` of the time base is held: an outlier (dropped) or, confirmed by the
  next frame, a discontinuity (the time base restarts) — docs/service.md, "Time discontinuities".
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
from pathlib import Path

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from math import isfinite

    from estimator.kernel.contract import (F_ERROR, F_EXTENDED, F_FD, F_REMOTE, K_ERROR_FRAME, K_REMOTE,
                                           P_FROZEN, P_INCONSISTENT, P_NOT_AVAILABLE, P_RATE, STATE_DEGRADED,
                                           STATE_FAULT, STATE_INIT, STATE_OK, STATE_SILENT)
if not cython.compiled:                # compiled: cimported C functions (pipeline.pxd); plain Python: the builtin
    round_half_even = round            # round() of a float is dbc.layout.round_half_even (ties to even), in C
from estimator.kernel.contract import (CLUTCH_MSG, MEASUREMENT_NAMES, OUTPUT_MSG, PLAUS_MSG, STATE_NAMES,
                                       STATUS_MSG, VARIANT_CODES)
from estimator.kernel.busprofile import BusProfile
from estimator.kernel.core import EstimatorCore
from estimator.kernel.inputs import InputMessage, InputStage
from estimator.kernel.bounds import EstimateBounds             # issue 13 (bounds)
from estimator.kernel.diagnostics import ClutchDiagnostics     # issue 13 (diagnostics)
from estimator.kernel.adaptation import ParameterEstimates      # issue 13 (parameter estimates)
from estimator.kernel.outputs import OutputFrames, extra_ids

__all__ = ["Pipeline", "STATE_NAMES", "VARIANT_CODES", "CLUTCH_MSG", "OUTPUT_MSG", "STATUS_MSG", "file_hash8"]

STAT_NAMES = ("frames_rx", "frames_input", "frames_rejected", "frames_ignored", "frames_own", "late_frames",
              "frames_tx", "estimates", "steps", "resumes", "resets", "time_outliers", "time_jumps")


def file_hash8(path) -> int:
    """First byte of the SHA-256 of a file (DbcHash / CalibrationHash)."""
    return hashlib.sha256(Path(path).read_bytes()).digest()[0]


class Pipeline:
    def __init__(self, config, calibration, codec, variant: str | None = None, *, out_codec=None,
                 signal_map=None, dbc_hash: int | None = None, timer=None):
        """`codec`: the input DBC's codec; `out_codec`: our output messages' (default: `codec` if its
        DBC has them, else the packaged DBC / config files.output_dbc); `signal_map`: the loaded map
        (default: loaded from config.files.signal_map). `timer`: an ns clock the shell may inject to
        measure observer step time for metrics (never read otherwise: the pipeline itself sees no clock)."""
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
        self.variant_code = VARIANT_CODES[self.variant]
        if signal_map is None:
            from estimator.service.signal_map import load_signal_map

            signal_map = load_signal_map(config.files.signal_map or None)
        self.inputs = InputStage.from_config(config, codec, signal_map, calibration)
        self.bus = BusProfile.from_signal_map(signal_map, calibration)   # what the bus carries, its delays
        tx = config.tx
        self.tx_ids = {CLUTCH_MSG: tx.clutch_id, OUTPUT_MSG: tx.output_id, STATUS_MSG: tx.status_id}
        self.clutch_id, self.output_id, self.status_id = tx.clutch_id, tx.output_id, tx.status_id
        # ---- issue 13: optional bound + clutch-diagnostic messages (IDs from the output DBC)
        extra = extra_ids(codec, out_codec, (tx.clutch_id, tx.output_id, tx.status_id), self.bus.available)
        self.bounds_id, self.diag_id = extra.get("TorqueEstBounds", -1), extra.get("ClutchDiagnostics", -1)
        self.tx_ids.update(extra)          # (SecOC signs them too: estimator/service/secoc.py LINK_NAMES)
        self.diag = ClutchDiagnostics.from_calibration(calibration)
        self.param_id = extra.get("ParameterEst", -1)       # issue 13: the learnt parameters
        self.fric_id = extra.get("ClutchFrictionEst", -1)   # ... the clutch friction scales (sent with them)
        self.params = ParameterEstimates(calibration)
        self.bounds = EstimateBounds.from_calibration(calibration, self.variant)
        self.out = OutputFrames(out_codec, tx.clutch_id, tx.output_id, tx.status_id, extra, tx.plausibility_id)
        self.plaus_id = self.out.plaus.frame_id if self.out.plaus is not None else -1
        if self.plaus_id >= 0:
            self.tx_ids[PLAUS_MSG] = self.plaus_id
        own = [i for i in (self.clutch_id, self.output_id, self.status_id, self.bounds_id, self.diag_id,
                           self.plaus_id, self.param_id, self.fric_id) if i >= 0]
        self.own_lo, self.own_hi = min(own), max(own)     # our IDs lie in [own_lo, own_hi] (take_raw)
        self.every_input = tx.mode == "every_input"
        self.period_us = round(tx.period * 1e6)
        self.status_every = round(tx.status_period * 1e6) // self.period_us
        self.param_every = round(tx.parameter_period * 1e6) // self.period_us
        self.silence_us = round(config.timeouts.silence * 1e6)
        self.horizon_us = round(config.timeouts.horizon * 1e6)
        if dbc_hash is None:
            dbc_hash = getattr(codec, "dbc_hash8", None)
        if dbc_hash is None:
            import dbc

            dbc_hash = file_hash8(config.files.dbc or dbc.DBC_PATH)
        self.dbc_hash = dbc_hash
        self.cal_hash = int(getattr(calibration, "hash", "00")[:2] or "0", 16)
        self.dt = config.estimator.dt
        self._timer = timer
        self.step_time_ns = 0      # time spent in core.advance, if the shell gave a timer (metrics)
        for name in STAT_NAMES:
            setattr(self, "n_" + name, 0)
        self.n_valid_estimates = 0     # estimates sent valid (of n_estimates)
        self.rx_dropped = 0        # set by the shell: input frames its receive path lost (RxDropCount)
        self.tap_ids = frozenset()
        self.tapped = []
        self.core = EstimatorCore(calibration, variant=self.variant, dt=self.dt, bus=self.bus)
        # a timeout of these messages makes the estimate invalid: those carrying an input the variant
        # needs on this bus (core.required) or one the map declares required
        need = set(self.core.required) | {MEASUREMENT_NAMES.index(n) for n in signal_map.required()}
        self.required_mask = 0
        for m in self.inputs.messages:
            for e in m.entries:
                if e.meas in need:
                    self.required_mask |= 1 << m.bit
        self.has_estimate = False
        self.ever_valid = False
        self.state = STATE_INIT
        self.silent = False
        self.timeout_mask = 0
        self.has_last = False
        self.last_us = 0           # last processed event instant (frame or grid)
        self.next_k = 0            # next grid index to process
        self.has_last_input = False
        self.last_input_us = 0
        self.has_sent = False
        self.sent_step = 0
        self.e2e_at_status = 0     # E2EErrorCount at the previous status frame
        self.frame_t = 0.0         # the stamp the last frame was taken at (frame_time)
        self.has_frame = False
        self.held = None           # a frame beyond the horizon, until the next: (t_us, id, flags, data)
        self.has_end = False
        self.t_end_us = 0          # latest stamp seen within the horizon (incl. our own frames)
        self.has_base = False
        self.base_start_us = 0     # first input frame of the current time base
        self.covered_us = 0        # input time covered by earlier time bases
        # the kernel's clock (inputs, core, observers) runs in seconds since `epoch_us`, fixed at the first
        # input-ID frame (floored to the tx period, the grid stays where it is): its float arithmetic is then
        # the same whatever the log's epoch (a Unix-time stamp of 1.8e9 s has 0.24 us resolution as a
        # double, and time differences compared against thresholds flip with it)
        self.epoch_us = 0
        self.has_epoch = False

    @classmethod
    def from_setup(cls, setup, variant: str | None = None, timer=None) -> "Pipeline":
        """A pipeline from what estimator.service.setup.load_setup loaded (nothing loaded twice)."""
        return cls(setup.config, setup.calibration, setup.codec, variant, out_codec=setup.out_codec,
                   signal_map=setup.signal_map, timer=timer)

    # ----------------------------------------------------------------------------------- setup
    def reset_observers(self) -> None:
        """Fresh observer state (after silence, or a calibration change); re-converges, invalid meanwhile."""
        self.core = EstimatorCore(self.calibration, variant=self.variant, dt=self.dt, bus=self.bus)
        self.has_estimate = False
        self.ever_valid = False
        self.has_sent = False
        self.n_resets += 1

    def note_lost(self, n: int, arbitration_id: int | None = None) -> None:
        """The shell's receive path lost `n` frames of `arbitration_id` (None: unknown ones) before the next
        frame it hands over: their counter gaps are ours, not the sender's (docs/service.md, "Frames lost
        on a slow CPU")."""
        self.inputs.note_lost(n, arbitration_id)

    def tap(self, ids) -> None:
        """Also keep the frames of these (non-input) IDs in `tapped` as (t, id, data): e.g. SimTruth."""
        self.tap_ids = frozenset(ids)

    @property
    def stats(self) -> dict[str, int]:
        return {name: getattr(self, "n_" + name) for name in STAT_NAMES}

    @property
    def alive_counters(self) -> dict[str, int]:
        """The next alive counter of each of our messages (a reload carries them over)."""
        return self.out.counters

    @alive_counters.setter
    def alive_counters(self, values: dict) -> None:
        self.out.counters = values

    @property
    def transmitting(self) -> bool:
        return self.has_last and not self.silent

    @property
    def last_estimate(self):
        """The estimate of the last observer step the pipeline used (None before the first)."""
        return self.core.last_estimate() if self.has_estimate else None

    def saturations(self) -> dict[str, int]:
        """Out-of-range values of our frames that were sent saturated at the DBC limits, per signal."""
        return self.out.saturations()

    # ------------------------------------------------------------------------------ front end: scalar
    def on_frame(self, msg) -> list:
        """One received frame (a can.Message: its timestamp = input time). Returns the frames to send
        (grid instants up to it, then its own) as can.Message."""
        self.take_message(msg)
        return self._messages()

    def take_message(self, msg) -> None:
        """on_frame() without the output conversion: the frames stay for take_frames()."""
        flags = 0
        if msg.is_extended_id:
            flags |= F_EXTENDED
        if msg.is_remote_frame:
            flags |= F_REMOTE
        if msg.is_error_frame:
            flags |= F_ERROR
        if msg.is_fd:
            flags |= F_FD
        data = bytes(msg.data)
        self.take_raw(round_half_even(msg.timestamp * 1e6), msg.arbitration_id, flags, data, len(data))

    def on_tick(self, now: float) -> list:
        """Process the grid instants <= now (input time base). Nothing before the first input frame.

        The live shell passes now - tick_margin so that a frame still queued in the socket (stamped
        earlier than now) is normally not overtaken by a grid instant (it would count as late)."""
        self.tick_us(round_half_even(now * 1e6))
        return self._messages()

    def finish(self) -> list:
        """End of the input (replay): tick to the end of the time base (the latest stamp seen within the
        horizon, our own frames' included, as the live daemon's last tick); a held frame was an outlier."""
        self.finish_raw()
        return self._messages()

    def _messages(self) -> list:
        import can

        return [can.Message(timestamp=t / 1e6, arbitration_id=i, data=d, is_extended_id=ext, is_rx=False)
                for t, i, ext, d in self.out.take()]

    def take_frames(self) -> list:
        """The output frames since the last call as (t_us, arbitration_id, is_extended, data bytes)."""
        return self.out.take()

    def take_records(self) -> tuple:
        """take_frames() as (records, count) of the compiled kernel (kernel/outputs.py RECORD_HEAD)."""
        return self.out.take_records()

    def next_deadline(self) -> float | None:
        """Input-time instant of the next grid instant (where on_tick has work), or None."""
        if not self.has_last:
            return None
        return self.next_k * self.period_us / 1e6

    def status_text(self) -> str:
        return (f"state={STATE_NAMES[self.state]} rx={self.n_frames_rx} tx={self.n_frames_tx} "
                f"rejected={self.n_frames_rejected} e2e={self.inputs.e2e_errors} "
                f"timeouts=0x{self.timeout_mask:02X}")

    @property
    def frame_time(self) -> float | None:
        """The (µs-quantised, non-decreasing) stamp the last frame was taken at: what a recording stores."""
        return self.frame_t if self.has_frame else None

    @property
    def end_time(self) -> float | None:
        """Latest stamp (s) of a frame within the horizon of the time base (None before the first input)."""
        if not self.has_last:
            return None
        return max(self.last_us, self.t_end_us if self.has_end else self.last_us) / 1e6

    @property
    def covered(self) -> float:
        """Seconds of input time covered by the time base(s) so far (a discontinuity starts a new one)."""
        cur = 0
        if self.has_base:
            cur = max(self.last_us, self.t_end_us if self.has_end else self.last_us) - self.base_start_us
        return (self.covered_us + cur) / 1e6

    # ------------------------------------------------------------------------------------ the kernel
    def take_raw(self, t_us: int, aid: int, flags: int, data, n: int) -> None:
        """One received frame (stamp in whole µs, flags F_*, n data bytes); output frames go to `out`."""
        self.n_frames_rx += 1
        if self.own_lo <= aid <= self.own_hi and (aid == self.clutch_id or aid == self.output_id
                                                  or aid == self.status_id or aid == self.bounds_id
                                                  or aid == self.diag_id or aid == self.plaus_id
                                                  or aid == self.param_id or aid == self.fric_id):
            # our own estimates (a recording's ` T` lines, a twin on the bus): never inputs, and they
            # do not move the time base (live, the daemon never receives its own frames)
            self.n_frames_own += 1
            self._note_end(t_us)
            return
        if self.has_last and (t_us - self.last_us > self.horizon_us or self.last_us - t_us > self.horizon_us):
            self._discontinuity(t_us, aid, flags, data, n)
            return
        if self.held is not None:      # back within the horizon: the held frame was an outlier
            self.held = None
            self.n_time_outliers += 1
        self._take(t_us, aid, flags, data, n)

    def tick_us(self, now_us: int) -> None:
        if self.has_last:
            self._run_grid(now_us)

    def finish_raw(self) -> None:
        if self.held is not None:
            self.held = None
            self.n_time_outliers += 1
        if self.has_last:
            self._run_grid(max(self.last_us, self.t_end_us if self.has_end else self.last_us))

    def _note_end(self, t_us: int) -> None:
        if self.has_last and t_us - self.last_us <= self.horizon_us and self.last_us - t_us <= self.horizon_us \
                and (not self.has_end or t_us > self.t_end_us):
            self.t_end_us = t_us
            self.has_end = True

    def _discontinuity(self, t_us: int, aid: int, flags: int, data, n: int) -> None:
        """A frame beyond the horizon of the time base (docs/service.md, "Time discontinuities"). It is held;
        the next frame decides: back near the time base -> the held one was an outlier (dropped, counted);
        near the held one -> the time base restarts there (counted): the old one is finished as the live
        daemon would have (its grid up to silence), then both frames are taken on the new one."""
        self.frame_t = t_us / 1e6
        self.has_frame = True
        held = self.held
        if held is not None:
            h_us = held[0]
            if t_us - h_us <= self.horizon_us and h_us - t_us <= self.horizon_us:
                self.held = None
                self._restart_time_base()
                hd = held[3]
                self._take(h_us, held[1], held[2], hd, len(hd))
                self._take(t_us, aid, flags, data, n)
                return
            self.n_time_outliers += 1
        self.held = (t_us, aid, flags, bytes(data[:n]))

    def _restart_time_base(self) -> None:
        self.covered_us += max(self.last_us, self.t_end_us if self.has_end else self.last_us) - self.base_start_us
        if self.has_last_input and not self.silent:     # finish the old one (before it is forgotten)
            self._run_grid(self.last_input_us + self.silence_us + self.period_us)
        self.n_time_jumps += 1
        self.has_last = self.has_last_input = self.has_end = self.has_base = False
        self.inputs.restart_time()
        if not self.silent:         # (a resume resets them otherwise)
            self.reset_observers()

    def _take(self, t_us: int, aid: int, flags: int, data, n: int) -> None:
        """A frame on the time base (within the horizon): grid instants up to it, then the frame."""
        had_last = self.has_last
        if had_last:
            if t_us < self.last_us:
                self.n_late_frames += 1
                t_us = self.last_us
            if self.next_k * self.period_us <= t_us:
                self._run_grid(t_us)
            self.last_us = t_us
        self.frame_t = t_us / 1e6
        self.has_frame = True
        if had_last and (not self.has_end or t_us > self.t_end_us):
            self.t_end_us = t_us
            self.has_end = True
        m = self.inputs.message_of(aid)
        if m is None or (flags & F_EXTENDED != 0) != m.extended:
            self.n_frames_ignored += 1     # not ours (11/29-bit IDs are different frames)
            if self.tap_ids and aid in self.tap_ids:
                self.tapped.append((self.frame_t, aid, bytes(data[:n])))
            return
        if flags & (F_REMOTE | F_ERROR):    # no data: counted as remote / error frame, never as a DLC error
            self.inputs.not_data(m, K_REMOTE if flags & F_REMOTE else K_ERROR_FRAME)
            self.n_frames_rejected += 1
            return
        if not self.has_epoch:
            self.epoch_us = t_us - t_us % self.period_us
            self.has_epoch = True
        t = (t_us - self.epoch_us) / 1e6            # kernel time
        k = self.inputs.take(m, data, n, t)
        if k < 0:
            self.n_frames_rejected += 1
            return
        self.n_frames_input += 1
        if not had_last:                # the input time base starts with the first input frame
            self.base_start_us = t_us
            self.has_base = True
            self.last_us = t_us
            self.has_last = True
            self.next_k = t_us // self.period_us + 1
        self.last_input_us = t_us
        self.has_last_input = True
        if self.silent:
            self.silent = False
            self.n_resumes += 1
            self.reset_observers()
        core = self.core
        inputs = self.inputs
        for j in range(k):
            if inputs.sample_ok[j]:
                core.put(inputs.sample_meas[j], t, inputs.sample_val[j])
            else:
                self._advance(t)        # apply the pending samples before invalidating (order kept)
                core.invalidate(inputs.sample_meas[j])
        if self.every_input and self._advance(t):
            self._update_state()
            self._estimate_frames(t_us, False)

    def _advance(self, t: float) -> bool:
        if self._timer is None:
            n = self.core.advance_to(t)
        else:
            t0 = self._timer()
            n = self.core.advance_to(t)
            self.step_time_ns += self._timer() - t0
        if n == 0:
            return False
        self.n_steps += n
        self.has_estimate = True
        self.diag.update_from(self.core, self._valid() and self.core.valid_T_c12)    # issue 13: diagnostics
        if self.core.last_valid:
            self.ever_valid = True
        return True

    def _run_grid(self, until_us: int) -> None:
        while self.next_k * self.period_us <= until_us:
            if self.silent:         # nothing happens at a silent instant: skip to the last one
                k_last = until_us // self.period_us
                self.next_k = k_last + 1
                self.last_us = k_last * self.period_us
                break
            k = self.next_k
            self.next_k += 1
            self._tick(k)
            self.last_us = k * self.period_us

    def _tick(self, k: int) -> None:
        g_us = k * self.period_us
        g = (g_us - self.epoch_us) / 1e6            # kernel time
        mask = self.inputs.poll_timeouts(g)
        self.timeout_mask = mask
        inputs = self.inputs
        if inputs.n_invalid:
            self._advance((self.last_us - self.epoch_us) / 1e6)    # steps up to the last event see the samples as valid
            for j in range(inputs.n_invalid):
                self.core.invalidate(inputs.invalid_meas[j])
        if not self.has_last_input or g_us - self.last_input_us >= self.silence_us:
            # every input silent for `silence`: one last status (state silent), then quiet
            self.silent = True
            self.state = STATE_SILENT
            self._status_frame(g_us)
            return
        self._advance(g)
        self._update_state()
        if not self.every_input:
            self._estimate_frames(g_us, False)
        elif mask and self.has_estimate and self.has_sent:
            # every_input mode: inputs missing -> keep telling the bus "invalid" each period
            self._estimate_frames(g_us, True)
        if k % self.status_every == 0:
            self._status_frame(g_us)
        if self.out.params is not None and k % self.param_every == 0:     # issue 13: learnt parameters
            self.params.update_from(self.core.observer)
            self.out.param_frame(g_us, self.params)
            self.n_frames_tx += 1

    def _update_state(self) -> None:
        if not self.has_estimate or (not self.ever_valid and not self.timeout_mask):
            self.state = STATE_INIT
        elif not self._valid():
            self.state = STATE_FAULT
        elif self.timeout_mask or self.inputs.e2e_total() != self.e2e_at_status:
            self.state = STATE_DEGRADED
        else:
            self.state = STATE_OK

    def _valid(self) -> bool:
        return self.core.last_valid and not (self.timeout_mask & self.required_mask)

    def _estimate_frames(self, t_us: int, force: bool) -> None:
        if not self.has_estimate:
            return
        c = self.core
        if self.every_input and not force and self.has_sent and c.last_k == self.sent_step:
            return
        self.sent_step = c.last_k
        self.has_sent = True
        self.n_estimates += 1
        T_c, T_c1, T_c2, T_o, T_L = c.T_c, c.T_c1, c.T_c2, c.T_o, c.T_L
        finite = isfinite(T_c) and isfinite(T_c1) and isfinite(T_c2) and isfinite(T_o) and isfinite(T_L)
        ok = finite and not (self.timeout_mask & self.required_mask)
        valid = 1 if ok and c.last_valid else 0         # every output the bus gives is valid
        self.n_valid_estimates += valid
        # per output: available on the bus (one it cannot give is sent 0 and invalid, docs/conventions.md)
        # and converged (the observer's ok_c / ok_o, docs/observers.md "Validity")
        v_c = 1 if ok and c.valid_T_c else 0
        v_s = 1 if ok and c.valid_T_c12 else 0
        v_o = 1 if ok and c.valid_T_o else 0
        v_l = 1 if ok and c.valid_T_L else 0
        if not finite:          # never put NaN/inf on the bus: zeros, marked invalid
            T_c = T_c if isfinite(T_c) else 0.0
            T_c1 = T_c1 if isfinite(T_c1) else 0.0
            T_c2 = T_c2 if isfinite(T_c2) else 0.0
            T_o = T_o if isfinite(T_o) else 0.0
            T_L = T_L if isfinite(T_L) else 0.0
        # out-of-range values saturate at the DBC limits (counted: saturations())
        self.out.estimate(t_us, v_c, v_o, c.last_k & 0xFF, T_c, T_c1, T_c2, T_o, T_L, v_s, v_l)
        self.n_frames_tx += 2
        if self.out.bounds is not None:     # issue 13: the 1-sigma bounds of the same step
            self.bounds.update_from(c, valid == 1)
            self.out.bounds_frame(t_us, c.last_k & 0xFF, self.bounds)
            self.n_frames_tx += 1

    def _status_frame(self, t_us: int) -> None:
        e2e = self.inputs.e2e_total()
        self.e2e_at_status = e2e
        self.out.status_frame(t_us, self.state, self.variant_code, self.timeout_mask & 0xFF,
                              e2e if e2e < 65535 else 65535, self.dbc_hash, self.cal_hash, self.rx_dropped)
        self.n_frames_tx += 1
        if self.out.diag is not None:       # issue 13: clutch diagnostics with the status
            self.out.diag_frame(t_us, self.diag)
        if self.out.plaus is not None:      # EstimatorPlausibility: failures by kind (docs/dbc.md)
            pl = self.inputs.plaus
            self.out.plausibility_frame(t_us, self.inputs.implausible_mask(), pl.total(P_NOT_AVAILABLE),
                                        pl.total(P_RATE), pl.total(P_INCONSISTENT), pl.total(P_FROZEN))
            self.n_frames_tx += 1


def measurement_name(i: int) -> str:
    return MEASUREMENT_NAMES[i]
