"""Codec: fast path equal to cantools on every message (ours + production DBCs), E2E set, saturation."""
import math
import random
from pathlib import Path

import numpy as np
import pytest
from test_bus_shared import shared_codec
from cantools.autosar.end_to_end import apply_profile2_crc

from dbc.codec import Codec, DecodeError, EncodeError, UnknownMessage



@pytest.fixture(scope="module")
def codec():
    return Codec()


def _prod(name):
    return shared_codec(name)


def _random_phys(spec, cmsg, rng):
    """Random raw values inside the signal's effective range, as physical values."""
    out = {}
    for s in spec.signals:
        cs = cmsg.get_signal_by_name(s.name)
        lo = math.ceil((s.lo - s.offset) / s.scale) if s.scale > 0 else math.ceil((s.hi - s.offset) / s.scale)
        hi = math.floor((s.hi - s.offset) / s.scale) if s.scale > 0 else math.floor((s.lo - s.offset) / s.scale)
        raw = rng.randint(lo, hi)
        out[s.name] = cs.conversion.raw_to_scaled(raw, decode_choices=False)
    return out


def _check_db(codec, n, seed):
    rng = random.Random(seed)
    fast = 0
    for spec in codec.messages:
        cmsg = codec.db.get_message_by_frame_id(spec.frame_id)
        fast += spec.fast
        for _ in range(n):
            data = bytes(rng.getrandbits(8) for _ in range(spec.length))
            ours = codec.decode(spec.frame_id, data)
            theirs = cmsg.decode(data, decode_choices=False, scaling=True)
            assert ours == theirs, spec.name
            assert all(type(ours[k]) is type(theirs[k]) for k in ours), spec.name
            if cmsg.is_multiplexed():
                continue
            phys = _random_phys(spec, cmsg, rng)
            counter = rng.randrange(16)
            want = cmsg.encode(phys, scaling=True, strict=False)
            if spec.e2e is not None:
                want = bytearray(want)
                want[1] = (want[1] & 0xF0) | counter
                want = bytes(apply_profile2_crc(bytes(want), spec.e2e.ids[counter]))
            payload = {k: v for k, v in phys.items() if k in spec.payload_signals}
            assert codec.encode(spec.name, payload, counter=counter) == want, spec.name
    return fast


def test_ours_equal_to_cantools(codec):
    assert _check_db(codec, 300, 3) == len(codec.messages)  # every message on the fast path


def test_hyundai_equal_to_cantools():
    c = _prod("hyundai_2015_ccan.dbc")
    assert _check_db(c, 40, 4) > 100


def test_ford_big_endian_equal_to_cantools():
    c = _prod("ford_lincoln_base_pt.dbc")
    assert _check_db(c, 8, 5) > 300


def test_round_trip_and_e2e(codec):
    sig = {"EngineSpeed": 2500.25, "EngineTorqueActual": -120.5, "AcceleratorPedal": 40.0}
    data = codec.encode("EngineData", sig, counter=7)
    d = codec.decode(0x100, data)
    assert d["EngineDataCounter"] == 7
    assert codec.message("EngineData").e2e.check(data)
    for k, v in sig.items():
        assert d[k] == pytest.approx(v, abs=1e-9)
    assert codec.encode(0x100, sig, counter=7) == data


def test_saturation_default_and_strict(codec):
    sig = {"EngineSpeed": 99999.0, "EngineTorqueActual": -5000.0, "AcceleratorPedal": 140.0}
    before = codec.saturations["EngineSpeed"]
    d = codec.decode(0x100, codec.encode("EngineData", sig))
    assert d["EngineSpeed"] == 16383.75 and d["EngineTorqueActual"] == pytest.approx(-3276.8)
    assert d["AcceleratorPedal"] == 100.0
    assert codec.saturations["EngineSpeed"] == before + 1
    with pytest.raises(EncodeError, match="EngineSpeed"):
        codec.encode("EngineData", sig, strict=True)


@pytest.mark.parametrize("sig, match", [
    ({"EngineSpeed": 1.0, "EngineTorqueActual": 0.0}, "missing"),
    ({"EngineSpeed": 1.0, "EngineTorqueActual": 0.0, "AcceleratorPedal": 0, "Bogus": 1}, "unknown"),
    ({"EngineSpeed": float("nan"), "EngineTorqueActual": 0.0, "AcceleratorPedal": 0}, "finite"),
    ({"EngineSpeed": "x", "EngineTorqueActual": 0.0, "AcceleratorPedal": 0}, "not a number"),
])
def test_encode_errors(codec, sig, match):
    with pytest.raises(EncodeError, match=match):
        codec.encode("EngineData", sig)


def test_decode_errors(codec):
    with pytest.raises(UnknownMessage, match="0x7FF"):
        codec.decode(0x7FF, bytes(8))
    with pytest.raises(DecodeError, match="DBC length 8"):
        codec.decode(0x100, bytes(5))


def test_encode_many_equals_encode(codec):
    rng = np.random.default_rng(6)
    for spec in codec.messages:
        n = 300
        cols = {}
        for name in spec.payload_signals:
            s = spec.by_name[name]
            cols[name] = rng.uniform(s.lo - 0.1 * (s.hi - s.lo), s.hi + 0.1 * (s.hi - s.lo), n)
        counters = np.arange(n) % 16
        bulk = codec.encode_many(spec.name, cols, counters)
        for j in range(0, n, 7):
            one = codec.encode(spec.name, {k: float(v[j]) for k, v in cols.items()}, int(counters[j]))
            assert bytes(bulk[j]) == one, spec.name


def test_cycle_times_and_dbc_hash(codec):
    assert codec.message("EngineData").cycle_time == pytest.approx(0.010)
    assert codec.message("WheelSpeeds").cycle_time == pytest.approx(0.020)
    assert codec.message("EstimatorStatus").cycle_time == pytest.approx(0.100)
    assert 0 <= codec.dbc_hash8 <= 255 and len(codec.sha256) == 32


def test_invalid_choice_marks_value(codec):
    gear = codec.message("TransmissionOutput").by_name["GearActual"]
    assert not gear.in_range(14) and gear.in_range(3)


def test_bad_dbc_one_line(tmp_path):
    from dbc.codec import CodecError
    p = tmp_path / "bad.dbc"
    p.write_text("BO_ 1 X: 8 N\n SG_ A : 0|8@1+ (1,0) [0|1] \"\" N\nthis is garbage\n")
    with pytest.raises(CodecError) as e:
        Codec(p)
    assert "\n" not in str(e.value)
    with pytest.raises(CodecError, match="cannot read"):
        Codec(tmp_path / "missing.dbc")


def test_docs_table_matches_dbc(codec):
    """docs/dbc.md's message table and E2E example are the DBC's (regenerate the doc when the DBC changes)."""
    doc = (Path(__file__).resolve().parent.parent / "docs" / "dbc.md").read_text()
    for m in codec.messages:
        if m.e2e is None:       # EstimatorAuth (SecOC option): sent after each of our frames, no E2E
            row = f"| `{m.name}` | 0x{m.frame_id:03X} | {m.length} | after each of ours | {', '.join(m.senders)} |"
        else:
            row = (f"| `{m.name}` | 0x{m.frame_id:03X} | {m.length} | {round(m.cycle_time * 1000)} ms | "
                   f"{', '.join(m.senders)} | {m.e2e.e2e_data_id} (0x{m.e2e.ids[0]:02X}) |")
        assert row in doc, row
        for s in m.signals:
            assert f"| `{s.name}` | {s.start} | {s.length} |" in doc, s.name
    data = codec.encode("EngineData", {"EngineSpeed": 2000.0, "EngineTorqueActual": 100.0,
                                       "AcceleratorPedal": 30.0}, counter=5)
    assert f"`{data.hex(' ').upper()}`" in doc


def test_cp1252_and_non_strict_dbc(tmp_path):
    text = ('VERSION ""\nBU_: A\nBO_ 100 M: 2 A\n SG_ Temp : 0|8@1+ (1,-40) [-40|215] "\xb0C" A\n'
            ' SG_ Over : 4|8@1+ (1,0) [0|255] "" A\n')
    p = tmp_path / "cp.dbc"
    p.write_bytes(text.encode("cp1252"))
    c = Codec(p)
    assert c.message("M").by_name["Temp"].unit == "\u00b0C"
    assert c.warnings and "non-strict" in c.warnings[0]          # Temp and Over overlap
    assert c.decode(100, b"\x50\x00")["Temp"] == 40


def test_decode_many_and_e2e_ok_many_equal_one_by_one(codec):
    rng = np.random.default_rng(8)
    for spec in codec.messages:
        frames = rng.integers(0, 256, size=(400, spec.length), dtype=np.uint8)
        good = np.arange(400) % 3 == 0
        for j in np.flatnonzero(good) if spec.e2e is not None else ():
            buf = bytearray(frames[j].tobytes())
            spec.e2e.protect(buf, int(j) & 15)
            frames[j] = np.frombuffer(bytes(buf), dtype=np.uint8)
        cols = codec.decode_many(spec.name, frames)
        ok = codec.e2e_ok_many(spec.name, frames)
        for j in range(400):
            one = codec.decode(spec.frame_id, frames[j].tobytes())
            row = {k: v[j].item() for k, v in cols.items()}
            assert row == one and all(type(row[k]) is type(one[k]) for k in one), spec.name
            assert ok[j] == (spec.e2e is None or spec.e2e.check(frames[j].tobytes()))
        assert ok[good].all()
    with pytest.raises(DecodeError, match="shape"):
        codec.decode_many("EngineData", np.zeros((3, 4), dtype=np.uint8))


def test_decode_many_big_endian_loops():
    c = _prod("ford_lincoln_base_pt.dbc")
    m = c.message("TransData_3")
    frames = np.random.default_rng(9).integers(0, 256, size=(20, m.length), dtype=np.uint8)
    cols = c.decode_many(m.name, frames)
    assert [cols["TrnAout_W_ActlUnfilt"][j] for j in range(20)] == \
           [c.decode(m.frame_id, frames[j].tobytes())["TrnAout_W_ActlUnfilt"] for j in range(20)]


def test_fuzzed_encode_inputs_only_raise_encode_error(codec):
    rng = random.Random(12)
    values = [0, -1, 1e12, -1e12, 0.5, float("nan"), float("inf"), True, None, "3", [1], np.float32(2.5),
              np.int64(7)]
    ok = errs = 0
    for _ in range(3000):
        spec = rng.choice(codec.messages)
        names = list(spec.payload_signals) + ["Bogus", spec.crc_signal]
        sig = {n: rng.choice(values) for n in rng.sample(names, rng.randint(0, len(names)))}
        try:
            data = codec.encode(spec.name, sig, rng.randrange(16), strict=rng.random() < 0.3)
            assert len(data) == spec.length and (spec.e2e is None or spec.e2e.check(data))
            ok += 1
        except EncodeError as e:
            assert "\n" not in str(e)
            errs += 1
    assert ok > 10 and errs > 1000      # both outcomes reached (27 valid of 3000 with this seed)
