"""Where the codec's message specs, derived from a DBC by cantools, are kept between processes.

`dbc.codec.Codec` builds its `MessageSpec`s (and from them the generated fast paths and the kernel's
`dbc.layout.MessageLayout`s) from a DBC read by cantools: importing cantools and parsing a DBC costs a
few hundred ms of every start-up. The specs are plain data, so the codec keeps them here as a JSON
record and, at the next start-up with the same DBC, builds from the record without cantools. The
record is a derived artefact of the same code (codec.py turns the record back into the specs it would
have built); it holds no code and no encoder.

    key = cache_key(dbc_bytes)       # changes with the DBC's bytes, codec.py and the installed cantools
    specs = read(key, convert)       # convert(record), or None (missing, unreadable; a corrupt record:
                                     #   one warning line, then as missing)
    write(key, record)               # best effort, atomic; an unwritable place is skipped silently

Bounded: a write keeps the `MAX_RECORDS` most recently used records of the directory and removes the
rest (a read marks its record used), and removes a writer's temporary file left older than an hour (a
writer killed mid-write): a DBC edited many times, or many cantools upgrades, leave no growing pile.

Where: ``$CTE_CACHE_DIR`` if set (empty: no cache at all), else systemd's ``$CACHE_DIRECTORY`` (its
first entry), else ``$XDG_CACHE_HOME`` or ``~/.cache``, each + ``/clutch-torque-estimator/codec``. A
cache that cannot be written (read-only home, ``ProtectHome=``) only means the DBC is read by cantools
as before: never an error.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
from pathlib import Path

#: bumped when the record's layout changes (codec.py's own hash covers what the specs hold)
FORMAT = 1
#: records kept per cache directory (one per DBC x codec.py x cantools; Ford's DBC makes a 700 KB record)
MAX_RECORDS = 32
#: a temporary file older than this is a dead writer's
STALE_TMP_S = 3600.0
_SUBDIR = Path("clutch-torque-estimator") / "codec"
log = logging.getLogger("dbc.codec_cache")


def cache_dir() -> Path | None:
    """The directory of the records (None: caching is off or there is no home to put it in)."""
    env = os.environ.get("CTE_CACHE_DIR")
    if env is not None:
        return Path(env) / "codec" if env else None
    systemd = os.environ.get("CACHE_DIRECTORY", "").split(":")[0]
    if systemd:
        return Path(systemd) / "codec"
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except (RuntimeError, KeyError):      # no home directory known
            return None
    return Path(base) / _SUBDIR


def _cantools_stamp() -> str:
    """Which cantools would parse the DBC (its package file and mtime), found without importing it."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("cantools")
    except (ImportError, ValueError):
        spec = None
    if spec is None or not spec.origin:
        return "no cantools"
    try:
        st = os.stat(spec.origin)
    except OSError:
        return spec.origin
    return f"{spec.origin}:{st.st_size}:{st.st_mtime_ns}"


def cache_key(dbc_bytes: bytes) -> str:
    """Hex key of the record for these DBC bytes: a new key when the DBC, codec.py (which derives the
    specs), repair.py (which reads the text as meant) or the installed cantools changes, so a stale record is
    never found."""
    h = hashlib.sha256(f"cte-codec/{FORMAT}\0".encode())
    for name in ("codec.py", "repair.py"):
        h.update(hashlib.sha256(Path(__file__).with_name(name).read_bytes()).digest())
    h.update(_cantools_stamp().encode() + b"\0")
    h.update(dbc_bytes)
    return h.hexdigest()


def _path(key: str) -> Path | None:
    d = cache_dir()
    return None if d is None else d / f"{key[:32]}.json"


def read(key: str, convert):
    """`convert(record)` of the record stored under `key`, or None when there is none. A file that is
    there but cannot be used (not JSON, another key, a shape `convert` rejects with ValueError, KeyError or
    TypeError) logs one warning line and counts as missing (the next `write` replaces it)."""
    p = _path(key)
    if p is None:
        return None
    try:
        text = p.read_bytes()
    except OSError:
        return None
    try:
        record = json.loads(text)
        if not isinstance(record, dict) or record.get("format") != FORMAT or record.get("key") != key:
            raise ValueError("not a record of this DBC")
        specs = convert(record)
        _touch(p)
        return specs
    except (ValueError, KeyError, TypeError, AttributeError) as e:     # (UnicodeDecodeError: a ValueError)
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        log.warning("ignoring unusable codec cache %s (%s: %s); reading the DBC with cantools", p,
                    type(e).__name__, why)
        return None


def write(key: str, record: dict) -> Path | None:
    """Store `record` under `key` (atomically: a reader sees the old file or the whole new one). Returns
    the path written, None where the cache is off or cannot be written (no error: the cache is optional)."""
    p = _path(key)
    if p is None:
        return None
    data = json.dumps({**record, "format": FORMAT, "key": key}, separators=(",", ":")).encode()
    tmp = p.with_name(f".{p.name}.{os.getpid()}.{threading.get_ident()}.tmp")    # one per writer
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data)
        os.replace(tmp, p)
    except OSError as e:
        log.debug("codec cache not written (%s): %s", p, e)
        try:
            tmp.unlink()
        except OSError:
            pass
        return None
    prune(p.parent, keep=p)
    return p


def _touch(p: Path) -> None:
    """Mark a record used (its mtime), for `prune`'s least-recently-used order; a read-only cache: no-op."""
    try:
        os.utime(p)
    except OSError:
        pass


def prune(directory: Path, keep: Path | None = None, max_records: int | None = None,
          now: float | None = None) -> int:
    """Remove all but the `max_records` most recently used records of `directory` (never `keep`) and dead
    writers' temporary files; returns how many files were removed. Best effort: a file another process
    removes or replaces meanwhile is skipped."""
    import time

    now = time.time() if now is None else now
    max_records = MAX_RECORDS if max_records is None else max_records
    records, removed = [], 0
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return 0
    for e in entries:
        try:
            if e.name.endswith(".tmp") and e.name.startswith("."):
                if now - e.stat().st_mtime > STALE_TMP_S:
                    os.unlink(e.path)
                    removed += 1
            elif e.name.endswith(".json") and e.is_file():
                records.append((e.stat().st_mtime, e.path))
        except OSError:
            continue
    records.sort(reverse=True)
    for _mtime, path in records[max_records:]:
        if keep is not None and Path(path) == keep:
            continue
        try:
            os.unlink(path)
            removed += 1
        except OSError:
            pass
    return removed
