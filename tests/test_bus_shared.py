"""Helpers shared by the bus-layer tests (no tests here): shared data files, skipped when absent."""
from pathlib import Path

import pytest

import os


def _find_shared() -> Path:
    """shared/data: $CTE_SHARED_DATA, else beside the checkout (how CI lays it out), else /work/shared."""
    env = os.environ.get("CTE_SHARED_DATA")
    cands = ([Path(env)] if env else []) + [Path(__file__).resolve().parents[2] / "shared" / "data",
                                            Path("/work/shared/data")]
    return next((c for c in cands if c.is_dir()), cands[-1])


SHARED = _find_shared()


def shared_file(*parts: str) -> Path:
    """A file under shared/data; the calling test is skipped (with the reason) when it is absent.
    The production DBCs ("dbc", name) are the packaged copies (dbc/opendbc/), never skipped."""
    if parts[:1] == ("dbc",):
        from dbc import PACKAGE_DIR

        return PACKAGE_DIR.joinpath("opendbc", *parts[1:])
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared data file {p} absent")
    return p


_codecs: dict = {}


def shared_codec(name: str):
    """Codec of a packaged production DBC (dbc/opendbc/), built once per test session."""
    from dbc.codec import Codec

    p = shared_file("dbc", name)
    if name not in _codecs:
        _codecs[name] = Codec(p)
    return _codecs[name]
