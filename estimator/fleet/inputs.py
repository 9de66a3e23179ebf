"""INPUTS of `estimator fleet replay` -> the jobs: one per log, or one per recording the manifest names.

An INPUT is a log file, a directory (searched recursively for log files), a glob, or a manifest (CSV or
JSON: one row per log with `path` and optionally `car`, `variant`, `config`, `calibration`, `recording`
and any other column, carried into the table as text). Paths and URLs go through fsspec (`file://`,
`memory://`, `s3://`, ... as installed). Local paths are made absolute; a manifest's relative paths are
relative to the manifest.

Rotated recordings are only ever what a manifest says: rows with the same `recording` value are one
recording, replayed back to back through one pipeline in the manifest's order (as `estimator replay
a.log b.log` does). Logs of different rows are never joined by a guess.
"""
from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass

from estimator.errors import EXIT_CONFIG, EstimatorError

#: suffixes of the log files a directory is searched for (a .gz of each too); csv only when it sniffs
#: as python-can's CSV (a manifest or any other table is not a log)
LOG_SUFFIXES = (".log", ".candump", ".asc", ".blf", ".trc", ".mf4", ".db", ".csv")
MANIFEST_KEYS = ("path", "car", "variant", "config", "calibration", "recording")
PYCAN_CSV_HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
GLOB_CHARS = "*?["


class InputError(EstimatorError):
    """A bad INPUT or manifest (one line, exit 2)."""

    def __init__(self, message: str):
        super().__init__(message, code=EXIT_CONFIG)


@dataclass(frozen=True)
class Job:
    """One unit of work: a log, or the files of one recording in order, with the settings it names."""
    files: tuple
    car: str = ""
    variant: str = ""
    config: str = ""
    calibration: str = ""
    recording: str = ""
    extra: tuple = ()                     # (column, value) pairs of other manifest columns
    source: str = ""                      # where it was named (manifest:line) for error messages

    @property
    def path(self) -> str:
        return self.files[0]

    @property
    def sort_key(self) -> tuple:
        return (self.path, self.recording, self.variant, self.config, self.calibration, self.car)


def is_url(s: str) -> bool:
    return "://" in s


def normalize(s: str) -> str:
    """A local path made absolute (file:// stripped); a URL as fsspec spells it."""
    if s.startswith("file://"):
        s = s[len("file://"):]
    if not is_url(s):
        return os.path.abspath(os.path.expanduser(s))
    import fsspec

    fs, p = fsspec.core.url_to_fs(s)
    return fs.unstrip_protocol(p)


def fs_of(s: str):
    import fsspec

    return fsspec.core.url_to_fs(s)


def _is_log_name(name: str) -> bool:
    n = name.lower()
    if n.endswith(".gz"):
        n = n[:-3]
    return n.endswith(LOG_SUFFIXES)


def _head(fs, path: str, n: int = 4096) -> str:
    with fs.open(path, "rb") as f:
        return f.read(n).decode("utf-8", "replace")


def _is_manifest(fs, path: str) -> bool:
    n = path.lower()
    if n.endswith(".json"):
        return True
    if not n.endswith(".csv"):
        return False
    try:
        lines = _head(fs, path).splitlines()
    except OSError:
        return False
    first = lines[0] if lines else ""
    return "path" in [c.strip().lower() for c in first.split(",")]


def _is_log_file(fs, path: str) -> bool:
    if not _is_log_name(path):
        return False
    if path.lower().endswith(".csv"):
        try:
            return _head(fs, path).startswith(PYCAN_CSV_HEADER)
        except OSError:
            return False
    return True


def _join(base_dir: str, p: str) -> str:
    if is_url(p) or os.path.isabs(os.path.expanduser(p)):
        return p
    if is_url(base_dir):
        return base_dir.rstrip("/") + "/" + p
    return os.path.join(base_dir, p)


def read_manifest(url: str) -> list[Job]:
    """The jobs of a manifest (CSV with a header, or JSON: a list of objects or {"logs": [...]})."""
    fs, path = fs_of(url)
    try:
        with fs.open(path, "rb") as f:
            text = f.read().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read manifest {url}: {getattr(e, 'strerror', None) or e}") from None
    name = url
    base = url.rsplit("/", 1)[0] if is_url(url) else os.path.dirname(os.path.abspath(url))
    rows: list[tuple[str, dict]] = []
    if path.lower().endswith(".json"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"manifest {name}, line {e.lineno}: not JSON ({e.msg})") from None
        items = doc.get("logs") if isinstance(doc, dict) else doc
        if not isinstance(items, list):
            raise InputError(f"manifest {name}: expected a list of logs (or {{\"logs\": [...]}})")
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise InputError(f"manifest {name}, log {i + 1}: expected an object with a \"path\"")
            rows.append((f"{name}, log {i + 1}", {str(k).strip().lower(): item[k] for k in item}))
    else:
        reader = csv.DictReader(io.StringIO(text))
        if not reader.fieldnames or "path" not in [f.strip().lower() for f in reader.fieldnames]:
            raise InputError(f"manifest {name}: no `path` column in its header line")
        for row in reader:
            rows.append((f"{name}, line {reader.line_num}",
                         {str(k).strip().lower(): v for k, v in row.items() if k is not None}))
    jobs: list[Job] = []
    recordings: dict[str, list] = {}
    for where, row in rows:
        p = str(row.get("path") or "").strip()
        if not p:
            raise InputError(f"{where}: empty path")
        vals = {k: ("" if row.get(k) is None else str(row.get(k)).strip()) for k in MANIFEST_KEYS}
        for k in ("config", "calibration"):
            if vals[k]:
                vals[k] = normalize(_join(base, vals[k]))
        extra = tuple(sorted((k, "" if v is None else str(v)) for k, v in row.items()
                             if k not in MANIFEST_KEYS and k))
        job = Job((normalize(_join(base, p)),), vals["car"], vals["variant"], vals["config"],
                  vals["calibration"], vals["recording"], extra, where)
        if job.recording:
            recordings.setdefault(job.recording, []).append(job)
        else:
            jobs.append(job)
    for rec, parts in recordings.items():
        first = parts[0]
        for j in parts[1:]:
            for k in ("car", "variant", "config", "calibration"):
                if getattr(j, k) != getattr(first, k):
                    raise InputError(f"{j.source}: recording {rec!r}: {k} {getattr(j, k)!r} differs from "
                                     f"{getattr(first, k)!r} of its first file ({first.source})")
        jobs.append(Job(tuple(j.path for j in parts), first.car, first.variant, first.config,
                        first.calibration, rec, first.extra, first.source))
    return jobs


def expand(inputs: list[str], manifests: list[str] = (), exclude: str | None = None) -> tuple[list[Job], list[str]]:
    """Jobs of every INPUT (sorted, duplicates once) and notes (a glob or directory without logs)."""
    jobs: list[Job] = []
    notes: list[str] = []
    excl = normalize(exclude).rstrip("/") + "/" if exclude else None

    def keep(p: str) -> bool:
        return not (excl and p.startswith(excl))

    for m in manifests:
        jobs += read_manifest(m)
    for raw in inputs:
        s = normalize(raw)
        try:
            fs, path = fs_of(s)
        except (ValueError, ImportError) as e:
            raise InputError(f"{raw}: {e}") from None
        if any(c in raw for c in GLOB_CHARS):
            found = sorted(p for p in fs.glob(path) if fs.isfile(p) and _is_log_file(fs, p))
            found = [fs.unstrip_protocol(p) if is_url(s) else p for p in found]
            found = [p for p in found if keep(p)]
            if not found:
                notes.append(f"{raw}: matched no log file")
            jobs += [Job((p,), source=raw) for p in found]
        elif fs.isdir(path):
            found = sorted(p for p in fs.find(path) if _is_log_file(fs, p))
            found = [fs.unstrip_protocol(p) if is_url(s) else p for p in found]
            found = [p for p in found if keep(p)]
            if not found:
                notes.append(f"{raw}: no log files in the directory")
            jobs += [Job((p,), source=raw) for p in found]
        elif fs.isfile(path) and _is_manifest(fs, path):
            jobs += read_manifest(s)
        else:       # a log (an unreadable or missing one becomes a row with its error)
            jobs.append(Job((s,), source=raw))
    seen = set()
    out = []
    for j in sorted(jobs, key=lambda j: j.sort_key):
        k = (j.files, j.variant, j.config, j.calibration, j.car)
        if k not in seen:
            seen.add(k)
            out.append(j)
    return out, notes
