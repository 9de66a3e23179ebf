"""The compiled pipeline: a reference `Pipeline`'s configuration run by the compiled kernels.

    cp = CompiledPipeline(pipeline)          # raises Unsupported(reason) when it cannot be exact
    for fa in frame_arrays: events = cp.feed(fa)     # FrameArrays in, emitted frames out (FrameBatch)
    events = cp.finish(now)                  # Pipeline.on_tick(now)
    cp.write_back()                          # stats / receive-check counts into the reference objects

Same frames bit for bit as `Pipeline.on_frame` / `on_tick` over the same input (tests/test_compiled_replay.py).
`supported(pipeline)` says whether a configuration is covered: the `improved` variant (the others run
the reference path), every signal map whose messages the vectorised input stage handles exactly.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from estimator.observers.base import MEASUREMENT_NAMES

from . import pipeline_kernel as K

MEAS_INDEX = {n: i for i, n in enumerate(MEASUREMENT_NAMES)}


class Unsupported(ValueError):
    """This configuration is not covered by the compiled engine (the reference path runs instead)."""


def supported(pipeline) -> str | None:
    """None when the compiled engine reproduces `pipeline` exactly, else a one-line reason."""
    if pipeline.variant != "improved":
        return f"variant {pipeline.variant} (compiled: improved only)"
    from .inputs_batch import supported as inputs_supported

    why = inputs_supported(pipeline)
    if why:
        return why
    return None


@dataclass
class FrameBatch:
    """Frames the pipeline emitted, in order (what `Pipeline` returns as can.Message lists)."""
    timestamp: np.ndarray        # float64
    arbitration_id: np.ndarray   # int64
    is_extended: np.ndarray      # bool
    data: np.ndarray             # uint8 (n, 8)
    length: np.ndarray           # int64

    def __len__(self) -> int:
        return int(self.timestamp.shape[0])


def _config(pipeline):
    core, inputs = pipeline.core, pipeline.inputs
    rx = inputs.rx
    states = list(rx._states.values())
    n_msg = len(states)
    CI = np.zeros(12, np.int64)          # Z[48:60], K.C_* - 48
    CI[K.C_PERIOD_US - 48] = pipeline.period_us
    CI[K.C_STATUS_EVERY - 48] = pipeline.status_every
    CI[K.C_SILENCE_US - 48] = pipeline.silence_us
    CI[K.C_EVERY_INPUT - 48] = 1 if pipeline.every_input else 0
    CI[K.C_N_MSG - 48] = n_msg
    CI[K.C_REQUIRED_MASK - 48] = inputs.required_mask
    CI[K.C_STUCK_AFTER - 48] = rx.stuck_after
    from estimator.service.pipeline import VARIANT_CODES

    CI[K.C_VARIANT - 48] = VARIANT_CODES[pipeline.variant]
    CI[K.C_DBC_HASH - 48] = pipeline.dbc_hash
    CI[K.C_CAL_HASH - 48] = pipeline.cal_hash
    CF = np.zeros(4, np.float64)          # F[8:12], K.CF_* - 8
    CF[K.CF_DT - 8] = core.dt
    CF[K.CF_TIMEOUT - 8] = core.timeout
    CF[K.CF_SETTLE - 8] = core.settle_time
    MI = np.zeros((max(n_msg, 1), K.N_MI), np.int64)
    MT = np.zeros(max(n_msg, 1), np.float64)
    MM = np.full((max(n_msg, 1), K.N_MEAS), -1, np.int64)
    MO = np.full((max(n_msg, 1), K.N_MEAS), -1, np.int64)
    entries = inputs.smap._entries or {}
    for m, st in enumerate(states):
        MI[m, K.MI_CHECK_E2E] = 1 if st.check_e2e else 0
        MI[m, K.MI_HAS_COUNTER] = 1 if (st.check_e2e or st.counter_sig is not None) else 0
        MI[m, K.MI_MOD] = st.counter_mod
        MI[m, K.MI_MAX_DELTA] = st.max_delta
        MI[m, K.MI_BIT] = inputs.bits[st.name]
        MI[m, K.MI_HAS_TIMEOUT] = 1 if st.timeout is not None else 0
        MT[m] = st.timeout if st.timeout is not None else 0.0
        meas = [MEAS_INDEX[x] for x in inputs._meas[st.name].values()]
        MI[m, K.MI_NMEAS] = len(meas)
        MM[m, :len(meas)] = meas
        order = [MEAS_INDEX[e[1]] for e in entries.get(st.name, ())]
        MI[m, K.MI_NORDER] = len(order)
        MO[m, :len(order)] = order
    REQ = np.array([MEAS_INDEX[x] for x in core.required] or [MEAS_INDEX["omega_e"]], np.int64)
    return CI, CF, MI[:max(n_msg, 1)], MT, MM, MO, REQ


class CompiledPipeline:
    def __init__(self, pipeline):
        why = supported(pipeline)
        if why:
            raise Unsupported(why)
        from .improved_kernel import improved_params
        from .inputs_batch import prepare_inputs
        from .outputs_batch import encode_events

        self.pipeline = pipeline
        self._prepare = prepare_inputs
        self._encode = encode_events
        CI, CF, MI, MT, MM, MO, REQ = _config(pipeline)
        P = improved_params(pipeline.calibration, pipeline.core.dt)
        self.k = K.Kernel(CI, CF, MI, MT, MM, MO, REQ, P)
        self.range_by_signal: Counter = Counter()

    # ---------------------------------------------------------------------------------------------
    def _events_to_frames(self, ev: np.ndarray) -> FrameBatch:
        if ev.shape[0] == 0:
            z = np.zeros(0)
            return FrameBatch(z, z.astype(np.int64), z.astype(bool), np.zeros((0, 8), np.uint8),
                              z.astype(np.int64))
        aid, ext, data, length = self._encode(self.pipeline, ev[:, K.EV_KIND].astype(np.int8), ev[:, K.EV_T],
                                              ev[:, K.EV_COUNTER].astype(np.int64), ev[:, K.EV_V0:])
        return FrameBatch(ev[:, K.EV_T].copy(), aid, ext, data, length)

    def feed(self, fa) -> FrameBatch:
        """Pipeline.on_frame for every frame of `fa` (FrameArrays), in order."""
        ib = self._prepare(self.pipeline, fa)
        n = len(fa)
        accepted = np.zeros(n, np.int8)
        parts = []
        i = 0
        k = self.k
        while True:
            i_new = K.run_frames(*k.arrays(), ib.kind, ib.msg, ib.t_us, ib.dlc_ok, ib.crc_ok, ib.counter,
                                 ib.present, ib.value, ib.invalid_meas, ib.n_range, accepted, i)
            if k.Z[K.N_EV]:
                parts.append(k.take_events())
            if i_new >= n:
                break
            # the events are flushed; if the next frame still does not fit, grow what is too small
            room = k.room(int(ib.t_us[i_new]))
            if room == 1:
                k.grow_events()
            elif room == 2:
                k.grow_queue()
            i = i_new
        self._tally_ranges(ib, accepted)
        ev = np.concatenate(parts) if parts else np.zeros((0, K.N_EVCOL))
        return self._events_to_frames(ev)

    def finish(self, now: float) -> FrameBatch:
        """Pipeline.on_tick(now)."""
        k = self.k
        now_us = round(now * 1e6)
        parts = []
        while not K.run_tick(*k.arrays(), now_us):
            if k.Z[K.N_EV]:
                parts.append(k.take_events())
            else:
                k.grow_events()
        if k.Z[K.N_EV]:
            parts.append(k.take_events())
        ev = np.concatenate(parts) if parts else np.zeros((0, K.N_EVCOL))
        return self._events_to_frames(ev)

    def _tally_ranges(self, ib, accepted) -> None:
        sel = (accepted == 1) & (ib.range_sig != 0)
        if not sel.any():
            return
        for m in np.unique(ib.msg[sel]):
            names = ib.range_names[int(m)]
            bits = ib.range_sig[sel & (ib.msg == m)]
            for j, name in enumerate(names):
                c = int(((bits >> j) & 1).sum())
                if c:
                    self.range_by_signal[name] += c

    # ---------------------------------------------------------------------------------------------
    def write_back(self) -> None:
        """Put the kernel's stats and counts into the reference objects (CLI summaries read them)."""
        p, k = self.pipeline, self.k
        for name, v in k.stats().items():        # the kernel's counts since the last write-back
            p.stats[name] = p.stats.get(name, 0) + v
        rx = p.inputs.rx
        rx._frames += int(k.PS[K.RX_FRAMES])
        rx._ok += int(k.PS[K.RX_OK])
        for m, st in enumerate(rx._states.values()):
            st.ok += int(k.RL[m, K.RL_OK])
            for j, kind in enumerate(K.KIND_NAMES):
                c = int(k.RC[m, j])
                if c:
                    rx._counts[kind] += c
                    st.counts[kind] += c
            st.timed_out = bool(k.RL[m, K.RL_TIMED_OUT])
            st.last_counter = int(k.RL[m, K.RL_LAST_COUNTER]) if k.RL[m, K.RL_LAST_COUNTER] >= 0 else None
            st.last_t = float(k.RT[m]) if k.RL[m, K.RL_HAS_T] else None
        rx.range_by_signal.update(self.range_by_signal)
        self.range_by_signal = Counter()
        # the state the status frames carried
        p.state = int(k.PS[K.STATE])
        p.timeout_mask = int(k.PS[K.TMASK])
        p.silent = bool(k.PS[K.SILENT])
        k.PS[K.ST_RX:K.ST_RX + len(K.STAT_NAMES)] = 0
        k.PS[K.RX_FRAMES] = 0
        k.PS[K.RX_OK] = 0
        k.RC[:] = 0
        k.RL[:, K.RL_OK] = 0
