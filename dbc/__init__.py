"""The bus contract of the clutch-torque estimator: one DBC and the one codec built from it.

`DBC_PATH` is the packaged DBC; `load_database()` reads it (or another DBC) with cantools.
"""
from __future__ import annotations

from pathlib import Path

from . import _compiled  # noqa: F401  (compiled kernel or plain Python: decided once, first)

DBC_PATH = Path(__file__).with_name("clutch_torque.dbc")


def load_database(path: str | Path | None = None):
    """Load a DBC with cantools (the packaged one when `path` is None)."""
    import cantools

    return cantools.database.load_file(str(path or DBC_PATH), strict=True)
