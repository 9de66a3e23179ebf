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


def _drop_stale_cache() -> None:
    import hashlib
    from pathlib import Path

    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(here.glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    digest = h.hexdigest()
    cache = here / "__pycache__"
    stamp = cache / "numba_sources.sha256"
    try:
        if stamp.exists() and stamp.read_text().strip() == digest:
            return
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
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


def cache_warm(module: str, function: str) -> bool:
    """True when numba's on-disk cache next to this package holds a compiled `module.function` for the
    current sources (stale files were dropped at import), i.e. its first use will not compile."""
    if not HAVE_NUMBA:
        return False
    from pathlib import Path

    cache = Path(__file__).resolve().parent / "__pycache__"
    return any(cache.glob(f"{module}.{function}-*.nbi"))


__all__ = ["HAVE_NUMBA", "cache_warm", "njit"]
