"""What one replay leaves in the fleet table, computed as its output frames stream out (bounded memory).

    s = LogSummary(pipeline)                 # before run_replay (taps the SimTruth frames)
    run_replay(logs, pipeline, out_path=..., collect=False, sink=s)
    s.finish(); s.columns()                  # {column: value} of the estimates and the accuracy

Estimates: the ClutchTorqueEst + OutputTorqueEst frames of one step, decoded as `estimator replay --csv`
decodes them (the same quantised values), a block at a time with the codec's vectorised decoder, read
straight from the compiled kernel's packed output records (run_replay hands a sink with `records` them:
np.frombuffer with a structured dtype, no Python object per frame; the plain-Python kernel's tuples are
packed into the same records first). Per
estimate the valid share and, over the valid estimates, count / mean / std / min / max (running sums,
merged per block: the same numbers whatever the block boundaries of one log are, since those are fixed).

Accuracy (logs with SimTruthClutch + SimTruthDriveline frames): `estimator.evaluate.evaluate`'s metrics
by its one streaming form, estimator.evaluate_stream.StreamEval (as `estimator replay --report`) — truth
on the SimTruthClutch instants, driveline truth interpolated onto them (each instant handed on once the
driveline sample after it has come), each truth instant takes the latest estimate at or before it (causal
zero-order hold), scale = peak |truth| of the log, windows all / shift (torque or inertia phase +- 0.5 s) /
steady. What is held is bounded by StreamEval's block (8192 truth instants, ~80 s at 100 Hz, ~0.5 MB)
plus one replay block, whatever the length of the log.
The lags (StreamEval can give them: running cross-correlation sums) are left out of the table for their
cost.
"""
from __future__ import annotations

import math
import struct

import numpy as np

from estimator.evaluate import TORQUE_SIGNALS
from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG
from estimator.kernel.outputs import RECORD_HEAD

#: estimate -> (message, signal) of our frames
EST_SIGNALS = {"T_c": (CLUTCH_MSG, "ClutchTorqueLumpedEst"), "T_c1": (CLUTCH_MSG, "Clutch1TorqueEst"),
               "T_c2": (CLUTCH_MSG, "Clutch2TorqueEst"), "T_o": (OUTPUT_MSG, "OutputShaftTorqueEst"),
               "T_L": (OUTPUT_MSG, "LoadTorqueEst")}
TRUTH_CLUTCH, TRUTH_DRIVELINE = "SimTruthClutch", "SimTruthDriveline"
CLUTCH_TRUTH = {"phase": "TrueShiftPhase", "T_c": "TrueClutchTorqueLumped", "T_c1": "TrueClutch1Torque",
                "T_c2": "TrueClutch2Torque"}
DRIVELINE_TRUTH = {"T_o": "TrueOutputShaftTorque", "T_L": "TrueLoadTorque"}
ACC_WINDOWS = ("all", "shift", "steady")
STATS = ("mean", "std", "min", "max")


#: a record's head as kernel/outputs.py writes it (RECORD_HEAD bytes: t_us, ID, is_extended, data length)
_HEAD = struct.Struct("<qIBB")
assert _HEAD.size == RECORD_HEAD


def records_of(frames: list) -> tuple[bytes, int]:
    """(t_us, id, is_extended, data) tuples (the plain-Python kernel's output) as the compiled kernel's
    records: one decoding path for both."""
    pack = _HEAD.pack
    return b"".join([pack(t, i, 1 if e else 0, len(d)) + bytes(d) for t, i, e, d in frames]), len(frames)


class Records:
    """`n` records (kernel/outputs.py RECORD_HEAD) as arrays, without a Python object per frame: t (int64
    µs), ids, lens, data ((n, width) uint8: each frame's bytes, zero-padded to the longest)."""

    __slots__ = ("t", "ids", "lens", "data", "d64")

    def __init__(self, records, n: int):
        buf = np.frombuffer(records, dtype=np.uint8)
        width = int(buf[13]) if n else 0
        stride = RECORD_HEAD + width
        self.d64 = None
        if width and buf.size == n * stride and bool(np.all(buf[13::stride] == width)):
            # one length (our 8-byte messages): each record's length byte says so, so each starts at k * stride
            head = [("t", "<i8"), ("id", "<u4"), ("ext", "u1"), ("n", "u1")]
            rec = np.frombuffer(records, dtype=np.dtype(head + [("d", "u1", (width,))]), count=n)
            self.t, self.ids, self.lens, self.data = rec["t"], rec["id"], rec["n"], rec["d"]
            if width == 8:          # the data as one 64-bit word: gathered ~4x faster than 8 bytes
                self.d64 = np.frombuffer(records, dtype=np.dtype(head + [("d", "<u8")]), count=n)["d"]
            return
        offs = np.empty(n, dtype=np.int64)      # frames of several lengths (or none): offsets one by one
        o = 0
        for k in range(n):
            offs[k] = o
            o += RECORD_HEAD + records[o + 13]
        self.lens = buf[offs + 13]
        width = int(self.lens.max())
        self.t = buf[offs[:, None] + np.arange(8)].copy().view("<i8").reshape(n)
        self.ids = buf[offs[:, None] + np.arange(8, 12)].copy().view("<u4").reshape(n)
        col = np.arange(width)
        idx = np.minimum(offs[:, None] + RECORD_HEAD + col, buf.size - 1)
        self.data = np.where(col < self.lens[:, None], buf[idx], 0).astype(np.uint8)

    def of_id(self, aid: int, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which frames are of ID `aid` with at least `length` bytes (shorter ones left out: `_pair`
        counts frames by the same rule), their times and their (k, length) data."""
        sel = (self.ids == aid) & (self.lens >= length)
        if self.data.shape[1] < length or not sel.any():
            return sel, np.zeros(0, dtype=np.int64), np.zeros((0, length), dtype=np.uint8)
        if self.d64 is not None:
            return sel, self.t[sel], self.d64[sel].view(np.uint8).reshape(-1, 8)[:, :length]
        return sel, self.t[sel], self.data[sel, :length]


class _Moments:
    """count, mean, M2, min, max of a stream of numbers (Chan et al.'s pairwise update per block)."""

    __slots__ = ("n", "mean", "m2", "lo", "hi")

    def __init__(self):
        self.n, self.mean, self.m2, self.lo, self.hi = 0, 0.0, 0.0, math.inf, -math.inf

    def add(self, x: np.ndarray) -> None:
        nb = int(x.size)
        if nb == 0:
            return
        mb = float(x.mean())
        m2b = float(((x - mb) ** 2).sum())
        n = self.n + nb
        d = mb - self.mean
        self.mean += d * nb / n
        self.m2 += m2b + d * d * self.n * nb / n
        self.n = n
        self.lo = min(self.lo, float(x.min()))
        self.hi = max(self.hi, float(x.max()))

    def stats(self) -> dict:
        if self.n == 0:
            return {k: None for k in STATS}
        return {"mean": self.mean, "std": math.sqrt(self.m2 / self.n), "min": self.lo, "max": self.hi}


class TruthAccuracy:
    """evaluate()'s NRMSE / RMSE / max error / valid share per signal and window, streamed: the SimTruth
    frames aligned (driveline truth interpolated onto the clutch-truth instants, each instant waiting for the
    driveline sample after it) and scored by estimator.evaluate_stream.StreamEval (the one implementation
    of evaluate()'s metrics in a streaming pass; no lags). A stream whose time goes back stops the scoring."""

    COLUMNS = ("truth_valid_share",) + tuple(
        f"{k}_{fig}_{w}" for k in TORQUE_SIGNALS for w in ACC_WINDOWS
        for fig in (("nrmse", "rmse", "max_err") if w == "all" else ("nrmse",)))

    def __init__(self, margin: float = 0.5, block: int = 8192):
        from estimator.evaluate_stream import StreamEval

        self.eval = StreamEval(TORQUE_SIGNALS, margin=margin, lags=False, block=block)
        self.ct = np.zeros(0)                     # pending clutch truth (waits for a later driveline sample)
        self.c = {k: np.zeros(0) for k in CLUTCH_TRUTH}
        self.dt_ = np.zeros(0)                    # driveline truth still needed for interpolation
        self.d = {k: np.zeros(0) for k in DRIVELINE_TRUTH}
        self.n_clutch = self.n_driveline = 0
        self.unordered = False                    # a time base that went backwards: no accuracy
        self._last = {"est": -math.inf, "clutch": -math.inf, "driveline": -math.inf}
        self._before = None                       # the latest estimate while no truth has come
        self._metrics = None

    def _ordered(self, what: str, t: np.ndarray) -> bool:
        if t.size and (t[0] < self._last[what] or (t.size > 1 and bool(np.any(np.diff(t) < 0)))):
            self.unordered = True
        if t.size:
            self._last[what] = max(self._last[what], float(t[-1]))
        return not self.unordered

    # ------------------------------------------------------------------------------------ feeding
    def add_estimates(self, t: np.ndarray, valid: np.ndarray, values: dict) -> None:
        """(After the truth of the same block.) Before any truth only the latest estimate can hold for a
        truth instant to come: that one is kept here, not the log's estimates (a log without truth)."""
        if not self._ordered("est", t) or not t.size:
            return
        if not self.n_clutch:
            self._before = (t[-1:], valid[-1:], {k: v[-1:] for k, v in values.items()})
            return
        if self._before is not None:
            self.eval.add_estimates(*self._before)
            self._before = None
        self.eval.add_estimates(t, valid, values)

    def add_clutch(self, t: np.ndarray, values: dict) -> None:
        self.n_clutch += t.size
        if self._ordered("clutch", t):
            self.ct = np.concatenate([self.ct, t])
            for k in CLUTCH_TRUTH:
                self.c[k] = np.concatenate([self.c[k], values[k]])

    def add_driveline(self, t: np.ndarray, values: dict) -> None:
        self.n_driveline += t.size
        if self._ordered("driveline", t):
            self.dt_ = np.concatenate([self.dt_, t])
            for k in DRIVELINE_TRUTH:
                self.d[k] = np.concatenate([self.d[k], values[k]])

    def score(self, final: bool = False) -> None:
        """Hand StreamEval the clutch-truth instants the driveline truth has passed (all of them if final)."""
        t, td = self.ct, self.dt_
        if self._before is not None and t.size:         # the truth has come: the estimate before it
            self.eval.add_estimates(*self._before)
            self._before = None
        if self.unordered or not t.size or not td.size:
            return
        k = t.size if final else int(np.searchsorted(t, td[-1], side="right"))
        if not k:
            return
        tk = t[:k]
        vals = {name: self.c[name][:k] for name in ("T_c", "T_c1", "T_c2")}
        for name in DRIVELINE_TRUTH:
            vals[name] = np.interp(tk, td, self.d[name])
        self.eval.add_truth(tk, self.c["phase"][:k], vals)
        self.ct = t[k:]
        self.c = {name: v[k:] for name, v in self.c.items()}
        t_next = self.ct[0] if self.ct.size else math.inf
        j = max(int(np.searchsorted(td, t_next, side="right")) - 1, 0)     # keep the samples bracketing it
        if j:
            self.dt_ = td[j:]
            self.d = {name: v[j:] for name, v in self.d.items()}

    def held(self) -> int:
        """The most samples any buffer holds now (truth pending here or in StreamEval, estimates kept)."""
        return max(self.ct.size, self.dt_.size, self.eval.pt.size, self.eval.et.size)

    # ----------------------------------------------------------------------------------- result
    @property
    def available(self) -> bool:
        """As `estimator replay --report`: truth needs more than one frame of each SimTruth message (and
        times that never go back: a log with a restarted time base is not scored)."""
        return self.n_clutch > 1 and self.n_driveline > 1 and not self.unordered

    def columns(self) -> dict:
        """The table's accuracy columns (call once, after score(final=True); None where not available)."""
        if not self.available:
            return dict.fromkeys(self.COLUMNS)
        if self._metrics is None:
            self._metrics = self.eval.finish()
        m = self._metrics
        out = {"truth_valid_share": m["valid_fraction"]}
        for name in TORQUE_SIGNALS:
            w = m["signals"][name]["windows"]
            for win in ACC_WINDOWS:
                out[f"{name}_nrmse_{win}"] = w[win]["nrmse"]
            out[f"{name}_rmse_all"] = w["all"]["rmse"]
            out[f"{name}_max_err_all"] = w["all"]["max_err"]
        return {k: out[k] for k in self.COLUMNS}


class LogSummary:
    """The sink of one replay (run_replay(..., sink=LogSummary(pipeline))): estimate statistics and,
    where the log has truth, the accuracy."""

    def __init__(self, pipeline, margin: float = 0.5, block: int = 8192):
        codec = pipeline.out_codec
        self.codec = codec
        self.pipeline = pipeline
        self.cid, self.oid = pipeline.tx_ids[CLUTCH_MSG], pipeline.tx_ids[OUTPUT_MSG]
        self.clen, self.olen = codec.message(CLUTCH_MSG).length, codec.message(OUTPUT_MSG).length
        self.n_est = self.n_valid = 0
        self.moments = {k: _Moments() for k in TORQUE_SIGNALS}
        self.truth_ids = {}
        for name in (TRUTH_CLUTCH, TRUTH_DRIVELINE):
            if name in codec:
                m = codec.message(name)
                self.truth_ids[m.frame_id] = (name, m.length)
        if self.truth_ids:
            pipeline.tap(self.truth_ids)
        self.acc = TruthAccuracy(margin, block)
        self._pending: list = []
        self._n_pending = 0

    #: output frames gathered before they are decoded while the log has shown no truth (a car's log):
    #: the vectorised decode and the moments then run once per BATCH frames, not once per replay block
    BATCH = 16384

    def __call__(self, frames: list) -> None:
        """A block of output frames as (t_us, id, is_extended, data) tuples (the plain-Python kernel)."""
        self.records(*records_of(frames))

    def records(self, records, n: int) -> None:
        """A block of `n` output frames as the compiled kernel's records (run_replay hands them so:
        kernel/outputs.py RECORD_HEAD), read with numpy, no Python object per frame."""
        if self.pipeline.tapped and self._pending:
            self._flush()           # the estimates of the blocks before, ahead of this block's truth
        self._truth()               # (the truth frames tapped while the block was read: before its estimates)
        if self.acc.n_clutch:
            self._estimates(records, n)
        else:                       # no truth yet: nothing waits on these estimates but the statistics
            self._pending.append(records)
            self._n_pending += n
            if self._n_pending >= self.BATCH:
                self._flush()
        self.acc.score()

    def _flush(self) -> None:
        blocks, n, self._pending, self._n_pending = self._pending, self._n_pending, [], 0
        if blocks:
            self._estimates(blocks[0] if len(blocks) == 1 else b"".join(blocks), n)

    def _estimates(self, records, n: int) -> None:
        f = Records(records, n)
        c_sel, t, c_rows = f.of_id(self.cid, self.clen)
        if c_rows.shape[0] == 0:
            return
        o_sel, _t, o_rows = f.of_id(self.oid, self.olen)
        c = self.codec.decode_many(CLUTCH_MSG, c_rows)
        o = self.codec.decode_many(OUTPUT_MSG, o_rows)
        if c_rows.shape[0] != o_rows.shape[0] or not np.array_equal(c["ClutchEstStep"], o["OutputEstStep"]):
            keep_c, keep_o = _pair(c_sel, o_sel, c["ClutchEstStep"], o["OutputEstStep"])
            t = t[keep_c]
            c = {k: v[keep_c] for k, v in c.items()}
            o = {k: v[keep_o] for k, v in o.items()}
        valid = (c["EstimateValid"] != 0) & (o["OutputEstValid"] != 0)
        if "SplitEstValid" in c:    # the split's own flag (replay's `valid`: every output's flag)
            valid &= c["SplitEstValid"] != 0
        values = {k: np.asarray((c if msg == CLUTCH_MSG else o)[sig], dtype=float)
                  for k, (msg, sig) in EST_SIGNALS.items()}
        self.n_est += int(t.size)
        self.n_valid += int(valid.sum())
        for k in TORQUE_SIGNALS:
            self.moments[k].add(values[k][valid])
        if self.truth_ids:
            self.acc.add_estimates(t / 1e6, valid, values)

    def _truth(self) -> None:
        tapped = self.pipeline.tapped
        if not tapped:
            return
        got = list(tapped)
        tapped.clear()
        for aid, (name, length) in self.truth_ids.items():
            sel = [(t, d) for t, i, d in got if i == aid and len(d) >= length]
            if not sel:
                continue
            t = np.array([x[0] for x in sel])
            rows = np.frombuffer(b"".join(d[:length] for _t, d in sel), dtype=np.uint8).reshape(len(sel), length)
            dec = self.codec.decode_many(name, rows)
            if name == TRUTH_CLUTCH:
                self.acc.add_clutch(t, {k: np.asarray(dec[s], dtype=float) for k, s in CLUTCH_TRUTH.items()})
            else:
                self.acc.add_driveline(t, {k: np.asarray(dec[s], dtype=float) for k, s in DRIVELINE_TRUTH.items()})

    def finish(self) -> None:
        if self.pipeline.tapped and self._pending:
            self._flush()
        self._truth()
        self._flush()
        self.acc.score(final=True)

    def columns(self) -> dict:
        out = {"estimates": self.n_est, "valid_share": self.n_valid / self.n_est if self.n_est else None}
        for k in TORQUE_SIGNALS:
            for s, v in self.moments[k].stats().items():
                out[f"{k}_{s}"] = v
        out["has_truth"] = self.acc.available
        out.update(self.acc.columns())
        return out


def _pair(c_sel: np.ndarray, o_sel: np.ndarray, c_step, o_step):
    """Indices of the clutch/output frames (`c_sel`, `o_sel`: which frames of the block are each) that
    pair (an output frame with the clutch frame just before it, same step), as replay's
    EstimateCollector pairs them."""
    keep_c, keep_o = [], []
    ci = oi = 0
    pending = None
    for is_c, is_o in zip(c_sel.tolist(), o_sel.tolist()):
        if is_c:
            pending = ci
            ci += 1
        elif is_o:
            if pending is not None and c_step[pending] == o_step[oi]:
                keep_c.append(pending)
                keep_o.append(oi)
            pending = None
            oi += 1
    return np.array(keep_c, dtype=np.int64), np.array(keep_o, dtype=np.int64)
