"""Compiled batch engine of the service (optional, numba): the replay's fast path.

See docs/service.md "Compiled replay". Everything here is pure (arrays in, arrays out); the shell that
reads logs and writes results is estimator/service/replay.py.
"""
