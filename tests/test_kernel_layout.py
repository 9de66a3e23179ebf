"""dbc/layout.py (the one bit codec): equal to cantools on every message of our DBC and two production
DBCs (Intel + Motorola, multiplexed, up to 64 bytes), compiled and plain Python alike."""
from __future__ import annotations

import random

import pytest

from dbc import _compiled
from dbc.codec import Codec
from kernel_util import both
from test_bus_shared import shared_file

DBCS = [None, "hyundai_2015_ccan.dbc", "ford_lincoln_base_pt.dbc"]
MODES = both("dbc.layout")


def _codec(name):
    if name is None:
        return Codec()
    return Codec(shared_file("dbc", name))


@pytest.mark.parametrize("dbc", DBCS)
@pytest.mark.parametrize("label,L", MODES)
def test_decode_equals_cantools(dbc, label, L):
    codec = _codec(dbc)
    rng = random.Random(7)
    n = 0
    for spec in codec.messages:
        lay = L.MessageLayout(spec)
        cmsg = codec.db.get_message_by_frame_id(spec.frame_id)
        for _ in range(20):
            data = bytes(rng.getrandbits(8) for _ in range(spec.length))
            try:
                ref = cmsg.decode(data, decode_choices=False, scaling=True, allow_truncated=False)
            except Exception:           # cantools refuses some multiplexer values: skip those frames
                continue
            L.decode_bytes(lay, data)
            got = {s.name: s.value for s in lay.signals if s.present}
            assert got.keys() == ref.keys(), (spec.name, data.hex())
            for k, v in ref.items():
                assert got[k] == (v if abs(v) < 2 ** 53 else float(v)), (spec.name, k, data.hex(), got[k], v)
            n += 1
    assert n > 50


@pytest.mark.parametrize("dbc", DBCS)
@pytest.mark.parametrize("label,L", MODES)
def test_encode_equals_the_codec(dbc, label, L):
    """Random in-range values (and some out of range: saturated) encode to the codec's bytes."""
    codec = _codec(dbc)
    rng = random.Random(11)
    n = 0
    for spec in codec.messages:
        if any(s.mux_signal or s.is_float or s.length > 53 for s in spec.signals):
            continue            # (limits of fields wider than a double's mantissa are not exact floats)
        lay = L.MessageLayout(spec)
        for _ in range(10):
            vals = {}
            for s in lay.payload:
                lo, hi = s.lo, s.hi
                v = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo)) if hi > lo else lo
                vals[s.name] = v
                s.value = v
            c = rng.randrange(16)
            assert L.encode_bytes(lay, c) == codec.encode(spec.name, vals, c), spec.name
            n += 1
    assert n > 50


@pytest.mark.parametrize("label,L", MODES)
def test_profile2_crc_equals_cantools(label, L):
    from cantools.autosar.end_to_end import compute_profile2_crc

    rng = random.Random(3)
    for _ in range(200):
        data = bytes(rng.getrandbits(8) for _ in range(8))
        did = rng.randrange(256)
        assert L.profile2_crc_bytes(data, did) == compute_profile2_crc(data, did)


def test_build_status_is_reported():
    assert _compiled.status().startswith(("compiled", "plain Python"))
