"""Per-frame, order-independent input work of the Pipeline, vectorised over all frames of a log.

    batch = prepare_inputs(pipeline, fa)     # fa: FrameArrays (estimator/service/io/frames.py)

For every frame i the arrays of `InputBatch` hold what `Pipeline.on_frame` -> `InputStage.on_frame` ->
`RxChecker.check_raw` -> `SignalMap.apply` compute from that frame alone: the quantised time, whether it
is one of our own IDs / an input frame / ignored, the checked message, DLC and CRC verdicts, the alive
counter the check would use, and the decoded, range-checked, mapped measurements as they would be for an
*accepted* frame (whether it is accepted depends on the alive-counter/timeout history: the sequential
kernel decides that). Bit for bit: the same float operations in the same order as the reference code
(the generated decoders of dbc.codec, cantools' for multiplexed messages — its decode tree as presence
masks —, the generated apply of signal_map), Python's half-even round as np.rint, Python's round(v, 6)
once per distinct value. Messages numpy cannot decode exactly (float signals, > 8 bytes, fields wider
than 52 bits, containers) go row by row through the reference's own scalar decoder (`_State.dec`) and
the same range rule and `smap.apply`, also exact.

Measurement order: ``present``/``value``/``invalid_meas`` are indexed by
`estimator.observers.base.MEASUREMENT_NAMES`; ``order_of_msg[m]`` lists the measurements in the order
`apply` emits them (core.update order), ``meas_of_msg[m]`` those `InputStage.timeouts` marks invalid.
The ``(measurement, None)`` entries of a frame (``invalid_meas``) follow its updates in the reference; their
order among themselves (a frozenset's) is not kept: each only marks one measurement invalid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from estimator.observers.base import MEASUREMENT_NAMES

KIND_IGNORED, KIND_OWN, KIND_INPUT = 0, 1, 2
N_MEAS = len(MEASUREMENT_NAMES)
MEAS_INDEX = {name: i for i, name in enumerate(MEASUREMENT_NAMES)}
_MAX_RANGE = 63          # range_sig is an int64 bitmask over a message's range-checked signals
_MAX_VEC_BITS = 52       # wider raw fields: ints no longer exact as float64 -> scalar path


@dataclass
class InputBatch:
    n: int
    # per frame
    t_us: np.ndarray            # int64, round(timestamp * 1e6)
    kind: np.ndarray            # int8: 0 ignored, 1 own ID, 2 input frame
    msg: np.ndarray             # int16: index into msg_names, -1 unless kind 2
    dlc_ok: np.ndarray          # bool
    crc_ok: np.ndarray          # bool (True when not E2E-checked)
    counter: np.ndarray         # int16: alive counter the check uses, -1 none/absent
    present: np.ndarray         # uint32 bitmask over MEASUREMENT_NAMES: apply() gives a value
    value: np.ndarray           # float64 (n, 15): those values (float(value) as the core takes it)
    invalid_meas: np.ndarray    # uint32 bitmask: (measurement, None) entries of InputStage.on_frame
    n_range: np.ndarray         # int16: range-invalid signals of the frame (mapped or not)
    range_sig: np.ndarray       # int64 bitmask over _State.range entries of the frame's message
    # per message (order of list(inputs.rx._states))
    msg_names: list = field(default_factory=list)
    frame_id: np.ndarray = None         # int64
    is_extended: np.ndarray = None      # bool
    check_e2e: np.ndarray = None        # bool
    has_counter: np.ndarray = None      # bool: E2E or production alive counter
    timeout_s: np.ndarray = None        # float64, NaN = no timeout
    counter_mod: np.ndarray = None      # int64
    max_delta: np.ndarray = None        # int64
    bit: np.ndarray = None              # int64: InputTimeoutMask bit
    meas_of_msg: np.ndarray = None      # int16 (n_msg, 15), -1 padded: InputStage._meas[name].values()
    n_meas_of_msg: np.ndarray = None    # int64
    order_of_msg: np.ndarray = None     # int16 (n_msg, 15), -1 padded: apply() emission order
    n_order_of_msg: np.ndarray = None   # int64
    range_names: list = field(default_factory=list)   # [msg] -> signal names of the range_sig bits
    required_mask: int = 0
    stuck_after: int = 3


def supported(pipeline) -> str | None:
    """None when prepare_inputs reproduces this pipeline's input stage exactly, else a one-line reason."""
    inputs = pipeline.inputs
    for st in inputs.rx._states.values():
        if len(st.range) > _MAX_RANGE:
            return f"{st.name}: {len(st.range)} range-checked signals (bitmask holds {_MAX_RANGE})"
    for st in inputs.rx._states.values():
        why = _mux_may_raise(inputs.rx.codec, st.spec)
        if why:
            return why
    for entries in (inputs.smap._entries or {}).values():
        for e in entries:
            if e[1] not in MEAS_INDEX:
                return f"measurement {e[1]!r} is not one of the core's MEASUREMENT_NAMES"
    for m in inputs._meas.values():
        for meas in m.values():
            if meas not in MEAS_INDEX:
                return f"measurement {meas!r} is not one of the core's MEASUREMENT_NAMES"
    return None


def _mux_may_raise(codec, spec) -> str | None:
    """A reason when cantools may refuse a frame of this multiplexed message (a multiplexer value it has no
    branch for: the reference decoder raises there, on frames the compiled path might only skip)."""
    if spec._dec is not None:
        return None
    cmsg = codec.db.get_message_by_frame_id(spec.frame_id)
    if not cmsg.is_multiplexed():
        return None
    for name, ids in _mux_tree(cmsg).items():
        c = cmsg.get_signal_by_name(name)
        if c.length > 16 or c.is_float:
            return f"{spec.name}.{name}: wide multiplexer (values without a branch make the decoder raise)"
        lo, hi = (-(1 << (c.length - 1)), 1 << (c.length - 1)) if c.is_signed else (0, 1 << c.length)
        if any(int(c.conversion.raw_to_scaled(r, False)) not in ids for r in range(lo, hi)):
            return f"{spec.name}.{name}: multiplexer values without a branch (the reference decoder raises)"
    return None


# ------------------------------------------------------------------------------------------ decoding
def _vectorisable(codec, spec) -> bool:
    """Integer signals of <= 52 bits in <= 8 bytes, multiplexed or not (no float signals, no containers)."""
    if not spec.signals or spec.length > 8 or any(s.is_float or s.length > _MAX_VEC_BITS for s in spec.signals):
        return False
    if spec._dec is not None:
        return True
    cmsg = codec.db.get_message_by_frame_id(spec.frame_id)
    return not cmsg.is_container and all(s.byte_order in ("little_endian", "big_endian") for s in spec.signals)


def _mux_tree(cmsg) -> dict:
    """cantools' decode tree (Message._create_codec) as per-signal rules: signal -> (multiplexer signal,
    ids it is decoded for), multiplexer -> the ids cantools accepts (a frame with another value raises)."""
    by_parent: dict = {}
    for c in cmsg.signals:
        by_parent.setdefault(c.multiplexer_signal, []).append(c)
    accepted = {}
    for c in cmsg.signals:
        if c.is_multiplexer:
            ids = set()
            for ch in by_parent.get(c.name, []):
                if ch.multiplexer_ids is not None:
                    ids.update(ch.multiplexer_ids)
            if c.conversion.choices:
                ids.update(c.conversion.choices.keys())
            if ids:
                accepted[c.name] = ids
    return accepted


def _decode_vec(codec, spec, D):
    """Rows D (k, length) uint8 decoded as the reference decoder does (the generated one of dbc.codec,
    or cantools' for multiplexed messages): int64 for the signals it returns as ints (integer scale and
    offset), else float64 raw * scale + offset (the same float operations). Returns (values, present,
    bad): present[signal] a bool mask (None: in every row), bad a mask of the rows cantools refuses
    (a multiplexer value it does not know: left to the scalar path, which raises as the reference)."""
    from dbc.codec import _bit_position, _is_identity

    k, L = D.shape[0], spec.length
    cmsg = codec.db.get_message_by_frame_id(spec.frame_id)
    x = y = None
    if any(s.byte_order == "little_endian" for s in spec.signals):
        buf = np.zeros((k, 8), dtype=np.uint8)
        buf[:, :L] = D[:, :L]
        x = buf.view("<u8").reshape(k)
    if any(s.byte_order == "big_endian" for s in spec.signals):
        buf = np.zeros((k, 8), dtype=np.uint8)
        buf[:, 8 - L:] = D[:, :L]
        y = buf.view(">u8").reshape(k).astype(np.uint64)
    out = {}
    for s in spec.signals:
        src = x if s.byte_order == "little_endian" else y
        shift = _bit_position(s, L)
        raw = ((src >> np.uint64(shift)) & np.uint64((1 << s.length) - 1)).astype(np.int64)
        if s.is_signed:
            sign = 1 << (s.length - 1)
            raw = (raw ^ sign) - sign
        csig = cmsg.get_signal_by_name(s.name)
        sc, off = csig.scale, csig.offset
        if _is_identity(csig):
            out[s.name] = raw
        elif type(sc) is int and type(off) is int and abs(sc) * 2 ** s.length + abs(off) < 2 ** 52:
            out[s.name] = raw * sc + off      # Python int arithmetic in the decoders: ints
        else:
            out[s.name] = raw.astype(np.float64) * sc + off
    present: dict = {s.name: None for s in spec.signals}
    bad = None
    if cmsg.is_multiplexed():
        accepted = _mux_tree(cmsg)
        by_name = {c.name: c for c in cmsg.signals}
        mux_no = {}                    # int(decoded multiplexer value), as Message._get_mux_number
        bad = np.zeros(k, dtype=bool)

        def pres(name):
            """Presence mask of a signal (None: always), from its multiplexer's presence and value."""
            if name in done:
                return present[name]
            c = by_name[name]
            parent = c.multiplexer_signal
            if parent is not None:
                pm = pres(parent)
                if parent not in mux_no:
                    v = out[parent]
                    mux_no[parent] = v if v.dtype.kind == "i" else np.trunc(v)
                if c.multiplexer_ids is None:
                    m = np.zeros(k, dtype=bool)
                else:
                    m = np.isin(mux_no[parent], np.array(sorted(c.multiplexer_ids), dtype=np.int64))
                    if pm is not None:
                        m &= pm
                present[name] = m
            done.add(name)
            return present[name]

        done: set = set()
        for name in list(present):
            pres(name)
        for name, ids in accepted.items():
            pm = pres(name)
            v = out[name]
            nb = ~np.isin(v if v.dtype.kind == "i" else np.trunc(v), np.array(sorted(ids), dtype=np.int64))
            bad |= nb if pm is None else (nb & pm)
    return out, present, bad


def _round6_in(v: np.ndarray, invalid: frozenset) -> np.ndarray:
    """Rows where Python's ``round(v, 6) in invalid`` holds (evaluated once per distinct value)."""
    if v.dtype.kind in "iu":
        return np.isin(v, np.array(sorted(invalid), dtype=np.float64))
    u, inv = np.unique(v, return_inverse=True)
    hit = np.fromiter((round(float(a), 6) in invalid for a in u), dtype=bool, count=u.shape[0])
    return hit[inv.reshape(-1)]


# ------------------------------------------------------------------------------------------ main
def prepare_inputs(pipeline, fa) -> InputBatch:
    inputs = pipeline.inputs
    rx = inputs.rx
    smap = inputs.smap
    codec = rx.codec
    states = list(rx._states.values())
    n_msg = len(states)
    n = int(np.asarray(fa.arbitration_id).shape[0])

    aid = np.asarray(fa.arbitration_id, dtype=np.int64)
    ext = np.asarray(fa.is_extended, dtype=bool)
    length = np.asarray(fa.length, dtype=np.int64)
    data = np.asarray(fa.data, dtype=np.uint8)
    t_us = np.rint(np.asarray(fa.timestamp, dtype=np.float64) * 1e6).astype(np.int64)

    # ---- kind / msg
    own = np.isin(aid, np.fromiter(pipeline._own_ids, dtype=np.int64)) if pipeline._own_ids else \
        np.zeros(n, dtype=bool)
    ids = np.array([st.spec.frame_id for st in states], dtype=np.int64)
    msg = np.full(n, -1, dtype=np.int16)
    kind = np.zeros(n, dtype=np.int8)
    kind[own] = KIND_OWN
    if n_msg:
        order = np.argsort(ids, kind="stable")
        sids = ids[order]
        pos = np.minimum(np.searchsorted(sids, aid), n_msg - 1)
        hit = sids[pos] == aid
        m_of = order[pos]
        # InputStage.input_ids / .extended: the rx message of that id, 11 vs 29 bit as the DBC says
        want_ext = np.array([bool(inputs.extended.get(int(i), False)) for i in ids], dtype=bool)
        inp = hit & ~own & np.isin(aid, np.fromiter(inputs.input_ids, dtype=np.int64)) & (ext == want_ext[m_of])
        kind[inp] = KIND_INPUT
        msg[inp] = m_of[inp]
    else:
        inp = np.zeros(n, dtype=bool)

    dlc_ok = np.zeros(n, dtype=bool)
    crc_ok = np.zeros(n, dtype=bool)
    counter = np.full(n, -1, dtype=np.int16)
    present = np.zeros(n, dtype=np.uint32)
    value = np.zeros((n, N_MEAS), dtype=np.float64)
    invalid_meas = np.zeros(n, dtype=np.uint32)
    n_range = np.zeros(n, dtype=np.int16)
    range_sig = np.zeros(n, dtype=np.int64)

    entries_of = smap._entries or {}
    for m, st in enumerate(states):
        rows_m = np.flatnonzero(msg == m)
        if rows_m.shape[0] == 0:
            continue
        spec = st.spec
        L = st.length
        ok_m = length[rows_m] == L
        dlc_ok[rows_m] = ok_m
        rows = rows_m[ok_m]
        if rows.shape[0] == 0:
            continue
        if data.shape[1] < L:
            raise ValueError(f"frame data width {data.shape[1]} < {spec.name} length {L}")
        D = data[rows, :L]
        if st.check_e2e:
            crc_ok[rows] = codec.e2e_ok_many(spec.name, D)
            counter[rows] = (D[:, 1] & 0x0F).astype(np.int16)
        else:
            crc_ok[rows] = True
        entries = entries_of.get(st.name, ())
        meas_by_sig = inputs._meas.get(st.name, {})
        if _vectorisable(codec, spec):
            sig, pres, bad = _decode_vec(codec, spec, D)
            if bad is not None and bad.any():       # rows the reference's decoder refuses: as it does
                _message_rows(st, D[bad], rows[bad], entries, smap, meas_by_sig, counter, present, value,
                              invalid_meas, n_range, range_sig)
                keep = ~bad
                D, rows = D[keep], rows[keep]
                sig = {k_: v[keep] for k_, v in sig.items()}
                pres = {k_: (None if v is None else v[keep]) for k_, v in pres.items()}
            _message_vec(st, sig, pres, rows, entries, meas_by_sig, counter, present, value, invalid_meas,
                         n_range, range_sig)
        else:
            _message_rows(st, D, rows, entries, smap, meas_by_sig, counter, present, value, invalid_meas,
                          n_range, range_sig)

    meas_of = np.full((n_msg, N_MEAS), -1, dtype=np.int16)
    n_meas_of = np.zeros(n_msg, dtype=np.int64)
    order_of = np.full((n_msg, N_MEAS), -1, dtype=np.int16)
    n_order_of = np.zeros(n_msg, dtype=np.int64)
    for m, st in enumerate(states):
        ms = [MEAS_INDEX[x] for x in inputs._meas.get(st.name, {}).values()]
        meas_of[m, :len(ms)] = ms
        n_meas_of[m] = len(ms)
        os_ = [MEAS_INDEX[e[1]] for e in entries_of.get(st.name, ())]
        order_of[m, :len(os_)] = os_
        n_order_of[m] = len(os_)

    return InputBatch(
        n=n, t_us=t_us, kind=kind, msg=msg, dlc_ok=dlc_ok, crc_ok=crc_ok, counter=counter, present=present,
        value=value, invalid_meas=invalid_meas, n_range=n_range, range_sig=range_sig,
        msg_names=[st.name for st in states], frame_id=ids,
        is_extended=np.array([st.spec.is_extended for st in states], dtype=bool),
        check_e2e=np.array([st.check_e2e for st in states], dtype=bool),
        has_counter=np.array([st.check_e2e or st.counter_sig is not None for st in states], dtype=bool),
        timeout_s=np.array([math.nan if st.timeout is None else st.timeout for st in states], dtype=np.float64),
        counter_mod=np.array([st.counter_mod for st in states], dtype=np.int64),
        max_delta=np.array([st.max_delta for st in states], dtype=np.int64),
        bit=np.array([inputs.bits[st.name] for st in states], dtype=np.int64),
        meas_of_msg=meas_of, n_meas_of_msg=n_meas_of, order_of_msg=order_of, n_order_of_msg=n_order_of,
        range_names=[[r[0] for r in st.range] for st in states],
        required_mask=int(inputs.required_mask), stuck_after=int(rx.stuck_after),
    )


def _message_vec(st, sig, pres, rows, entries, meas_by_sig, counter, present, value, invalid_meas,
                 n_range, range_sig) -> None:
    """One message's rows, vectorised: `sig` the decoded columns, `pres` their presence masks."""
    k = rows.shape[0]
    if st.counter_sig is not None:
        c = np.zeros(k, dtype=np.int64)
        absent = np.zeros(k, dtype=bool)
        for name, sc, off, shift in st.counter_parts:
            v = sig[name]
            c |= np.rint((v - off) / sc).astype(np.int64) << shift
            if pres[name] is not None:
                absent |= ~pres[name]
        counter[rows] = np.where((c < 0) | absent, -1, c % st.counter_mod).astype(np.int16)
    bad_of: dict[str, np.ndarray] = {}
    nr = np.zeros(k, dtype=np.int16)
    rs = np.zeros(k, dtype=np.int64)
    inv_m = np.zeros(k, dtype=np.uint32)
    for j, (name, lo, hi, bad) in enumerate(st.range):
        v = sig[name]
        b = ~((lo <= v) & (v <= hi))
        if bad:
            b |= np.isin(v, np.array(sorted(bad), dtype=np.float64))
        if pres[name] is not None:
            b &= pres[name]
        if b.any():
            bad_of[name] = b
            nr += b
            rs |= b.astype(np.int64) << j
            meas = meas_by_sig.get(name)
            if meas is not None:
                inv_m |= b.astype(np.uint32) << np.uint32(MEAS_INDEX[meas])
    n_range[rows] = nr
    range_sig[rows] = rs
    invalid_meas[rows] = inv_m
    pbits = np.zeros(k, dtype=np.uint32)
    for sname, meas, kf, off, is_int, invalid, values in entries:
        v = sig.get(sname)
        if v is None:
            continue
        ok = ~bad_of[sname] if sname in bad_of else np.ones(k, dtype=bool)
        if pres[sname] is not None:
            ok &= pres[sname]
        if invalid:
            ok &= ~_round6_in(v, invalid)
        x = kf * v + off
        if is_int:
            x = np.rint(x) + 0.0          # float(int(round(.))): never -0.0
            if values:                    # dict.get(v, v) on the rounded value, all at once
                orig = x
                x = x.copy()
                for a, b in values.items():
                    x[orig == a] = b
        mi = MEAS_INDEX[meas]
        pbits |= ok.astype(np.uint32) << np.uint32(mi)
        value[rows, mi] = np.where(ok, x, 0.0)
    present[rows] = pbits


def _message_rows(st, D, rows, entries, smap, meas_by_sig, counter, present, value, invalid_meas,
                  n_range, range_sig) -> None:
    """One message's rows through the reference's scalar pieces (st.dec, the check_raw range rule,
    smap.apply): multiplexed / float / wide signals."""
    range_idx = {r[0]: j for j, r in enumerate(st.range)}
    for r, row in zip(rows.tolist(), D):
        data = bytes(row)
        sig = st.dec(data)
        if st.counter_sig is not None:
            c = 0
            for name, sc, off, shift in st.counter_parts:
                v = sig.get(name)
                if v is None:
                    c = -1
                    break
                c |= round((v - off) / sc) << shift
            counter[r] = -1 if c < 0 else c % st.counter_mod
        invalid = set()
        for name, lo, hi, bad in st.range:
            v = sig.get(name)
            if v is None:
                continue
            if not (lo <= v <= hi) or (bad and v in bad):
                invalid.add(name)
        rs = 0
        im = 0
        for name in invalid:
            del sig[name]
            rs |= 1 << range_idx[name]
            meas = meas_by_sig.get(name)
            if meas is not None:
                im |= 1 << MEAS_INDEX[meas]
        n_range[r] = len(invalid)
        range_sig[r] = rs
        invalid_meas[r] = im
        pres = 0
        for meas, v in smap.apply(st.name, sig):
            mi = MEAS_INDEX[meas]
            pres |= 1 << mi
            value[r, mi] = float(v)
        present[r] = pres
