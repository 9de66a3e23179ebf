"""E2E profile 2: the table-driven CRC-8H2F equals cantools' on every message and random payloads."""
import random

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from dbc import load_database
from dbc.codec import Codec
from dbc.e2e import Profile2, crc8_h2f, data_id_list, profile2_crc


def test_crc8h2f_check_value():
    # AUTOSAR SWS CRC library: CRC-8H2F check value over "123456789" is 0xDF
    assert crc8_h2f(b"123456789") == 0xDF
    assert crc8_h2f(b"\x00\x00\x00\x00") == 0x12  # SWS_Crc example table
    assert crc8_h2f(b"\xF2\x01\x83") == 0xC2


def test_profile2_crc_equals_cantools_random():
    rng = random.Random(1)
    for _ in range(3000):
        n = rng.randint(2, 64)
        payload = bytes(rng.getrandbits(8) for _ in range(n))
        did = rng.getrandbits(8)
        assert profile2_crc(payload, did) == compute_profile2_crc(payload, did)


def test_every_message_protected_equal_to_cantools():
    codec = Codec()
    rng = random.Random(2)
    n_e2e = 0
    for spec in codec.messages:
        if spec.name == "EstimatorAuth":     # the SecOC PDU: its MAC is its protection (docs/dbc.md)
            assert spec.e2e is None
            continue
        assert spec.e2e is not None, f"{spec.name} carries no E2E protection"
        n_e2e += 1
        for _ in range(200):
            counter = rng.randrange(16)
            buf = bytearray(rng.getrandbits(8) for _ in range(spec.length))
            spec.e2e.protect(buf, counter)
            assert buf[1] & 0x0F == counter
            assert buf[0] == compute_profile2_crc(bytes(buf), spec.e2e.ids[counter])
            assert spec.e2e.check(bytes(buf))
            bad = bytearray(buf)
            bad[rng.randrange(1, spec.length)] ^= 1 << rng.randrange(8)
            assert not spec.e2e.check(bytes(bad))  # any single-bit error is caught by a CRC-8
    assert n_e2e == len(load_database().messages) - 1     # all but EstimatorAuth


def test_data_id_list_expansion():
    assert data_id_list(0x12) == tuple(range(0x12, 0x22))
    assert data_id_list(0x0110) == tuple((0x11 + c) & 0xFF for c in range(16))
    with pytest.raises(ValueError):
        data_id_list(70000)


def test_data_ids_distinct_per_counter_across_messages():
    codec = Codec()
    for c in range(16):
        ids = [m.e2e.ids[c] for m in codec.messages if m.e2e is not None]
        assert len(set(ids)) == len(ids), f"two messages share a data-ID byte at counter {c}"


def test_profile2_short_frame_fails_check():
    assert not Profile2(256).check(b"\x00")
