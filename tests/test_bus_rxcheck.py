"""Receive checks of the pipeline kernel's input stage (estimator/kernel/checks.py via inputs.py): CRC,
counter repeated/skipped/stuck/sequence, DLC, range, timeouts, no_e2e."""
import random

import pytest

from dbc.codec import Codec
from estimator.kernel.inputs import InputStage
from estimator.service.signal_map import load_signal_map

ENG = {"EngineSpeed": 2000.0, "EngineTorqueActual": 100.0, "AcceleratorPedal": 30.0}
CODEC = Codec()
ENG_ID = CODEC.message("EngineData").frame_id


def stage(no_e2e=False, factor=3.0) -> InputStage:
    return InputStage(CODEC, load_signal_map(), no_e2e=no_e2e, timeout_factor=factor)


def data(counter, sig=ENG, name="EngineData") -> bytes:
    return CODEC.encode(name, sig, counter)


def verdict(st, t, d, aid=ENG_ID):
    out = st.on_frame(aid, d, t)
    return st.last_verdict, out


def test_good_sequence_wraps():
    st = stage()
    for k in range(40):
        kind, out = verdict(st, k * 0.01, data(k % 16))
        assert kind == "ok" and out is not None
    assert dict(out)["omega_e"] == pytest.approx(2000.0 * 3.141592653589793 / 30)
    assert st.counts()["ok"] == 40 and st.e2e_errors == 0


def test_corrupted_crc_counted_and_rejected():
    st = stage()
    assert verdict(st, 0.0, data(0))[0] == "ok"
    bad = bytearray(data(1))
    bad[3] ^= 0x10
    kind, out = verdict(st, 0.01, bytes(bad))
    assert kind == "crc" and out is None and "EngineData: crc" in st.last_error
    assert st.counts()["crc"] == 1 and st.counts_by_message()["EngineData"]["crc"] == 1
    # the corrupted frame did not advance the counter: counter 1 is still the expected next one
    assert verdict(st, 0.02, data(1))[0] == "ok"
    assert st.e2e_errors == 1


def test_counter_repeated_skipped_stuck():
    st = stage()
    seq = [0, 1, 1, 2, 4, 4, 4, 4, 5]
    kinds = [verdict(st, i * 0.005, data(c))[0] for i, c in enumerate(seq)]
    assert kinds == ["ok", "ok", "counter_repeated", "ok", "counter_skipped",
                     "counter_repeated", "counter_stuck", "counter_stuck", "ok"]
    c = st.counts()
    assert (c["counter_repeated"], c["counter_stuck"], c["counter_skipped"], c["frames_lost"]) == (2, 2, 1, 1)


def test_counter_sequence_error():
    """Default max_delta = ceil(3.0) = 3: more lost frames than fit before a timeout is a sequence error."""
    st = stage()
    seq = [0, 1, 4, 5, 13, 14, 15, 0]
    kinds = [verdict(st, i * 0.002, data(c))[0] for i, c in enumerate(seq)]
    assert kinds == ["ok", "ok", "counter_skipped", "ok", "counter_sequence", "ok", "ok", "ok"]
    assert st.counts()["counter_sequence"] == 1 and st.counts()["frames_lost"] == 2
    assert st.e2e_errors == 2
    with pytest.raises(ValueError, match="max_delta"):
        stage(factor=16.0)


def test_frozen_sender_stays_rejected_and_times_out():
    st = stage()
    verdict(st, 0.0, data(4))
    kinds = [verdict(st, 0.01 * k, data(4))[0] for k in range(1, 10)]
    assert kinds == ["counter_repeated"] + ["counter_stuck"] * 8
    mask, names = st.timeouts(0.09)
    assert mask & (1 << st.bits["EngineData"]) and st.counts()["timeout"] == 1


def test_dlc():
    st = stage()
    kind, out = verdict(st, 0.0, data(0)[:6])
    assert kind == "dlc" and out is None and st.counts()["dlc"] == 1


def test_range_per_signal():
    """AcceleratorPedal raw 253 = 101.2 % is outside [0, 100]: only that signal is invalid. (254 / 255 are the
    DBC's error / SNA patterns: not_available, counted by the plausibility checks.)"""
    st = stage()
    spec = CODEC.message("EngineData")
    d = bytearray(data(0))
    d[6] = 253
    spec.e2e.protect(d, 0)
    kind, out = verdict(st, 0.0, bytes(d))
    out = dict(out)
    assert kind == "range" and out["pedal"] is None and out["omega_e"] > 200
    assert st.range_by_signal() == {"AcceleratorPedal": 1} and "AcceleratorPedal" in st.last_error


def test_invalid_gear_code():
    st = stage()
    sig = {"GearActual": 14, "OutputShaftSpeed": 1000.0, "GearTarget": 3}
    kind, out = verdict(st, 0.0, data(0, sig, "TransmissionOutput"), CODEC.message("TransmissionOutput").frame_id)
    out = dict(out)
    assert kind == "range" and out["gear_actual"] is None and out["gear_target"] == 3


def test_timeouts_from_now():
    st = stage()
    bit = 1 << st.bits["EngineData"]
    mask, names = st.timeouts(0.0)
    assert mask & bit and names == []          # never received: timed out, nothing newly invalid
    verdict(st, 1.000, data(0))
    assert st.timeout_of("EngineData") == pytest.approx(0.030)
    assert not st.timeouts(1.029)[0] & bit
    mask, names = st.timeouts(1.031)           # 3 x 10 ms of silence, no frame needed
    assert mask & bit and names == ["omega_e", "T_e_ecu", "pedal"]
    assert st.counts()["timeout"] == 1
    st.timeouts(1.5)
    assert st.counts()["timeout"] == 1          # one transition, not one per poll
    # after the timeout the counter only resynchronises: no skip reported
    assert verdict(st, 2.0, data(9))[0] == "ok"
    assert not st.timeouts(2.0)[0] & bit


def test_timeout_counted_without_polling():
    """The silence is seen from frame timestamps alone: live and replay count the same."""
    st = stage()
    verdict(st, 0.0, data(0))
    assert verdict(st, 0.5, data(7))[0] == "ok" and st.counts()["timeout"] == 1


def test_no_e2e_skips_crc_and_counter():
    st = stage(no_e2e=True)
    bad = bytearray(data(3))
    bad[0] ^= 0xFF
    assert verdict(st, 0.0, bytes(bad))[0] == "ok"
    assert verdict(st, 0.01, data(3))[0] == "ok"       # repeated counter not checked either
    assert st.e2e_errors == 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="timeout_factor"):
        stage(factor=0)


def test_frame_copied_onto_another_id_fails_its_crc():
    """Per-message data IDs: valid EngineData bytes sent under every other 8-byte input ID are rejected."""
    st = stage()
    for counter in range(16):
        d = data(counter)
        for m in st.messages:
            if m.name != "EngineData":
                assert verdict(st, 0.0, d, m.frame_id)[0] == "crc", (m.name, counter)


def test_fuzzed_frames_never_raise_and_add_up():
    """Random IDs, lengths, bytes, time order: no exception; every frame has exactly one outcome."""
    rng = random.Random(5)
    st = stage()
    ids = [m.frame_id for m in st.messages]
    good = 0
    for k in range(5000):
        fid = rng.choice(ids)
        spec = CODEC.message(fid)
        if rng.random() < 0.5:          # half of them well-formed, some out of sequence
            d = bytearray(rng.getrandbits(8) for _ in range(spec.length))
            spec.e2e.protect(d, k if rng.random() < 0.8 else rng.randrange(16))
            good += 1
        else:
            d = bytearray(rng.getrandbits(8) for _ in range(rng.choice((0, 1, 7, 8, 9, 12))))
        out = st.on_frame(fid, bytes(d), k * 0.003 + rng.uniform(-0.01, 0.01))
        assert (out is not None) == (st.last_verdict in ("ok", "counter_skipped", "range"))
        st.timeouts(k * 0.003)
    c = st.counts()
    rejected = sum(c[k] for k in ("dlc", "crc", "counter_repeated", "counter_stuck", "counter_sequence"))
    assert c["frames"] == 5000 == c["ok"] + rejected
    assert c["ok"] > 300 and c["crc"] > 50 and c["dlc"] > 300 and good > 2000   # each outcome exercised
