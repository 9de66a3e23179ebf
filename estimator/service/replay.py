"""`estimator replay LOG...`: run the Pipeline over recorded frames with now = log time.

Input: any log `estimator.service.io.open_log` reads (candump in all its variants, asc, blf, trc, csv,
mf4). Several logs are replayed back to back through one pipeline (a rotated recording).
Output: the estimate + status frames as a candump `-L` log in the input log's time base (canplayer can
play it), optionally a CSV of the decoded estimates and, with SimTruth* frames in the log, the
accuracy report (`--report DIR`: table on stdout, metrics.json, figures).

Ticks: the pipeline runs its periodic grid (timeouts, status, period-mode estimates) on log time, once
up to every frame and finally up to the last timestamp of the log (our own recorded frames included),
which is exactly what the live daemon did -> a recording of `estimator run` replays bit for bit.
"""
from __future__ import annotations

import csv
import gzip
import logging
import sys
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from estimator.service.pipeline import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG, Pipeline

log = logging.getLogger("estimator.replay")

TRUTH_CLUTCH, TRUTH_DRIVELINE = "SimTruthClutch", "SimTruthDriveline"
EST_FIELDS = ("t", "step", "valid", "T_c", "T_c1", "T_c2", "T_o", "T_L")


class LogError(RuntimeError):
    """A log that cannot be read at all (missing, unreadable, not a log): one line."""


def open_log(path, channel=None):
    """Frames of one log (estimator.service.io: robust candump reader, python-can's other formats)."""
    from estimator.service import io as logio

    try:
        return logio.open_log(path, channel=channel)
    except logio.LogError as e:
        raise LogError(str(e)) from None


def _frames(path, channel, stats=None):
    from estimator.service.io import LogError as IoLogError

    try:
        src = open_log(path, channel)
        yield from src
        if stats is not None:
            stats.update(getattr(src, "stats", {}))
    except IoLogError as e:
        raise LogError(str(e)) from None
    except (OSError, ValueError, EOFError, zlib.error) as e:  # UnicodeDecodeError is a ValueError;
        raise LogError(_read_error(path, e)) from None            # EOFError/zlib.error: a broken .gz


def _read_error(path, e: BaseException) -> str:
    why = str(e).splitlines()[0] if str(e) else type(e).__name__
    if isinstance(e, EOFError):
        why = f"truncated compressed file ({why})"
    elif isinstance(e, (zlib.error, gzip.BadGzipFile)):
        why = f"corrupt compressed data ({why})"
    return f"cannot read log {path}: {why}"


class EstimateCollector:
    """Pairs ClutchTorqueEst + OutputTorqueEst of one step (same step counter) into rows."""

    def __init__(self, codec, tx_ids: dict[str, int]):
        self.codec = codec
        self.clutch_id, self.output_id = tx_ids[CLUTCH_MSG], tx_ids[OUTPUT_MSG]
        self.status_id = tx_ids[STATUS_MSG]
        self._c = codec.message(CLUTCH_MSG)
        self._o = codec.message(OUTPUT_MSG)
        self._s = codec.message(STATUS_MSG)
        self.rows: list[tuple] = []
        self.states: list[tuple[float, int]] = []
        self._pending = None

    def feed(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        if aid == self.clutch_id:
            d = self.codec.decode_spec(self._c, msg.data)
            self._pending = (msg.timestamp, d)
        elif aid == self.output_id and self._pending is not None:
            t, c = self._pending
            o = self.codec.decode_spec(self._o, msg.data)
            self._pending = None
            if c["ClutchEstStep"] != o["OutputEstStep"]:
                return
            self.rows.append((t, c["ClutchEstStep"], c["EstimateValid"] and o["OutputEstValid"],
                              c["ClutchTorqueLumpedEst"], c["Clutch1TorqueEst"], c["Clutch2TorqueEst"],
                              o["OutputShaftTorqueEst"], o["LoadTorqueEst"]))
        elif aid == self.status_id:
            d = self.codec.decode_spec(self._s, msg.data)
            self.states.append((msg.timestamp, d["EstimatorState"]))

    def arrays(self) -> dict[str, np.ndarray]:
        a = np.array(self.rows, dtype=float).reshape(-1, len(EST_FIELDS))
        out = {k: a[:, i] for i, k in enumerate(EST_FIELDS)}
        out["valid"] = out["valid"].astype(bool)
        return out


class TruthCollector:
    """SimTruthClutch + SimTruthDriveline frames -> truth arrays on the SimTruthClutch time base."""

    def __init__(self, codec):
        self.codec = codec
        self.ids = {}
        for name in (TRUTH_CLUTCH, TRUTH_DRIVELINE):
            if name in codec:
                self.ids[codec.message(name).frame_id] = name
        self.data: dict[str, list] = {TRUTH_CLUTCH: [], TRUTH_DRIVELINE: []}

    def feed(self, msg: can.Message) -> bool:
        name = self.ids.get(msg.arbitration_id)
        if name is None:
            return False
        try:
            d = self.codec.decode(msg.arbitration_id, msg.data)
        except ValueError:
            return True
        self.data[name].append((msg.timestamp, d))
        return True

    def __bool__(self) -> bool:
        return len(self.data[TRUTH_CLUTCH]) > 1 and len(self.data[TRUTH_DRIVELINE]) > 1

    def arrays(self) -> dict[str, np.ndarray]:
        c, d = self.data[TRUTH_CLUTCH], self.data[TRUTH_DRIVELINE]
        t = np.array([x[0] for x in c])
        td = np.array([x[0] for x in d])

        def col(rows, key):
            return np.array([x[1][key] for x in rows], dtype=float)

        def on_t(key):  # driveline truth onto the clutch-truth instants (linear)
            return np.interp(t, td, col(d, key))

        return {"t": t, "phase": col(c, "TrueShiftPhase"), "T_c": col(c, "TrueClutchTorqueLumped"),
                "T_c1": col(c, "TrueClutch1Torque"), "T_c2": col(c, "TrueClutch2Torque"),
                "T_o": on_t("TrueOutputShaftTorque"), "T_L": on_t("TrueLoadTorque")}


def write_csv(path, est: dict[str, np.ndarray]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EST_FIELDS)
        for row in zip(*(est[k] for k in EST_FIELDS)):
            w.writerow([f"{row[0]:.6f}", int(row[1]), int(row[2])] + [f"{v:g}" for v in row[3:]])


@dataclass
class ReplayResult:
    frames_in: int = 0
    frames_out: int = 0
    inputs: int = 0
    logs: list = field(default_factory=list)
    t_first: float | None = None
    t_last: float | None = None
    estimates: dict | None = None
    truth: dict | None = None
    metrics: dict | None = None
    pipeline: Pipeline | None = None
    log_stats: Counter = field(default_factory=Counter)

    @property
    def duration(self) -> float:
        return 0.0 if self.t_first is None else self.t_last - self.t_first


ENGINES = ("auto", "python", "compiled")


class EngineError(ValueError):
    """`--engine compiled` asked for where the compiled engine cannot run (one line: why)."""


def compiled_unavailable(pipeline: Pipeline, logs=()) -> str | None:
    """None when the compiled engine (estimator/compiled) reproduces this replay exactly, else why not."""
    try:
        from estimator.compiled._jit import HAVE_NUMBA
        from estimator.compiled.engine import supported
    except ImportError as e:        # pragma: no cover - a broken install
        return f"compiled engine not importable ({e})"
    if not HAVE_NUMBA:
        return "numba is not installed (extra `accel`)"
    why = supported(pipeline)
    if why:
        return why
    from estimator.service.io.pycan import READ_SUFFIXES, _suffix

    for path in logs:
        if _suffix(str(path)) in READ_SUFFIXES:
            return f"{path}: not a candump log (the compiled engine reads candump)"
    return None


#: frames per call of the compiled engine (its per-frame arrays are ~200 bytes a frame)
FEED_CHUNK = 1 << 18
#: logs at least this large (bytes) take the compiled engine under "auto" even when numba still has to
#: compile it (~50 s once; the reference replays ~1 MB of candump per second)
AUTO_COMPILE_BYTES = 32 << 20


def _compiled_pays_off(logs) -> bool:
    from estimator.compiled._jit import cache_warm

    if cache_warm():
        return True
    total = 0
    for path in logs:
        try:
            total += Path(path).stat().st_size
        except OSError:
            pass
    return total >= AUTO_COMPILE_BYTES


def run_replay(logs, pipeline: Pipeline, *, out_path=None, channel=None, out_channel=None,
               collect: bool = True, engine: str = "auto") -> ReplayResult:
    """Replay `logs` through `pipeline`; write the output frames to `out_path` (candump).

    `engine`: "python" = the reference per-frame Pipeline; "compiled" = the compiled batch engine
    (estimator/compiled, bit for bit the same frames; EngineError where it cannot run); "auto" = compiled
    where it can run and numba's cache is warm (or the logs are large enough to pay for compiling it),
    else python."""
    if engine not in ENGINES:
        raise EngineError(f"unknown replay engine {engine!r} (auto, python, compiled)")
    if engine != "python":
        why = compiled_unavailable(pipeline, logs)
        if why is None and engine == "auto" and not _compiled_pays_off(logs):
            why = "numba has not compiled the kernels yet and the logs are small (use --engine compiled)"
        if why is None:
            try:
                return _run_replay_compiled(logs, pipeline, out_path=out_path, channel=channel,
                                            out_channel=out_channel, collect=collect)
            except _Discontinuous as e:
                why = str(e)
                pipeline.__init__(pipeline.config, pipeline.calibration, pipeline.codec, pipeline.variant,
                                  out_codec=pipeline.out_codec)      # fresh state for the reference
        if engine == "compiled":
            raise EngineError(f"compiled replay engine unavailable: {why}")
        log.debug("replay: reference engine (%s)", why)
    res = ReplayResult(pipeline=pipeline, logs=[str(p) for p in logs])
    if out_path:
        from estimator.service.io import LogError as IoLogError, open_writer

        try:
            writer = open_writer(str(out_path))
        except IoLogError as e:
            raise LogError(str(e)) from None
    else:
        writer = None
    codec = pipeline.out_codec
    est = EstimateCollector(codec, pipeline.tx_ids) if collect else None
    truth = TruthCollector(codec) if collect else None
    on_frame = pipeline.on_frame
    out_ch = out_channel
    t_last = None
    try:
        for path in logs:
            for msg in _frames(path, channel, res.log_stats):
                res.frames_in += 1
                if out_ch is None:
                    out_ch = msg.channel if isinstance(msg.channel, str) and msg.channel else "can0"
                if t_last is None:
                    res.t_first = msg.timestamp
                t_last = msg.timestamp if t_last is None or msg.timestamp > t_last else t_last
                if truth is not None:
                    truth.feed(msg)             # and on through the pipeline, as live (ignored there)
                out = on_frame(msg)
                if out:
                    _emit(out, writer, est, out_ch, res)
        _emit(pipeline.finish(), writer, est, out_ch or "can0", res)
    except OSError as e:        # reading errors are LogErrors by now: this is the output (ENOSPC, EIO)
        raise LogError(f"cannot write {out_path}: {e.strerror or e}") from None
    finally:
        if writer is not None:
            try:
                writer.close()
            except OSError:
                pass
    res.t_last = t_last
    res.inputs = pipeline.stats["frames_input"]
    if est is not None:
        res.estimates = est.arrays()
    if truth:
        res.truth = truth.arrays()
    return res


class _Discontinuous(Exception):
    """The log's stamps jump beyond the horizon: the compiled engine leaves it to the reference."""


def _check_continuous(stamps, pipeline: Pipeline, carry: list) -> None:
    """Raise _Discontinuous if any stamp lies beyond the pipeline's horizon from the running maximum before
    it (a superset of what Pipeline treats as a discontinuity; the compiled kernel has no such rule)."""
    if not len(stamps):
        return
    t = np.round(np.asarray(stamps, dtype=float) * 1e6).astype(np.int64)
    prev = np.maximum.accumulate(t)
    before = np.empty_like(prev)
    before[0] = t[0] if carry[0] is None else carry[0]
    before[1:] = prev[:-1]
    if carry[0] is not None:
        before = np.maximum(before, carry[0])
    h = pipeline.horizon_us
    if np.any(t > before + h) or np.any(t < before - h):
        raise _Discontinuous("time stamps jump beyond timeouts.horizon (the reference engine handles that)")
    carry[0] = int(before[-1] if before[-1] > t[-1] else t[-1])


def _run_replay_compiled(logs, pipeline: Pipeline, *, out_path=None, channel=None, out_channel=None,
                         collect: bool = True) -> ReplayResult:
    """run_replay through the compiled engine: whole logs as arrays, frames out as arrays."""
    from estimator.compiled.engine import CompiledPipeline
    from estimator.compiled.outputs_batch import estimates_from_events, truth_from_frames
    from estimator.service.io import LogError as IoLogError
    from estimator.service.io import open_log_arrays
    from estimator.service.io.candump_batch import format_candump_arrays
    from estimator.service.io.frames import FrameArrays
    from estimator.service.io.pycan import WRITE_SUFFIXES, _suffix

    res = ReplayResult(pipeline=pipeline, logs=[str(p) for p in logs])
    cp = CompiledPipeline(pipeline)
    fout = writer = None
    if out_path:
        try:
            if _suffix(str(out_path)) in WRITE_SUFFIXES:
                from estimator.service.io import open_writer

                writer = open_writer(str(out_path))
            else:
                fout = open(out_path, "wb")
        except IoLogError as e:
            raise LogError(str(e)) from None
        except OSError as e:
            raise LogError(f"cannot write log {out_path}: {e.strerror or e}") from None
    out_ch = out_channel
    t_last = None
    carry = [None]              # running max stamp (us) over the logs, for _check_continuous
    outs, truth_parts = [], []
    codec = pipeline.out_codec
    truth_ids = [codec.message(n).frame_id for n in (TRUTH_CLUTCH, TRUTH_DRIVELINE) if n in codec]

    def emit(fb):
        if not len(fb):
            return
        res.frames_out += len(fb)
        if fout is not None:
            fout.write(format_candump_arrays(fb.timestamp, fb.arbitration_id, fb.is_extended, fb.data,
                                             fb.length, out_ch or "can0"))
        elif writer is not None:
            for j in range(len(fb)):
                writer.write(can.Message(timestamp=float(fb.timestamp[j]), arbitration_id=int(fb.arbitration_id[j]),
                                         is_extended_id=bool(fb.is_extended[j]), is_rx=False,
                                         data=fb.data[j, :fb.length[j]].tobytes(), channel=out_ch or "can0"))
        if collect:
            outs.append(fb)

    try:
        for path in logs:
            try:
                fa, stats, _channels = open_log_arrays(str(path), channel)
            except IoLogError as e:
                raise LogError(str(e)) from None
            except (OSError, ValueError, EOFError, zlib.error) as e:
                raise LogError(_read_error(path, e)) from None
            _check_continuous(fa.timestamp, pipeline, carry)
            res.log_stats.update(stats)
            n = len(fa)
            if n == 0:
                continue
            if res.frames_in == 0:
                res.t_first = float(fa.timestamp[0])
                if out_ch is None:
                    ch = fa.channels[int(fa.channel[0])] if fa.channels else ""
                    out_ch = ch if ch else "can0"
            res.frames_in += n
            tmax = float(fa.timestamp.max())
            t_last = tmax if t_last is None or tmax > t_last else t_last
            if collect and truth_ids:
                sel = np.isin(fa.arbitration_id, truth_ids)
                if sel.any():
                    truth_parts.append(fa.take(np.flatnonzero(sel)))
            for a in range(0, n, FEED_CHUNK):      # bounded memory: the input stage's arrays per chunk
                emit(cp.feed(fa.take(slice(a, a + FEED_CHUNK)) if n > FEED_CHUNK else fa))
        if t_last is not None:
            emit(cp.finish(t_last))
    except OSError as e:        # reading errors are LogErrors by now: this is the output (ENOSPC, EIO)
        raise LogError(f"cannot write {out_path}: {e.strerror or e}") from None
    finally:
        for f in (fout, writer):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass
        cp.write_back()
    from estimator.compiled._jit import mark_warm

    mark_warm()
    res.t_last = t_last
    res.inputs = pipeline.stats["frames_input"]
    if collect:
        if outs:
            t_out = np.concatenate([fb.timestamp for fb in outs])
            aid = np.concatenate([fb.arbitration_id for fb in outs])
            data = np.concatenate([fb.data for fb in outs])
        else:
            t_out, aid, data = np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 8), np.uint8)
        res.estimates = estimates_from_events(codec, pipeline.tx_ids, t_out, aid, data)
        if truth_parts:
            res.truth = truth_from_frames(codec, FrameArrays.concat(truth_parts))
    return res


def _emit(frames, writer, est, channel, res) -> None:
    res.frames_out += len(frames)
    for m in frames:
        m.channel = channel
        if writer is not None:
            writer.write(m)
        if est is not None:
            est.feed(m)


def report(res: ReplayResult, out_dir, title: str = "", plots: bool = True) -> str:
    """Accuracy table (returned), metrics.json and figures in out_dir (truth needed)."""
    from estimator.evaluate import evaluate
    from estimator import report as rep

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res.metrics = evaluate(res.truth, res.estimates)
    rep.write_json(res.metrics, out_dir / "metrics.json")
    if plots:
        try:
            rep.plot_figures(res.truth, res.estimates, out_dir)
        except ImportError:
            print("note: matplotlib not installed (extra `plot`): no figures", file=sys.stderr)
    return rep.format_table(res.metrics, title=title or None)
