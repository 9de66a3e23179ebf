"""Output side of the compiled replay, vectorised: encode the kernel's output events, collect estimates and
the simulator's truth, write the estimates CSV.

    aid, ext, data, length = encode_events(pipeline, ev_kind, ev_t, ev_counter, ev_vals)
    est = estimates_from_events(pipeline.out_codec, pipeline.tx_ids, ev_t, aid, data)   # EstimateCollector.arrays()
    states = states_from_events(pipeline.out_codec, pipeline.tx_ids, ev_t, aid, data)   # EstimateCollector.states
    truth = truth_from_frames(pipeline.out_codec, fa)                                   # TruthCollector (or None)
    write_csv_arrays(path, est)                                                         # replay.write_csv

Events (in output order): ``ev_kind`` 0 ClutchTorqueEst, 1 OutputTorqueEst, 2 EstimatorStatus; ``ev_t`` the
frame's timestamp; ``ev_counter`` the alive counter `Pipeline._frame` passes to the codec; ``ev_vals``
(m, 6) the signal values in the order of `EVENT_SIGNALS` (unused columns ignored). Byte for byte what
`Pipeline._frame` sends (`Codec.encode_many` per message, saturations counted as `encode` counts them).
"""
from __future__ import annotations

import numpy as np

from estimator.service.pipeline import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG

EV_CLUTCH, EV_OUTPUT, EV_STATUS = 0, 1, 2
EVENT_MESSAGES = (CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG)
EVENT_SIGNALS = (
    ("EstimateValid", "ClutchEstStep", "ClutchTorqueLumpedEst", "Clutch1TorqueEst", "Clutch2TorqueEst"),
    ("OutputEstValid", "OutputEstStep", "OutputShaftTorqueEst", "LoadTorqueEst"),
    ("EstimatorState", "EstimatorVariant", "InputTimeoutMask", "E2EErrorCount", "DbcHash", "CalibrationHash"),
)
EST_FIELDS = ("t", "step", "valid", "T_c", "T_c1", "T_c2", "T_o", "T_L")
TRUTH_CLUTCH, TRUTH_DRIVELINE = "SimTruthClutch", "SimTruthDriveline"


def encode_events(pipeline, ev_kind, ev_t, ev_counter, ev_vals):
    """(arbitration_id int64, is_extended bool, data uint8 (m, max(8, length)), length int64) of the events."""
    codec = pipeline.out_codec
    ev_kind = np.asarray(ev_kind, dtype=np.int8)
    ev_counter = np.asarray(ev_counter, dtype=np.int64)
    ev_vals = np.asarray(ev_vals, dtype=np.float64)
    m = ev_kind.shape[0]
    specs = [codec.message(name) for name in EVENT_MESSAGES]
    width = max([8] + [s.length for s in specs])
    aid = np.zeros(m, dtype=np.int64)
    length = np.zeros(m, dtype=np.int64)
    data = np.zeros((m, width), dtype=np.uint8)
    for k, (name, spec, sigs) in enumerate(zip(EVENT_MESSAGES, specs, EVENT_SIGNALS)):
        rows = np.flatnonzero(ev_kind == k)
        if rows.shape[0] == 0:
            continue
        cols = {s: ev_vals[rows, j] for j, s in enumerate(sigs)}
        cols.update({s: np.zeros(rows.shape[0]) for s in spec.payload_signals if s not in cols})  # RxDropCount: 0 in replay
        data[rows, :spec.length] = codec.encode_many(name, cols, ev_counter[rows])
        aid[rows] = pipeline.tx_ids[name]
        length[rows] = spec.length
    return aid, aid > 0x7FF, data, length


def _collector_roles(tx_ids, aid):
    """EstimateCollector.feed's elif chain: clutch, else output, else status."""
    aid = np.asarray(aid, dtype=np.int64)
    is_c = aid == tx_ids[CLUTCH_MSG]
    is_o = (aid == tx_ids[OUTPUT_MSG]) & ~is_c
    is_s = (aid == tx_ids[STATUS_MSG]) & ~is_c & ~is_o
    return is_c, is_o, is_s


def estimates_from_events(out_codec, tx_ids, ev_t, aid, data) -> dict:
    """`EstimateCollector.arrays()` of the frames (aid, data) stamped ev_t, fed in order."""
    ev_t = np.asarray(ev_t, dtype=np.float64)
    data = np.asarray(data, dtype=np.uint8)
    is_c, is_o, _ = _collector_roles(tx_ids, aid)
    seq = np.flatnonzero(is_c | is_o)
    # an output frame pairs with the clutch frame just before it among clutch/output frames (the pending
    # one); an output frame without one pending changes nothing
    if seq.shape[0] > 1:
        pair = is_o[seq[1:]] & is_c[seq[:-1]]
        oi = seq[1:][pair]
        ci = seq[:-1][pair]
    else:
        oi = ci = np.zeros(0, dtype=np.int64)
    cs, os_ = out_codec.message(CLUTCH_MSG), out_codec.message(OUTPUT_MSG)
    c = out_codec.decode_many(CLUTCH_MSG, data[ci, :cs.length].reshape(-1, cs.length))
    o = out_codec.decode_many(OUTPUT_MSG, data[oi, :os_.length].reshape(-1, os_.length))
    keep = c["ClutchEstStep"] == o["OutputEstStep"]
    valid = np.where(c["EstimateValid"] != 0, o["OutputEstValid"], c["EstimateValid"])[keep]
    cols = (ev_t[ci][keep], c["ClutchEstStep"][keep], valid, c["ClutchTorqueLumpedEst"][keep],
            c["Clutch1TorqueEst"][keep], c["Clutch2TorqueEst"][keep], o["OutputShaftTorqueEst"][keep],
            o["LoadTorqueEst"][keep])
    out = {k: np.asarray(v, dtype=float) for k, v in zip(EST_FIELDS, cols)}
    out["valid"] = out["valid"].astype(bool)
    return out


def states_from_events(out_codec, tx_ids, ev_t, aid, data) -> list:
    """`EstimateCollector.states`: [(timestamp, EstimatorState)] of the status frames."""
    _, _, is_s = _collector_roles(tx_ids, aid)
    rows = np.flatnonzero(is_s)
    spec = out_codec.message(STATUS_MSG)
    d = out_codec.decode_many(STATUS_MSG, np.asarray(data, dtype=np.uint8)[rows, :spec.length]
                              .reshape(-1, spec.length))
    return list(zip(np.asarray(ev_t, dtype=np.float64)[rows].tolist(), d["EstimatorState"].tolist()))


def truth_from_frames(out_codec, fa) -> dict | None:
    """`TruthCollector` fed with every frame of `fa` -> its arrays(), or None when it holds no truth."""
    ids = {}
    for name in (TRUTH_CLUTCH, TRUTH_DRIVELINE):
        if name in out_codec:
            ids[out_codec.message(name).frame_id] = name
    aid = np.asarray(fa.arbitration_id, dtype=np.int64)
    length = np.asarray(fa.length, dtype=np.int64)
    ts = np.asarray(fa.timestamp, dtype=np.float64)
    fdata = np.asarray(fa.data, dtype=np.uint8)
    got: dict[str, tuple] = {}
    for fid, name in ids.items():
        spec = out_codec.message(name)
        rows = np.flatnonzero((aid == fid) & (length >= spec.length))   # shorter: DecodeError, skipped
        if spec._dec is not None:
            # the generated decoder reads the signals from the first `length` bytes only
            cols = out_codec.decode_many(name, fdata[rows, :spec.length])
        else:                                   # cantools: row by row, exactly as the collector
            keep, dec = [], []
            for r in rows.tolist():
                try:
                    dec.append(out_codec.decode(fid, bytes(fdata[r, :length[r]])))
                    keep.append(r)
                except ValueError:
                    pass
            rows = np.asarray(keep, dtype=np.int64)
            cols = {s.name: np.asarray([d[s.name] for d in dec]) for s in spec.signals}
        got[name] = (ts[rows], cols)
    c = got.get(TRUTH_CLUTCH)
    d = got.get(TRUTH_DRIVELINE)
    if c is None or d is None or c[0].shape[0] <= 1 or d[0].shape[0] <= 1:
        return None
    t, cc = c
    td, dc = d

    def col(cols, key):
        return np.asarray(cols[key], dtype=float)

    return {"t": t.copy(), "phase": col(cc, "TrueShiftPhase"), "T_c": col(cc, "TrueClutchTorqueLumped"),
            "T_c1": col(cc, "TrueClutch1Torque"), "T_c2": col(cc, "TrueClutch2Torque"),
            "T_o": np.interp(t, td, col(dc, "TrueOutputShaftTorque")),
            "T_L": np.interp(t, td, col(dc, "TrueLoadTorque"))}


def _format_column(a, fmt: str) -> list:
    """`fmt % float(v)` of every value, formatted once per distinct bit pattern (-0.0 and NaNs kept)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    u, inv = np.unique(a.view(np.uint64), return_inverse=True)
    strs = np.array([fmt % v for v in u.view(np.float64).tolist()], dtype=object)
    return strs[inv.reshape(-1)].tolist()


def write_csv_arrays(path, est: dict) -> None:
    """The bytes of `replay.write_csv(path, est)` (csv module, \\r\\n lines): t as %.6f, step and valid
    as ints (truncated, as int()), the torques as %g (f"{v:g}" is the same formatting)."""
    t = np.asarray(est["t"], dtype=np.float64).tolist()
    cols = [["%.6f" % v for v in t],
            _format_column(np.trunc(np.asarray(est["step"], dtype=np.float64)), "%d"),
            _format_column(np.asarray(est["valid"]).astype(np.float64), "%d")]
    cols += [_format_column(est[k], "%g") for k in EST_FIELDS[3:]]
    body = "\r\n".join(map(",".join, zip(*cols)))
    with open(path, "w", newline="") as f:
        f.write(",".join(EST_FIELDS) + "\r\n")
        if body:
            f.write(body + "\r\n")
