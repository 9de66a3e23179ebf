"""Optional numba JIT for the compiled engine (same source either way).

The kernels are written in a numba-compatible subset of Python (scalar float math, float64/int64 numpy
arrays for state and parameters, no Python objects in the loops). With numba importable they are
compiled with ``numba.njit(cache=True)``; otherwise the very same functions run as plain Python (slow,
same results). ``CTE_NO_NUMBA=1`` forces the pure-Python path (parity tests).

numba's on-disk cache is keyed on the source file of each jitted function only, so a kernel would keep
an old, inlined callee from another module: a hash of this package's sources is kept next to the cache
and the cache files are dropped when it changes.
"""
from __future__ import annotations

import os

HAVE_NUMBA = False
if not os.environ.get("CTE_NO_NUMBA"):
    try:  # pragma: no cover - depends on the optional extra "accel"
        import numba as _numba

        HAVE_NUMBA = True
    except ImportError:  # pragma: no cover
        HAVE_NUMBA = False


SOURCES_DIGEST = ""


def _sources_digest() -> str:
    import hashlib
    from pathlib import Path

    h = hashlib.sha256()
    for f in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _drop_stale_cache() -> None:
    from pathlib import Path

    global SOURCES_DIGEST
    SOURCES_DIGEST = digest = _sources_digest()
    cache = Path(__file__).resolve().parent / "__pycache__"
    stamp = cache / "numba_sources.sha256"
    try:
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")) + list(cache.glob("compiled-*.ok")):
            f.unlink()
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # read-only install: numba falls back to its own cache location/behaviour
        pass


if HAVE_NUMBA:
    _drop_stale_cache()


def njit(fn=None, *, inline: bool = False):
    """``numba.njit(cache=True)`` when numba is available, else the function unchanged.

    ``inline=True``: numba-IR inlining (``inline="always"``) for small helpers called in the hot loops: a
    real call costs an NRT incref + decref of every array argument (atomic operations, ~10 ns each),
    which dominated the pipeline kernel before its helpers were inlined."""
    if fn is None:
        return lambda f: njit(f, inline=inline)
    if HAVE_NUMBA:
        if inline:
            return _numba.njit(cache=True, inline="always")(fn)
        return _numba.njit(cache=True)(fn)
    return fn


def _host_key() -> str:
    """numba version + this CPU (name and features: numba's cache is only valid for the CPU it was
    compiled for; a VM with another CPU model recompiles) + the package's sources."""
    import hashlib

    import llvmlite.binding as llvm

    key = f"{_numba.__version__}|{llvm.get_host_cpu_name()}|{llvm.get_host_cpu_features().flatten()}|" \
          f"{SOURCES_DIGEST}"
    return hashlib.sha256(key.encode()).hexdigest()[:16]


def _marker():
    from pathlib import Path

    return Path(__file__).resolve().parent / "__pycache__" / f"compiled-{_host_key()}.ok"


def cache_warm() -> bool:
    """True when the compiled engine has run on this CPU with these sources (numba's on-disk cache then
    holds its kernels: the next use loads them in well under a second instead of compiling)."""
    if not HAVE_NUMBA:
        return False
    try:
        return _marker().exists()
    except Exception:       # pragma: no cover - llvmlite without the host queries
        return False


def mark_warm() -> None:
    """Called after a compiled run: its kernels are in numba's cache for this CPU."""
    if not HAVE_NUMBA:
        return
    try:
        m = _marker()
        m.parent.mkdir(exist_ok=True)
        m.touch()
    except Exception:       # read-only install: auto then decides by log size only
        pass


__all__ = ["HAVE_NUMBA", "cache_warm", "mark_warm", "njit"]
