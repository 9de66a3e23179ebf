"""The fleet's result table: one row per log (or recording), fixed columns, sorted by path; Parquet
(pyarrow) and CSV, written atomically (a checkpoint while the fleet runs, the final table at the end).
Column meanings: docs/fleet-replay.md, "The result table"."""
from __future__ import annotations

import csv
import io
import math

from estimator.evaluate import TORQUE_SIGNALS
from estimator.fleet.summary import ACC_WINDOWS, STATS
from estimator.kernel.contract import KIND_NAMES

TABLE = "fleet.parquet"
CSV = "fleet.csv"
TIMINGS = "fleet_timings.csv"

S, I, F, B = "string", "int64", "float64", "bool"
COLUMNS: list[tuple[str, str]] = [
    ("path", S), ("recording", S), ("files", I), ("file_list", S), ("car", S), ("variant", S), ("config", S),
    ("calibration", S), ("content_hash", S), ("settings_hash", S), ("status", S), ("error", S), ("note", S),
    ("out_log", S), ("bytes", I), ("duration_s", F), ("frames_in", I), ("frames_input", I),
    ("frames_rejected", I), ("frames_ignored", I), ("frames_own", I), ("late_frames", I),
    ("time_outliers", I), ("time_jumps", I), ("resumes", I), ("resets", I), ("frames_out", I),
    ("rx_frames", I)] + [("rx_" + k, I) for k in KIND_NAMES] + [
    ("rx_by_message", S), ("reader_counts", S), ("saturations", S), ("estimates", I), ("valid_share", F)] + [
    (f"{k}_{s}", F) for k in TORQUE_SIGNALS for s in STATS] + [
    ("has_truth", B), ("truth_valid_share", F)] + [
    (f"{k}_{m}", F) for k in TORQUE_SIGNALS
    for m in [f"nrmse_{w}" for w in ACC_WINDOWS] + ["rmse_all", "max_err_all"]]
NAMES = [c for c, _ in COLUMNS]
TYPES = dict(COLUMNS)


def _need():
    import pyarrow as pa

    return pa


def sort_rows(rows: list[dict]) -> list[dict]:
    return sorted(rows, key=lambda r: (r.get("path") or "", r.get("recording") or "", r.get("variant") or "",
                                       r.get("config") or "", r.get("calibration") or "", r.get("car") or "",
                                       r.get("settings_hash") or ""))


def columns_of(rows: list[dict]) -> list[tuple[str, str]]:
    """The fixed columns, then the manifest's own (meta_*) in name order."""
    meta = sorted({k for r in rows for k in r if k.startswith("meta_")})
    return COLUMNS + [(m, S) for m in meta]


def _clean(v, typ):
    if v is None:
        return None
    if typ == F:
        v = float(v)
        return None if math.isnan(v) else v
    if typ == I:
        return int(v)
    if typ == B:
        return bool(v)
    return str(v)


def to_arrow(rows: list[dict]):
    pa = _need()
    cols = columns_of(rows)
    types = {S: pa.string(), I: pa.int64(), F: pa.float64(), B: pa.bool_()}
    data = {name: [_clean(r.get(name), typ) for r in rows] for name, typ in cols}
    return pa.table(data, schema=pa.schema([(n, types[t]) for n, t in cols]))


def parquet_bytes(rows: list[dict]) -> bytes:
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(to_arrow(rows), buf, compression="zstd")
    return buf.getvalue()


def _fmt(v, typ) -> str:
    v = _clean(v, typ)
    if v is None:
        return ""
    if typ == B:
        return "true" if v else "false"
    return repr(v) if typ == F else str(v)


def csv_bytes(rows: list[dict]) -> bytes:
    cols = columns_of(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([n for n, _ in cols])
    for r in rows:
        w.writerow([_fmt(r.get(n), t) for n, t in cols])
    return buf.getvalue().encode()


def read_rows(data: bytes) -> list[dict]:
    """Rows of a table written by parquet_bytes (a resume's previous results)."""
    import pyarrow.parquet as pq

    return pq.read_table(io.BytesIO(data)).to_pylist()


def timings_bytes(timings: list[dict]) -> bytes:
    buf = io.StringIO()
    keys = ["path", "worker", "pid", "start", "stop", "cpu", "rss_mb", "skipped"]
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for t in sorted(timings, key=lambda t: t.get("start", 0.0)):
        w.writerow(t)
    return buf.getvalue().encode()
