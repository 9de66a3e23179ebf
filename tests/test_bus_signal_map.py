"""Signal maps: unit conversion, our default map, the Hyundai map end to end, the Ford map's check output."""
import math

import cantools
import pytest
from test_bus_shared import shared_codec, shared_file

from dbc.codec import Codec
from estimator.kernel.inputs import InputStage
from estimator.service.signal_map import (
    MEASUREMENTS, SignalMapError, check_signal_map, format_problems, load_signal_map, packaged_maps,
    parse_signal_map,
)



def prod_dbc(name):
    return shared_file("dbc", name)


def test_packaged_maps():
    assert {"ours", "hyundai_2015_ccan", "ford_lincoln_base_pt"} <= set(packaged_maps())


def test_ours_maps_everything_and_checks_clean():
    """`ours` maps every measurement but the optional TCU clutch commands; `ours_cmd` maps those too. Both check
    clean (an unmapped optional input is no warning) and check-config says whether the friction law can run."""
    from estimator.service.signal_map import OPTIONAL, format_problems

    smap = load_signal_map()
    assert set(smap.mappings) == set(MEASUREMENTS) - set(OPTIONAL)
    probs = check_signal_map(smap, Codec())
    assert probs == [], [str(p) for p in probs]
    assert all(smap.capabilities().values())
    assert "clutch friction law: cannot run" in format_problems(smap, probs)
    cmd = load_signal_map("ours_cmd")
    assert set(cmd.mappings) == set(MEASUREMENTS)
    assert {n: m for n, m in cmd.mappings.items() if n not in OPTIONAL} == smap.mappings
    probs = check_signal_map(cmd, Codec())
    assert probs == [], [str(p) for p in probs]
    assert "clutch friction law: can run" in format_problems(cmd, probs)


def test_ours_conversion_to_si():
    codec = Codec()
    smap = load_signal_map()
    stage = InputStage(codec, smap)
    cases = {
        "EngineData": ({"EngineSpeed": 3000.0, "EngineTorqueActual": -50.0, "AcceleratorPedal": 40.0},
                       {"omega_e": 3000 * math.pi / 30, "T_e_ecu": -50.0, "pedal": 0.40}),
        "TransmissionOutput": ({"GearActual": 3, "OutputShaftSpeed": -120.0, "GearTarget": 4},
                               {"gear_actual": 3, "gear_target": 4, "omega_out": -4 * math.pi}),
        "WheelSpeeds": ({"WheelSpeedFL": 36.0, "WheelSpeedFR": 72.0, "WheelSpeedRL": 0.0, "WheelSpeedRR": 18.0},
                        {"v_w_fl": 10.0, "v_w_fr": 20.0, "v_w_rl": 0.0, "v_w_rr": 5.0}),
        "ChassisData": ({"BrakePressure": 12.5, "LongitudinalAccel": -3.2}, {"p_brake": 12.5e5, "a_x": -3.2}),
    }
    for msg, (sig, want) in cases.items():
        got = dict(stage.on_frame(codec.message(msg).frame_id, codec.encode(msg, sig, 0), 0.0))
        assert got.keys() == want.keys()
        for k, v in want.items():
            assert got[k] == pytest.approx(v, rel=1e-12, abs=1e-12), k
        assert all(got[k] == int(got[k]) for k in got if k.startswith("gear"))
        assert dict(smap.apply(msg, codec.decode(codec.message(msg).frame_id, codec.encode(msg, sig, 0)))) == got


def test_invalid_gear_dropped_others_kept():
    codec = Codec()
    smap = load_signal_map()
    sig = codec.decode(0x111, codec.encode("TransmissionOutput", {"GearActual": 14, "OutputShaftSpeed": 60.0,
                                                                   "GearTarget": 2}, 0))
    got = dict(smap.apply("TransmissionOutput", sig))
    assert "gear_actual" not in got and got["gear_target"] == 2
    assert got["omega_out"] == pytest.approx(2 * math.pi)
    assert smap.apply("NotMapped", sig) == []


def test_hyundai_frames_through_map():
    """Frames encoded by cantools with the Hyundai DBC come out of Codec + map as canonical SI values."""
    path = prod_dbc("hyundai_2015_ccan.dbc")
    db = cantools.database.load_file(str(path))
    codec = shared_codec("hyundai_2015_ccan.dbc")
    smap = load_signal_map("hyundai_2015_ccan")
    stage = InputStage(codec, smap, no_e2e=True)

    def full(msg, **sig):
        m = db.get_message_by_name(msg)
        vals = {s.name: (s.minimum if s.minimum is not None and s.minimum > 0 else 0) for s in m.signals}
        vals.update(sig)
        return m.frame_id, m.encode(vals, strict=False)

    frames = [
        full("EMS11", N=2400.0),
        full("EMS12", PV_AV_CAN=50.0),
        full("TCU11", N_TC=2200.0),
        full("TCU12", CUR_GR=3),
        full("WHL_SPD11", WHL_SPD_FL=54.0, WHL_SPD_FR=54.5, WHL_SPD_RL=53.0, WHL_SPD_RR=53.5),
        full("ESP12", CYL_PRES=20.0, LONG_ACCEL=1.5),
    ]
    got = {}
    for i, (fid, data) in enumerate(frames):
        out = stage.on_frame(fid, data, 0.001 * i)
        assert out is not None, stage.last_error
        got.update(out)
    assert got["omega_e"] == pytest.approx(2400 * math.pi / 30)
    assert got["omega_t"] == pytest.approx(2200 * math.pi / 30)
    assert got["pedal"] == pytest.approx(0.50, abs=0.004)        # 0.3906 %/bit
    assert got["gear_actual"] == 3
    assert got["v_w_fl"] == pytest.approx(15.0) and got["v_w_rr"] == pytest.approx(53.5 / 3.6)
    assert got["p_brake"] == pytest.approx(20e5) and got["a_x"] == pytest.approx(1.5)
    # the DBC has no cycle times; the map's give the timeouts
    assert stage.timeout_of("WHL_SPD11") == pytest.approx(0.060)
    assert stage.timeouts(0.2)[0] == sum(1 << b for b in set(stage.bits.values()))   # (messages beyond 8 share bit 7)
    probs = check_signal_map(smap, codec)
    assert [p for p in probs if p.severity == "error"] == []
    assert any(p.measurement == "omega_out" and "SMO" in p.message for p in probs)
    caps = smap.capabilities()
    assert caps["T_c"] and not caps["T_o"] and not caps["T_c1/T_c2"]
    assert any(p.severity == "info" and "TCU11" in p.message and "alive counters are checked" in p.message
               for p in probs)
    assert not any(p.severity == "info" for p in check_signal_map(smap, codec, e2e=False))


def test_ford_check_lists_what_is_missing():
    codec = shared_codec("ford_lincoln_base_pt.dbc")
    smap = load_signal_map("ford_lincoln_base_pt")
    probs = check_signal_map(smap, codec)
    errors = [p for p in probs if p.severity == "error"]
    assert [p.measurement for p in errors] == ["omega_t"]
    assert "UIO" in errors[0].message
    assert any(p.measurement == "v_w_*" for p in probs)
    text = format_problems(smap, probs)
    assert text.splitlines()[0].startswith("error: omega_t: not mapped")
    assert "T_c no" in text
    # gear remap: Ford reverse 14 -> our 15; 15 (unknown) dropped; big-endian rad/s passthrough
    m = codec.db.get_message_by_name("PowertrainData_10")
    vals = {s.name: 0 for s in m.signals}
    for raw, want in ((3, 3), (14, 15), (15, None)):
        vals["GearPos_D_Actl"] = raw
        got = dict(smap.apply(m.name, codec.decode(m.frame_id, m.encode(vals, strict=False))))
        assert got.get("gear_actual") == want
    t3 = codec.db.get_message_by_name("TransData_3")
    vals = {s.name: 0 for s in t3.signals}
    for v, want in ((123.4, 123.4), (3276.7, None)):
        vals["TrnAout_W_ActlUnfilt"] = v
        got = dict(smap.apply(t3.name, codec.decode(t3.frame_id, t3.encode(vals, strict=False))))
        assert got.get("omega_out") == (pytest.approx(want) if want is not None else None)


def test_required_by_variant():
    smap = load_signal_map("hyundai_2015_ccan")
    codec = shared_codec("hyundai_2015_ccan.dbc")
    probs = check_signal_map(smap, codec, required=("omega_e", "omega_t", "omega_out"))
    assert [p.measurement for p in probs if p.severity == "error"] == ["omega_out"]


@pytest.mark.parametrize("doc, match", [
    ({"measurements": {"omega_e": {"signal": "EngineSpeed", "unit": "rpm"}}}, "Message.Signal"),
    ({"measurements": {"omega_e": {"signal": "A.B", "unit": "furlong"}}}, "unknown unit"),
    ({"measurements": {"omega_e": {"signal": "A.B", "unit": "rpm", "factor": 2}}}, "either unit"),
    ({"measurements": {"omega_e": {"signal": "A.B", "factor": 0}}}, "factor"),
    ({"measurements": {"omega_e": {"signal": "A.B", "bogus": 1}}}, "unknown key"),
    ({"measurements": {"pedal": {"signal": "A.B", "values": {"1": 2}}}}, "only for"),
    ({"measurements": {}}, "no \\[measurements"),
    ({"nonsense": {}}, "unknown section"),
    ({"measurements": {"omega_e": {"signal": "A.B"}}, "messages": {"A": {"cycle_time": -1}}}, "cycle_time"),
    ({"measurements": {"omega_e": {"signal": "A.B"}}, "messages": {"A": {"counter": 3}}}, "signal name"),
    ({"measurements": {"omega_e": {"signal": "A.B"}}, "messages": {"A": {"period": 3}}}, "takes cycle_time"),
])
def test_malformed_maps(doc, match):
    with pytest.raises(SignalMapError, match=match):
        parse_signal_map(doc)


def test_check_errors_against_dbc(tmp_path):
    doc = {"measurements": {
        "omega_e": {"signal": "EngineData.NoSuchSignal", "unit": "rpm"},
        "omega_t": {"signal": "NoSuchMessage.TurbineSpeed", "unit": "rpm"},
        "v_w_fl": {"signal": "WheelSpeeds.WheelSpeedFL", "unit": "rpm"},
        "omega_out": {"signal": "TransmissionOutput.OutputShaftSpeed", "unit": "rad/s"},
        "speed_of_light": {"signal": "EngineData.EngineSpeed"},
    }}
    probs = check_signal_map(parse_signal_map(doc), Codec())
    txt = [str(p) for p in probs]
    assert "error: omega_e: signal EngineData.NoSuchSignal not in the DBC" in txt
    assert any("message NoSuchMessage" in t for t in txt)
    assert any(t.startswith("error: v_w_fl: unit 'rpm' is a angular_speed") for t in txt)
    assert any(t.startswith("warning: omega_out: map says 'rad/s' but the DBC gives") for t in txt)
    assert any("speed_of_light: not a canonical" in t for t in txt)


def test_unreadable_map(tmp_path):
    with pytest.raises(SignalMapError, match="cannot read"):
        load_signal_map(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[measurements\n")
    with pytest.raises(SignalMapError, match="invalid TOML") as e:
        load_signal_map(bad)
    assert "\n" not in str(e.value)


def test_kernel_input_stage_equals_the_map_on_decoded_signals():
    """The pipeline kernel's input stage (bits -> SI) gives what SignalMap.apply gives on cantools-decoded
    signals (the evaluation tools' path), on random frames of every mapped message of three DBCs."""
    import random
    rng = random.Random(3)
    for name, dbc in (("ours", None), ("hyundai_2015_ccan", "hyundai_2015_ccan.dbc"),
                      ("ford_lincoln_base_pt", "ford_lincoln_base_pt.dbc")):
        codec = Codec() if dbc is None else shared_codec(dbc)
        smap = load_signal_map(name)
        for msg in smap.messages:
            cm = codec.db.get_message_by_name(msg)
            stage = InputStage(codec, smap, no_e2e=True)
            n = 0
            for k in range(200):
                data = bytes(rng.getrandbits(8) for _ in range(cm.length))
                try:
                    sig = codec.decode(cm.frame_id, data)
                except ValueError:
                    continue
                out = stage.on_frame(cm.frame_id, data, 10.0 * k)
                assert out is not None, stage.last_error
                spec = codec.message(msg)
                valid = {s.name: v for s, v in ((spec.by_name[k2], v) for k2, v in sig.items())
                         if s.in_range(v)}
                want = smap.apply(msg, valid)
                assert [(m, v) for m, v in out if v is not None] == [(m, float(v)) for m, v in want], msg
                n += 1
            assert n > 100, msg


def test_production_alive_counters():
    """The Hyundai map names TCU11's 2-bit alive counter: repeated/skipped counted as for our own frames."""
    codec = shared_codec("hyundai_2015_ccan.dbc")
    smap = load_signal_map("hyundai_2015_ccan")
    assert smap.counters["TCU11"] == "CF_Tcu_Alive1"
    stage = InputStage(codec, smap)
    m = codec.db.get_message_by_name("TCU11")
    base = {s.name: 0 for s in m.signals}

    def tcu(k, alive):
        stage.on_frame(m.frame_id, m.encode(dict(base, CF_Tcu_Alive1=alive, N_TC=1000.0), strict=False), 0.01 * k)
        return stage.last_verdict
    kinds = [tcu(k, a) for k, a in enumerate([0, 1, 2, 3, 0, 0, 2, 3])]
    assert kinds == ["ok", "ok", "ok", "ok", "ok", "counter_repeated", "counter_skipped", "ok"]
    assert stage.counts()["frames_lost"] == 1
    # messages without a counter (EMS11) are only DLC/range/timeout checked
    ems = codec.db.get_message_by_name("EMS11")
    data = ems.encode({s.name: 0 for s in ems.signals}, strict=False)
    assert stage.on_frame(ems.frame_id, data, 0.0) is not None and stage.on_frame(ems.frame_id, data, 0.001)
    # no_e2e turns the production counters off as well
    st2 = InputStage(codec, smap, no_e2e=True)
    assert all(st2.on_frame(m.frame_id, m.encode(base, strict=False), 0.01 * k) is not None for k in range(3))
    bad = parse_signal_map({"measurements": {"omega_t": {"signal": "TCU11.N_TC", "unit": "rpm"}},
                            "messages": {"TCU11": {"counter": "NoSuch"}}})
    with pytest.raises(ValueError, match="alive counter"):
        InputStage(codec, bad)
    probs = check_signal_map(parse_signal_map({"measurements": {"omega_t": {"signal": "TCU11.N_TC", "unit": "rpm"}},
                                               "messages": {"TCU11": {"counter": "NoSuch"}}}), codec)
    assert any(p.severity == "error" and "counter NoSuch: not an unsigned" in p.message for p in probs)


def test_split_production_counter():
    """WHL_SPD11's 4-bit alive counter is two 2-bit signals (LSB first in the map): checked mod 16."""
    codec = shared_codec("hyundai_2015_ccan.dbc")
    smap = load_signal_map("hyundai_2015_ccan")
    assert smap.counters["WHL_SPD11"] == ("WHL_SPD_AliveCounter_LSB", "WHL_SPD_AliveCounter_MSB")
    assert not [p for p in check_signal_map(smap, codec) if p.severity == "error"]
    stage = InputStage(codec, smap)
    m = codec.db.get_message_by_name("WHL_SPD11")

    def whl(k, c):
        vals = {s.name: 0 for s in m.signals}
        vals.update(WHL_SPD_AliveCounter_LSB=c & 3, WHL_SPD_AliveCounter_MSB=c >> 2, WHL_SPD_FL=30.0)
        stage.on_frame(m.frame_id, m.encode(vals, strict=False), 0.02 * k)
        return stage.last_verdict

    kinds = [whl(k, c) for k, c in enumerate([14, 15, 0, 1, 1, 3, 4])]   # wraps at 16, not at 4
    assert kinds == ["ok", "ok", "ok", "ok", "counter_repeated", "counter_skipped", "ok"]


def test_fuzzed_map_documents_give_one_line_errors():
    """Random (wrong-typed) map documents: either a SignalMap or a one-line SignalMapError, nothing else."""
    import random
    rng = random.Random(2)
    values = [None, 0, -1, 1.5, float("nan"), True, "", "x", "A.B", "A.B.C", [], [1, "a"], {}, {"1": 2},
              {"signal": "A.B"}, "rpm", "gear"]
    keys = ["signal", "unit", "factor", "offset", "required", "invalid", "values", "cycle_time", "counter", "zz"]
    ok = errs = 0
    for _ in range(1500):
        entry = {rng.choice(keys): rng.choice(values) for _ in range(rng.randint(0, 4))}
        doc = {"measurements": {rng.choice(["omega_e", "pedal", "gear_actual", "x"]): entry}}
        if rng.random() < 0.3:
            doc["messages"] = {"A": {rng.choice(keys): rng.choice(values)}}
        if rng.random() < 0.1:
            doc[rng.choice(["map", "junk"])] = {}
        try:
            parse_signal_map(doc)
            ok += 1
        except SignalMapError as e:
            assert "\n" not in str(e)
            errs += 1
    assert ok >= 1 and errs > 1000      # both outcomes reached (valid documents are rare by construction)
