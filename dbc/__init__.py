"""The bus contract of the clutch-torque estimator: one DBC and the one codec built from it.

`DBC_PATH` is the packaged DBC; `load_database()` reads it (or another DBC) with cantools.
Production DBCs ship beside it (`opendbc/`, MIT, from commaai/opendbc): `resolve_dbc(name)` turns a
package-relative name such as ``"opendbc/hyundai_2015_ccan.dbc"`` (or its bare file name) into the
packaged file; `packaged_dbcs()` lists those names.
"""
from __future__ import annotations

from pathlib import Path

from . import _compiled  # noqa: F401,E402  (compiled kernel or plain Python: decided once, first)

PACKAGE_DIR = Path(__file__).resolve().parent
DBC_PATH = PACKAGE_DIR / "clutch_torque.dbc"


def packaged_dbcs() -> list[str]:
    """Package-relative names of the packaged DBCs ("clutch_torque.dbc", "opendbc/...")."""
    return sorted(p.relative_to(PACKAGE_DIR).as_posix() for p in PACKAGE_DIR.rglob("*.dbc"))


def resolve_dbc(name: str | Path) -> Path:
    """The file a DBC name means: an existing path as it is; else a packaged DBC by package-relative
    path or bare file name; else the path unchanged (reading it then fails with its own message)."""
    p = Path(name)
    if p.exists() or p.is_absolute():
        return p
    cand = PACKAGE_DIR / p
    if cand.is_file():
        return cand
    if len(p.parts) == 1:
        for rel in packaged_dbcs():
            if Path(rel).name == p.name:
                return PACKAGE_DIR / rel
    return p


def missing_hint(path: str | Path) -> str:
    """' (packaged DBCs: ...)' for a DBC name that is neither a file nor a packaged DBC, else ''."""
    return "" if Path(path).exists() else f" (packaged DBCs: {', '.join(packaged_dbcs())})"


def load_database(path: str | Path | None = None):
    """Load a DBC with cantools (the packaged one when `path` is None)."""
    import cantools

    return cantools.database.load_file(str(resolve_dbc(path) if path else DBC_PATH), strict=True)
