"""`estimator replay LOG...`: run the pipeline kernel over recorded frames with now = log time.

Input: any log `estimator.service.io.open_log` reads (candump in all its variants, asc, blf, trc, csv,
mf4). Several logs are replayed back to back through one pipeline (a rotated recording).
Output: the estimate + status frames as a candump `-L` log in the input log's time base (canplayer can
play it), optionally a CSV of the decoded estimates and, with SimTruth* frames in the log, the accuracy
report (`--report DIR`: table on stdout, metrics.json, figures).

One path for every format: candump logs are scanned from their bytes straight into the kernel
(io/candump_scan.py, compiled with the kernel; plain Python reads them with the candump reader, same
frames); python-can formats go through python-can's readers, message by message. Output frames leave the
kernel in blocks and are written and decoded as they come (bounded memory: nothing is kept unless the
caller collects estimates).

Ticks: the pipeline runs its periodic grid (timeouts, status, period-mode estimates) on log time, once
up to every frame and finally up to the end of the log's time base (our own recorded frames included),
which is exactly what the live daemon did -> a recording of `estimator run` replays bit for bit.
"""
from __future__ import annotations

import gzip
import io
import logging
import zlib
from array import array
from collections import Counter
from itertools import islice
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING


from estimator.errors import LogError  # noqa: F401 - one tree (estimator/errors.py); replay's callers catch it
from estimator.kernel.contract import CLUTCH_MSG, OUTPUT_MSG, STATUS_MSG
from estimator.kernel.pipeline import Pipeline

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

log = logging.getLogger("estimator.replay")

TRUTH_CLUTCH, TRUTH_DRIVELINE = "SimTruthClutch", "SimTruthDriveline"
EST_FIELDS = ("t", "step", "valid", "T_c", "T_c1", "T_c2", "T_o", "T_L")
#: each frame's own flags (valid = all): ClutchTorqueEst.EstimateValid, OutputTorqueEst.OutputEstValid,
#: ClutchTorqueEst.SplitEstValid (T_c1, T_c2; EstimateValid on an output DBC without it)
FRAME_VALID_FIELDS = ("valid_c", "valid_o", "valid_s", "valid_l")
#: bytes of a candump log read per block
BLOCK = 1 << 22
#: bytes of a block scanned before the kernel's output is written (whole lines): the output frames of a
#: slice die young (few thousand tuples), so the garbage collector never walks them in a full collection
#: (a whole block's output, ~80,000 tuples, cost ~7 % of the replay's CPU)
SLICE = 1 << 16


def open_log(path, channel=None):
    """Frames of one log (estimator.service.io: robust candump reader, python-can's other formats)."""
    from estimator.service import io as logio

    try:
        return logio.open_log(path, channel=channel)
    except logio.LogError as e:
        raise LogError(str(e)) from None


def _read_error(path, e: BaseException) -> str:
    why = str(e).splitlines()[0] if str(e) else type(e).__name__
    if isinstance(e, EOFError):
        why = f"truncated compressed file ({why})"
    elif isinstance(e, (zlib.error, gzip.BadGzipFile)):
        why = f"corrupt compressed data ({why})"
    return f"cannot read log {path}: {why}"


# ------------------------------------------------------------------------------------ collectors
CSV_HEADER = ",".join(EST_FIELDS) + "\r\n"


def csv_row(r) -> str:
    """One estimate row (EST_FIELDS order) as a CSV line: t with µs, step, valid, torques with %g."""
    return f"{r[0]:.6f},{int(r[1])},{int(r[2])},{r[3]:g},{r[4]:g},{r[5]:g},{r[6]:g},{r[7]:g}\r\n"


class EstimateCollector:
    """Pairs ClutchTorqueEst + OutputTorqueEst of one step (same step counter) into rows: kept in compact
    columns (8 bytes a value: `arrays()`, EST_FIELDS + each frame's own flag FRAME_VALID_FIELDS), and/or
    handed to `sink(row)` (EST_FIELDS) as they come (`keep=False`: only that, nothing grows with the log)."""

    def __init__(self, codec, tx_ids: dict[str, int], outputs: tuple | None = None, *, sink=None,
                 keep: bool = True):
        """`outputs`: which outputs the bus gives (T_c, T_c1/T_c2, T_o: the pipeline core's has_T_c,
        has_T_c12, has_T_o; default all); a row is `valid` when every one of those is (docs/conventions.md:
        an output not available is never valid and does not count)."""
        self.codec = codec
        self.need = tuple(outputs) if outputs is not None else (True, True, True)
        self.clutch_id, self.output_id = tx_ids[CLUTCH_MSG], tx_ids[OUTPUT_MSG]
        self.status_id = tx_ids[STATUS_MSG]
        self._c = codec.message(CLUTCH_MSG)
        self._o = codec.message(OUTPUT_MSG)
        self._s = codec.message(STATUS_MSG)
        self.sink = sink
        self.keep = keep
        self.cols = [array("d") for _ in EST_FIELDS + FRAME_VALID_FIELDS]
        self.state_t, self.state = array("d"), array("b")
        self.n = 0
        self._pending = None

    def feed_frame(self, t: float, aid: int, data: bytes) -> None:
        if aid == self.clutch_id:
            self._pending = (t, self.codec.decode_spec(self._c, data))
        elif aid == self.output_id and self._pending is not None:
            tc, c = self._pending
            o = self.codec.decode_spec(self._o, data)
            self._pending = None
            if c["ClutchEstStep"] != o["OutputEstStep"]:
                return
            n_c, n_s, n_o = self.need
            v_s = c.get("SplitEstValid", c["EstimateValid"])
            valid = (n_c or n_s or n_o) and (c["EstimateValid"] or not n_c) and (o["OutputEstValid"] or not n_o) \
                and (v_s or not n_s)
            row = (tc, c["ClutchEstStep"], bool(valid),
                   c["ClutchTorqueLumpedEst"], c["Clutch1TorqueEst"], c["Clutch2TorqueEst"],
                   o["OutputShaftTorqueEst"], o["LoadTorqueEst"])
            self.n += 1
            if self.sink is not None:
                self.sink(row)
            if self.keep:
                v_l = o.get("LoadEstValid", o["OutputEstValid"])
                for col, v in zip(self.cols, row + (c["EstimateValid"], o["OutputEstValid"], v_s, v_l)):
                    col.append(v)
        elif aid == self.status_id and self.keep:
            self.state_t.append(t)
            self.state.append(self.codec.decode_spec(self._s, data)["EstimatorState"])

    @property
    def states(self) -> list[tuple[float, int]]:
        return list(zip(self.state_t, self.state))

    def feed(self, msg) -> None:
        """A can.Message of our output (the live tests' listeners)."""
        self.feed_frame(msg.timestamp, msg.arbitration_id, bytes(msg.data))

    def arrays(self) -> dict[str, np.ndarray]:
        import numpy as np

        out = {k: np.array(col, dtype=float) for k, col in zip(EST_FIELDS + FRAME_VALID_FIELDS, self.cols)}
        for k in ("valid",) + FRAME_VALID_FIELDS:
            out[k] = out[k].astype(bool)
        return out


#: the SimTruth signals the report uses, per message (kept as compact columns)
_TRUTH_SIGNALS = {TRUTH_CLUTCH: ("TrueShiftPhase", "TrueClutchTorqueLumped", "TrueClutch1Torque",
                                 "TrueClutch2Torque"),
                  TRUTH_DRIVELINE: ("TrueOutputShaftTorque", "TrueLoadTorque")}


class TruthCollector:
    """SimTruthClutch + SimTruthDriveline frames -> truth arrays on the SimTruthClutch time base (compact
    columns of the signals the report uses)."""

    def __init__(self, codec):
        self.codec = codec
        self.ids = {}
        for name in (TRUTH_CLUTCH, TRUTH_DRIVELINE):
            if name in codec:
                self.ids[codec.message(name).frame_id] = name
        self.data: dict[str, dict[str, array]] = {
            name: {k: array("d") for k in ("t", *sigs)} for name, sigs in _TRUTH_SIGNALS.items()}

    def feed_frame(self, t: float, aid: int, data: bytes) -> bool:
        name = self.ids.get(aid)
        if name is None:
            return False
        try:
            d = self.codec.decode(aid, data)
        except ValueError:
            return True
        cols = self.data[name]
        cols["t"].append(t)
        for k in _TRUTH_SIGNALS[name]:
            cols[k].append(d[k])
        return True

    def feed(self, msg) -> bool:
        return self.feed_frame(msg.timestamp, msg.arbitration_id, bytes(msg.data))

    def __bool__(self) -> bool:
        return len(self.data[TRUTH_CLUTCH]["t"]) > 1 and len(self.data[TRUTH_DRIVELINE]["t"]) > 1

    def take(self) -> dict[str, dict[str, array]]:
        """The columns collected since the last take (and forget them: `replay --report` streams)."""
        out = self.data
        self.data = {name: {k: array("d") for k in cols} for name, cols in out.items()}
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        import numpy as np

        c, d = self.data[TRUTH_CLUTCH], self.data[TRUTH_DRIVELINE]
        t = np.array(c["t"], dtype=float)
        td = np.array(d["t"], dtype=float)

        def on_t(key):  # driveline truth onto the clutch-truth instants (linear)
            return np.interp(t, td, np.array(d[key], dtype=float))

        return {"t": t, "phase": np.array(c["TrueShiftPhase"], dtype=float),
                "T_c": np.array(c["TrueClutchTorqueLumped"], dtype=float),
                "T_c1": np.array(c["TrueClutch1Torque"], dtype=float),
                "T_c2": np.array(c["TrueClutch2Torque"], dtype=float),
                "T_o": on_t("TrueOutputShaftTorque"), "T_L": on_t("TrueLoadTorque")}


def write_csv(path, est: dict[str, np.ndarray]) -> None:
    """The estimates as CSV (t with µs, step, valid, torques with %g)."""
    rows = zip(*(est[k].tolist() for k in EST_FIELDS))
    with open(path, "w", newline="") as f:
        f.write(CSV_HEADER)
        f.writelines(csv_row(r) for r in rows)


class CsvSink:
    """Estimate rows written to a CSV file as they come (`replay --csv` without holding them)."""

    def __init__(self, path):
        self.path = path
        try:
            self.f = open(path, "w", newline="", buffering=1 << 20)
        except OSError as e:
            raise LogError(f"cannot write {path}: {e.strerror or e}") from None
        self.f.write(CSV_HEADER)

    def __call__(self, row) -> None:
        try:
            self.f.write(csv_row(row))
        except OSError as e:
            raise LogError(f"cannot write {self.path}: {e.strerror or e}") from None

    def close(self) -> None:
        """Close (its last buffered writes: a full disk shows here as a LogError, exit 3); idempotent."""
        f, self.f = self.f, None
        if f is not None:
            try:
                f.close()
            except OSError as e:
                raise LogError(f"cannot write {self.path}: {e.strerror or e}") from None


# ------------------------------------------------------------------------------------- outputs
class _WriteError(Exception):
    """The output could not be written (ENOSPC, EIO): the OSError inside."""


class _Output:
    """Where the kernel's output frames go: the log (candump text or a python-can writer) and the
    collectors, block by block."""

    def __init__(self, out_path, est, res, sink=None, truth=None, pipeline=None):
        self.est, self.res, self.sink = est, res, sink
        self.truth, self.pipeline = truth, pipeline     # SimTruth frames the pipeline tapped
        self.channel = None
        self.signer = None
        self.scored = None              # a ReportCollector (replay --report): told after each block
        self.f = self.writer = None
        self.stdout = out_path == "-"
        if self.stdout:                 # streamed: candump lines to stdout as they come
            import sys

            self.f = sys.stdout
        elif out_path:
            from estimator.service.io import LogError as IoLogError, open_writer
            from estimator.service.io.base import WRITE_SUFFIXES, _suffix

            try:
                if _suffix(str(out_path)) in WRITE_SUFFIXES:
                    self.writer = open_writer(str(out_path))
                else:
                    self.f = open(out_path, "w", encoding="ascii", newline="\n", buffering=1 << 20)
            except IoLogError as e:
                raise LogError(str(e)) from None
            except OSError as e:
                raise LogError(f"cannot write log {out_path}: {e.strerror or e}") from None

    def take(self, pipeline: Pipeline) -> None:
        """The kernel's output since the last call: where only a candump text log and/or a sink that
        reads records (`sink.records(records, n)`) want it (no collector, signer, other writer) and the
        kernel is compiled, straight from its records (no Python object per frame: kernel/outputs.py
        take_records), else as frames()."""
        rec_sink = getattr(self.sink, "records", None) if self.sink is not None else None
        if (self.f is None and rec_sink is None) or (self.sink is not None and rec_sink is None) \
                or self.writer is not None or self.signer is not None or self.est is not None \
                or self.scored is not None or not _fast_scan():
            self.frames(pipeline.take_frames())
            return
        self._feed_truth()
        records, n = pipeline.take_records()
        if not n:
            return
        self.res.frames_out += n
        if self.f is not None:
            from estimator.service.io.candump_scan import format_records

            try:
                self.f.write(format_records(records, n, self.channel or "can0"))
            except OSError as e:
                raise _WriteError(e) from None
        if rec_sink is not None:
            rec_sink(records, n)

    def _feed_truth(self) -> None:
        if self.truth is not None and self.pipeline.tapped:     # decoded block by block, not held as frames
            feed = self.truth.feed_frame
            for t, aid, data in self.pipeline.tapped:
                feed(t, aid, data)
            self.pipeline.tapped.clear()

    def frames(self, frames: list) -> None:
        self._feed_truth()
        if not frames:
            if self.scored is not None:
                self.scored.block()
            return
        if self.signer is not None:
            frames = self.signer.tuples(frames)
        try:
            self._write(frames)
        except OSError as e:
            raise _WriteError(e) from None
        finally:
            if self.scored is not None:
                self.scored.block()

    def _write(self, frames: list) -> None:
        self.res.frames_out += len(frames)
        ch = self.channel or "can0"
        if self.f is not None:
            from estimator.service.io.candump_scan import format_frames

            self.f.write(format_frames(frames, ch))
        elif self.writer is not None:
            import can

            for t_us, aid, ext, data in frames:
                self.writer.write(can.Message(timestamp=t_us / 1e6, arbitration_id=aid, is_extended_id=ext,
                                              is_rx=False, data=data, channel=ch))
        if self.est is not None:
            feed = self.est.feed_frame
            for t_us, aid, _ext, data in frames:
                feed(t_us / 1e6, aid, data)
        if self.sink is not None:
            self.sink(frames)

    def close(self) -> None:
        """Close the output (its last buffered writes: a full disk shows here); raises _WriteError."""
        err = None
        for f in (self.f, self.writer):
            if f is not None:
                try:
                    f.flush() if self.stdout else f.close()
                except OSError as e:
                    err = err or e
        self.f = self.writer = None
        if err is not None:
            raise _WriteError(err)


@dataclass
class ReplayResult:
    frames_in: int = 0
    frames_out: int = 0
    inputs: int = 0
    logs: list = field(default_factory=list)
    estimates: dict | None = None
    truth: dict | None = None
    metrics: dict | None = None
    pipeline: Pipeline | None = None
    log_stats: Counter = field(default_factory=Counter)
    scored: object | None = None        # run_replay(score=True): a report_stream.ReportCollector

    @property
    def has_truth(self) -> bool:
        """The log had SimTruth frames to score (collected arrays or the streamed report)."""
        return self.truth is not None or (self.scored is not None and self.scored.has_truth)

    @property
    def n_estimates(self) -> int:
        """Estimate rows decoded from our output (collected or streamed)."""
        if self.estimates is not None:
            return len(self.estimates["t"])
        return self.scored.n_est if self.scored is not None else 0

    @property
    def duration(self) -> float:
        """Seconds of log covered by the pipeline's time base(s)."""
        return self.pipeline.covered if self.pipeline is not None else 0.0


def run_replay(logs, pipeline: Pipeline, *, out_path=None, channel=None, out_channel=None,
               collect: bool = True, progress=None, csv_path=None, signer=None, sink=None,
               score: bool = False) -> ReplayResult:
    """Replay `logs` through `pipeline`; write the output frames to `out_path` (candump, or a python-can
    format by its extension). `collect`: keep the decoded estimates (and SimTruth frames) for a report
    (compact columns: they grow with the log); `csv_path`: write the estimates there as they come (held
    nowhere). Without either, nothing grows with the log. `progress(done_bytes, total_bytes)` is called
    after each block of a log, if given. `signer` (estimator.service.secoc.Signer): an EstimatorAuth frame
    after each of our frames. `sink(frames)`, if given, is called with each block of output frames as they
    are written ((t_us, id, is_extended, data) tuples; bounded-memory summaries, estimator/fleet); a sink
    with a `records` method is given the compiled kernel's records instead where the output allows
    (`sink.records(records, n)`: kernel/outputs.py RECORD_HEAD; tuples otherwise).
    `score`: what `report()` needs, collected in bounded memory as the log streams (res.scored, the metrics
    and the figures' series: estimator/service/report_stream.py) instead of the whole series."""
    res = ReplayResult(pipeline=pipeline, logs=[str(p) for p in logs])
    codec = pipeline.out_codec
    core = pipeline.core
    rows = CsvSink(csv_path) if csv_path else None
    truth = TruthCollector(codec) if collect or score else None
    scored = None
    row_sink = rows
    if score:
        from estimator.service.report_stream import ReportCollector

        scored = ReportCollector(truth)
        row_sink = scored.row if rows is None else (lambda r: (rows(r), scored.row(r)))
    est = EstimateCollector(codec, pipeline.tx_ids, (core.has_T_c, core.has_T_c12, core.has_T_o), sink=row_sink,
                            keep=collect) if collect or row_sink else None
    if truth is not None and truth.ids:
        pipeline.tap(truth.ids)
    out = _Output(out_path, est, res, sink, truth if truth is not None and truth.ids else None, pipeline)
    out.channel = out_channel
    out.signer = signer
    out.scored = scored
    rx0 = pipeline.n_frames_rx
    sizes = [_size(p) for p in logs]
    done = 0
    try:
        for path, size in zip(logs, sizes):
            src = open_log(path, channel)
            if src.format == "candump" and _fast_scan() and str(path) != "-":
                src.close()
                _replay_candump(str(path), pipeline, channel, out, res, progress, done, sum(sizes))
            elif src.format == "candump" and str(path) != "-":     # plain Python
                src.close()
                _replay_candump_text(str(path), pipeline, channel, out, res)
            else:       # python-can formats, stdin (then each frame's output at once)
                _replay_messages(src, path, pipeline, out, res, 1 if str(path) == "-" else 0x4000)
            done += size
            if progress is not None:
                progress(done, sum(sizes))
        pipeline.finish_raw()
        out.take(pipeline)
        out.close()
        if rows is not None:
            rows.close()
    except _WriteError as w:
        e = w.args[0]
        if isinstance(e, BrokenPipeError):     # `--out - | head`: the reader left (the CLI exits 0)
            raise e from None
        raise LogError(f"cannot write {out_path}: {e.strerror or e}") from None
    finally:
        try:
            out.close()             # (after an error: whatever it was, it is the one reported)
        except _WriteError:
            pass
        if rows is not None:
            try:
                rows.close()        # (after an error: whatever it was, it is the one reported)
            except LogError:
                pass
    res.frames_in = pipeline.n_frames_rx - rx0
    res.inputs = pipeline.n_frames_input
    if est is not None and collect:
        res.estimates = est.arrays()
    if truth is not None:
        for t, aid, data in pipeline.tapped:
            truth.feed_frame(t, aid, data)
        pipeline.tapped.clear()
        if scored is not None:
            scored.finish()
            res.scored = scored
        elif truth:
            res.truth = truth.arrays()
    return res


def _size(path) -> int:
    try:
        return Path(path).stat().st_size
    except OSError:
        return 0


def _fast_scan() -> bool:
    """The byte scanner only where it is compiled (plain Python reads faster with the reader's regex)."""
    from dbc import _compiled

    return _compiled.compiled()


def _replay_messages(src, path, pipeline: Pipeline, out: _Output, res: ReplayResult, block: int,
                     it=None) -> None:
    """A log through python-can messages (python-can formats; stdin; `it`: these messages of `src`'s);
    the output is passed on every `block` frames."""
    from estimator.service.io import LogError as IoLogError

    take = pipeline.take_message
    n = 0
    it = iter(src) if it is None else it
    while True:
        try:
            msg = next(it)
        except StopIteration:
            break
        except IoLogError as e:
            raise LogError(str(e)) from None
        except (OSError, ValueError, EOFError, zlib.error) as e:     # UnicodeDecodeError is a ValueError
            raise LogError(_read_error(path, e)) from None
        if out.channel is None:
            out.channel = msg.channel if isinstance(msg.channel, str) and msg.channel else "can0"
        take(msg)
        n += 1
        if n % block == 0:
            out.take(pipeline)
    res.log_stats.update(getattr(src, "stats", {}))
    out.take(pipeline)


def _replay_candump_text(path: str, pipeline: Pipeline, channel, out: _Output, res: ReplayResult) -> None:
    """A candump log through the candump reader (plain Python: its regex is faster there than the byte
    scanner): the common log-format lines straight into the kernel (CandumpReader.messages(raw): no message
    object each), the others as messages, in order; the output is passed on every 0x4000 frames."""
    from estimator.kernel.contract import F_EXTENDED
    from estimator.service.io.candump import CandumpReader

    try:
        f = (io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8", errors="replace")
             if path.lower().endswith(".gz") else open(path, "r", encoding="utf-8", errors="replace"))
    except OSError as e:
        raise LogError(f"cannot open log {path}: {e.strerror or e}") from None
    reader = CandumpReader(f, channel=channel, name=path, close_file=True)
    take_raw = pipeline.take_raw
    n = 0

    def raw(ts_ns: int, ch: str, aid: int, ext: bool, data: bytes) -> None:
        nonlocal n
        if out.channel is None:
            out.channel = ch or "can0"
        # the stamp as take_message takes a reader's message (timestamp = ns / 1e9), in whole µs
        take_raw(round(ts_ns / 1_000_000_000 * 1e6), aid, F_EXTENDED if ext else 0, data, len(data))
        n += 1
        if n % 0x4000 == 0:
            out.take(pipeline)

    _replay_messages(reader, path, pipeline, out, res, 0x4000, reader.messages(raw))


def _head_lines(head: bytes, n: int) -> bytes:
    """The bytes of `head` up to its n-th newline byte (all of it if fewer): decoded, with CR and CR LF
    turned into LF, its first n lines are those of the whole block (a newline byte ends any UTF-8
    sequence; a CR only adds line ends), without decoding the whole 4 MiB block (~10-20 ms a log)."""
    k = 0
    for _ in range(n):
        k = head.find(b"\n", k) + 1
        if not k:
            return head
    return head[:k]


def _replay_candump(path: str, pipeline: Pipeline, channel, out: _Output, res: ReplayResult, progress,
                    done: int, total: int) -> None:
    """A candump log scanned from its bytes into the kernel (io/candump_scan.py); other lines through
    the reader's own code, in order."""
    from estimator.service.io.candump import CandumpReader, _lines_of
    from estimator.service.io.candump_scan import CandumpScan

    reader = CandumpReader(io.StringIO(""), channel=channel, name=path)
    state = {"slow": 0}
    take = pipeline.take_message

    def slow(pipe, line: bytes) -> None:
        text = line.decode("utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n")
        for msg in reader.parse_lines(text, scan.lines + state["slow"]):
            if out.channel is None and scan.first_channel is None:      # the first frame of the replay
                out.channel = msg.channel if isinstance(msg.channel, str) and msg.channel else "can0"
            take(msg)
        state["slow"] = reader.lineno - scan.lines

    scan = CandumpScan(slow, channel.encode() if channel else None)
    try:
        f = gzip.open(path, "rb") if path.lower().endswith(".gz") else open(path, "rb")
    except OSError as e:
        raise LogError(f"cannot open log {path}: {e.strerror or e}") from None
    try:
        with f:
            head = f.read(BLOCK)
            first = _head_lines(head, 200).decode("utf-8", "replace").replace("\r\n", "\n").replace("\r", "\n")
            reader.begin(list(islice(_lines_of(first), 200)))
            rest = b""
            block = head
            n_read = len(head)
            while True:
                data = rest + block
                if block:
                    cut = data.rfind(b"\n") + 1
                else:
                    cut = len(data)
                pos = 0
                while pos < cut:            # slices of whole lines (ending after a \n, or at cut)
                    stop = data.rfind(b"\n", pos, min(pos + SLICE, cut)) + 1
                    if stop <= pos:
                        stop = data.find(b"\n", pos + SLICE, cut) + 1 or cut
                    scan.scan(pipeline, data, pos, stop)
                    if out.channel is None and scan.first_channel is not None:
                        out.channel = scan.first_channel.decode("ascii") or "can0"
                    out.take(pipeline)
                    pos = stop
                rest = data[cut:]
                if progress is not None and block:
                    progress(done + n_read, total)
                if not block:
                    break
                block = f.read(BLOCK)
                n_read += len(block)
    except (OSError, EOFError, zlib.error, ValueError) as e:      # (a write error is a _WriteError)
        raise LogError(_read_error(path, e)) from None
    scan.flush_channels()
    st = reader.stats
    if scan.other_channel:
        st["other_channel"] += scan.other_channel
    for ch, k in scan.channels.items():
        reader.channels[ch.decode("ascii")] += k
    reader.finish(lines=scan.lines + state["slow"], frames=scan.frames + reader.frames)
    res.log_stats.update(st)


def report(res: ReplayResult, out_dir, title: str = "", plots: bool = True) -> str:
    """Accuracy table (returned), metrics.json and figures in out_dir (truth needed): from the streamed
    collector where run_replay(score=True) made one, else from the collected arrays."""
    import sys

    from estimator import report as rep
    from estimator.evaluate import evaluate

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = res.scored
    res.metrics = sc.metrics() if sc is not None else evaluate(res.truth, res.estimates)
    rep.write_json(res.metrics, out_dir / "metrics.json")
    if plots:
        try:
            if sc is not None:          # bounded series (min/max envelopes, spans)
                from estimator.plot import write_figures

                write_figures(sc.plot_data(), out_dir)
            else:
                rep.plot_figures(res.truth, res.estimates, out_dir)
        except ImportError:
            print("note: matplotlib not installed (extra `plot`): no figures", file=sys.stderr)
    return rep.format_table(res.metrics, title=title or None)
