"""Pipeline (the one stepping path): timeouts, silence, status, send modes, tick independence."""
from __future__ import annotations

import hashlib

import can
import pytest

from dbc import DBC_PATH
from dbc.codec import Codec
from estimator.calibration import default_calibration_path, load_calibration
from estimator.config import load_config
from estimator.kernel.contract import STATE_SILENT
from estimator.kernel.pipeline import Pipeline

VARIANT = "paper"
CODEC = Codec()
CAL = load_calibration()
IDS = {"clutch": 0x300, "output": 0x301, "status": 0x310}


def synthetic_frames(duration: float = 3.0, seed: int = 1, truth: bool = False) -> list[can.Message]:
    """Input frames of the sensor model on a kinematic stand-in plant (fast, deterministic)."""
    from vehicle_sim.cli import iter_messages
    from vehicle_sim.results import synthetic_result
    from vehicle_sim.sensors import bus_sample_arrays

    arr = bus_sample_arrays(synthetic_result(duration, shift_at=min(1.5, duration / 2)), "production",
                            seed=seed, truth=truth)
    return list(iter_messages(arr, CODEC))


FRAMES = synthetic_frames(3.0)


def make(**over) -> Pipeline:
    o = {"estimator": {"variant": VARIANT}}
    for k, v in over.items():
        o.setdefault(k.split("__")[0], {})[k.split("__")[1]] = v
    return Pipeline(load_config(None, o), CAL, CODEC)


def shifted(frames, dt):
    return [can.Message(timestamp=m.timestamp + dt, arbitration_id=m.arbitration_id, data=m.data,
                        is_extended_id=False) for m in frames]


def run(p: Pipeline, frames, tick_every: float | None = None, until: float | None = None):
    out = []
    for m in frames:
        out += p.on_frame(m)
    if until is not None:
        t = frames[-1].timestamp if frames else 0.0
        while tick_every and t < until:
            t += tick_every
            out += p.on_tick(t)
        out += p.on_tick(until)
    return out


def decoded(out, which):
    return [(m.timestamp, CODEC.decode(m.arbitration_id, m.data)) for m in out
            if m.arbitration_id == IDS[which]]


def test_estimates_flow_pair_step_counters_and_become_valid():
    p = make()
    out = run(p, FRAMES)
    c, o = decoded(out, "clutch"), decoded(out, "output")
    assert len(c) == len(o) > 250            # 3 s at 10 ms
    assert all(a[1]["ClutchEstStep"] == b[1]["OutputEstStep"] and a[0] == b[0] for a, b in zip(c, o))
    valid = [d["EstimateValid"] for _t, d in c]
    assert valid[0] == 0 and sum(valid) > 0.8 * len(valid)
    ts = [t for t, _ in c]
    assert all(abs((b - a) - 0.010) < 1e-9 for a, b in zip(ts, ts[1:]))   # on the 10 ms grid


def test_status_every_100ms_with_hashes_variant_and_state():
    p = make()
    st = decoded(run(p, FRAMES), "status")
    ts = [t for t, _ in st]
    assert len(st) >= 28 and all(abs((b - a) - 0.1) < 1e-9 for a, b in zip(ts, ts[1:]))
    d = st[-1][1]
    assert d["DbcHash"] == hashlib.sha256(DBC_PATH.read_bytes()).digest()[0]
    assert d["CalibrationHash"] == hashlib.sha256(default_calibration_path().read_bytes()).digest()[0]
    assert d["EstimatorVariant"] == 0 and d["EstimatorState"] == 1 and d["InputTimeoutMask"] == 0


def test_one_input_silent_marks_invalid_within_one_period():
    eng = CODEC.message("EngineData").frame_id
    cut = 2.0
    frames = [m for m in FRAMES if not (m.arbitration_id == eng and m.timestamp > cut)]
    last_e = max(m.timestamp for m in frames if m.arbitration_id == eng)
    out = run(make(), frames)
    timeout = 3 * 0.010
    c = decoded(out, "clutch")
    before = [d["EstimateValid"] for t, d in c if t < last_e]
    after = [d["EstimateValid"] for t, d in c if t >= last_e + timeout + 0.010]
    assert before[-1] == 1 and after and not any(after)
    st = [d for t, d in decoded(out, "status") if t >= last_e + timeout + 0.010]
    assert st and all(d["InputTimeoutMask"] & 1 and d["EstimatorState"] == 3 for d in st)


def test_all_inputs_silent_invalid_without_a_frame_then_silence_stops_tx_and_it_resumes():
    p = make(timeouts__silence=0.5)
    first = [m for m in FRAMES if m.timestamp <= 2.0]
    last = first[-1].timestamp
    out = run(p, first, tick_every=0.001, until=last + 1.5)     # no frame at all after `last`
    c = decoded(out, "clutch")
    late = [d["EstimateValid"] for t, d in c if t >= last + 0.030 + 0.010]
    assert late and not any(late)
    assert max(m.timestamp for m in out) <= last + 0.5 + 0.010   # nothing after silence
    st = decoded(out, "status")
    assert st[-1][1]["EstimatorState"] == STATE_SILENT
    assert sum(d["EstimatorState"] == STATE_SILENT for _t, d in st) == 1
    assert p.on_tick(last + 10.0) == []                           # stays quiet
    resumed = run(p, shifted([m for m in FRAMES if m.timestamp <= 1.0], last + 10.0))
    assert decoded(resumed, "clutch") and resumed[0].timestamp < last + 10.0 + 0.03
    assert p.stats["resumes"] == 1


@pytest.mark.parametrize("mode", ["period", "every_input"])
def test_output_independent_of_how_ticks_are_called(mode):
    """The identity rests on this: ticks at any rate (or none) between frames give the same frames."""
    def frames_with_gap():
        a = [m for m in FRAMES if m.timestamp <= 1.0]
        return a + shifted([m for m in FRAMES if m.timestamp <= 1.0], 1.2)   # 0.2 s gap: timeouts
    ref = [(m.timestamp, m.arbitration_id, bytes(m.data))
           for m in run(make(tx__mode=mode), frames_with_gap(), until=2.5)]
    for every in (0.0007, 0.013, 0.25):
        p = make(tx__mode=mode)
        out = []
        fr = frames_with_gap()
        t = fr[0].timestamp
        for m in fr:
            while t + every < m.timestamp:
                t += every
                out += p.on_tick(t)
            out += p.on_frame(m)
        out += p.on_tick(2.5)
        assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in out] == ref
    assert any(d["InputTimeoutMask"] for _t, d in decoded([can.Message(timestamp=x[0], arbitration_id=x[1],
                                                                       data=x[2]) for x in ref], "status"))


def test_every_input_mode_sends_after_each_input_frame_stamped_with_it():
    p = make(tx__mode="every_input")
    out = []
    sent_after = 0
    inputs = 0
    for m in FRAMES[:600]:
        o = p.on_frame(m)
        est = [x for x in o if x.arbitration_id == IDS["clutch"] and x.timestamp == round(m.timestamp, 6)]
        inputs += 1
        sent_after += bool(est)
        out += o
    # every input frame that completes >= 1 observer step (1 ms grid, frames ~2.5 ms apart) gets one
    assert sent_after > 0.6 * inputs
    c, o = decoded(out, "clutch"), decoded(out, "output")
    assert len(c) == len(o) and all(a[1]["ClutchEstStep"] == b[1]["OutputEstStep"] for a, b in zip(c, o))


def test_period_down_to_1ms():
    out = run(make(tx__period=0.001), [m for m in FRAMES if m.timestamp < 1.0])
    ts = [t for t, _ in decoded(out, "clutch")]
    assert len(ts) > 950 and all(abs((b - a) - 0.001) < 1e-9 for a, b in zip(ts, ts[1:]))


def test_corrupted_crc_rejected_counted_in_status():
    bad = []
    for i, m in enumerate(FRAMES):
        if i % 50 == 7:
            d = bytearray(m.data)
            d[0] ^= 0xFF
            m = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id, data=bytes(d),
                            is_extended_id=False)
        bad.append(m)
    p = make()
    st = decoded(run(p, bad, until=bad[-1].timestamp + 0.1), "status")
    n_bad = len(range(7, len(FRAMES), 50))
    assert p.stats["frames_rejected"] == n_bad
    # each bad CRC is counted, and the next good frame of that message shows a skipped counter
    assert st[-1][1]["E2EErrorCount"] == p.inputs.e2e_errors == 2 * n_bad - 1
    assert any(d["EstimatorState"] == 2 for _t, d in st)          # degraded while errors come in
    ok = make()
    run(ok, FRAMES)
    assert ok.inputs.e2e_errors == 0 and ok.stats["frames_rejected"] == 0


def test_late_frame_is_taken_at_the_last_instant_and_counted():
    p = make()
    run(p, FRAMES[:100])
    t_last = FRAMES[99].timestamp
    p.on_tick(t_last + 0.05)
    late = FRAMES[100]
    assert late.timestamp < t_last + 0.05
    p.on_frame(late)
    assert p.stats["late_frames"] == 1 and p.frame_time >= late.timestamp


def test_tx_ids_overridable():
    out = run(make(tx__clutch_id=0x400, tx__output_id=0x18FF0001, tx__status_id=0x402, tx__plausibility_id=0x403),
              [m for m in FRAMES if m.timestamp < 0.5])
    ids = {m.arbitration_id for m in out}
    assert ids == {0x400, 0x18FF0001, 0x402, 0x403}
    assert all(m.is_extended_id == (m.arbitration_id > 0x7FF) for m in out)


def test_own_and_foreign_frames_are_not_inputs_and_nothing_before_first_input():
    p = make()
    assert p.on_tick(100.0) == []
    assert p.on_frame(can.Message(timestamp=1.0, arbitration_id=0x300, data=bytes(8))) == []
    assert p.on_frame(can.Message(timestamp=1.0, arbitration_id=0x123, data=bytes(8))) == []
    assert p.on_tick(5.0) == [] and p.stats["frames_own"] == 1 and p.stats["frames_ignored"] == 1


@pytest.mark.parametrize("bad", [{"tx": {"mode": "sometimes"}}, {"tx": {"period": 0.0005}},
                                 {"tx": {"clutch_id": 0x301}}, {"timeouts": {"silence": -1}}])
def test_bad_config_values_are_one_line_errors(bad):
    from estimator.config import ConfigError

    with pytest.raises(ConfigError) as e:
        load_config(None, bad)
    assert "\n" not in str(e.value)
