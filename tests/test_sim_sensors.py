"""Sensor model: DBC names/units, timing, tooth model, latency, ECU torque, accelerometer, truth."""
from __future__ import annotations

import math

import numpy as np
import pytest

import dbc
from vehicle_sim import sensors as S
from vehicle_sim.results import SimResult, synthetic_result

RPM = 60 / (2 * math.pi)


@pytest.fixture(scope="module")
def res():
    return synthetic_result(duration=6.0)


@pytest.fixture(scope="module")
def prod(res):
    return S.bus_samples(res, "production", seed=1)


def _series(samples, message, signal):
    rows = [(s.t, s.signals[signal]) for s in samples if s.message == message]
    a = np.array(rows, dtype=float)
    return a[:, 0], a[:, 1]


def _const_result(duration=2.0, **signals):
    t = np.arange(int(duration / 1e-3) + 1) * 1e-3
    base = synthetic_result(duration=duration, shift_at=None)
    sig = dict(base.signals)
    for k, v in signals.items():
        sig[k] = np.broadcast_to(np.asarray(v(t) if callable(v) else v, dtype=float), t.shape).copy()
    return SimResult(t, sig, base.meta)


def test_names_match_dbc_and_sorted(prod):
    db = dbc.load_database()
    seen = {}
    for s in prod:
        seen.setdefault(s.message, set(s.signals))
    assert set(seen) == set(S.BASE_INPUTS + S.TRUTH_MESSAGES)       # (ClutchCommand: production-cmd only)
    for m, sigs in seen.items():
        expected = {x.name for x in db.get_message_by_name(m).signals
                    if not (x.name.endswith("CRC") or x.name.endswith("Counter"))}
        assert sigs == expected, m
    t = np.array([s.t for s in prod])
    assert np.all(np.diff(t) >= 0)
    assert t[0] >= 0 and t[-1] <= 6.0


def test_values_quantised_and_in_range(prod):
    db = dbc.load_database()
    for s in prod[:3000]:
        msg = db.get_message_by_name(s.message)
        for name, v in s.signals.items():
            sd = msg.get_signal_by_name(name)
            raw = (v - sd.offset) / sd.scale
            assert abs(raw - round(raw)) < 1e-6, (name, v)
            assert sd.minimum - 1e-9 <= v <= sd.maximum + 1e-9, (name, v)
            if sd.scale == 1 and sd.offset == 0:
                assert isinstance(v, int)
    # the codec must accept every value: encode through cantools as a cross-check
    for s in prod[:200]:
        msg = db.get_message_by_name(s.message)
        full = {x.name: 0 for x in msg.signals}
        full.update(s.signals)
        msg.encode(full, strict=True)


def test_production_periods_and_jitter(prod):
    for m, period in S.PRODUCTION.periods.items():
        t = np.array([s.t for s in prod if s.message == m])
        d = np.diff(t)
        assert np.median(d) == pytest.approx(period, rel=2e-3), m
        assert d.min() > 0.5 * period and d.max() < 1.5 * period
        if S.PRODUCTION.jitter.get(m, 0) > 0:
            assert d.std() > 0.2 * S.PRODUCTION.jitter[m]  # jitter really present
        else:
            assert d.std() < 1e-9  # truth frames: clock drift only, no jitter
    starts = {m: min(s.t for s in prod if s.message == m) for m in S.PRODUCTION.periods}
    assert len({round(v, 6) for v in starts.values()}) == len(starts)  # own phase per message


def test_paper_profile_every_ms(res):
    out = S.bus_sample_arrays(res, "paper", seed=0)
    assert "ClutchCommand" not in out.messages
    for m in S.BASE_INPUTS + S.TRUTH_MESSAGES:
        d = np.diff(out.messages[m].t)
        assert np.allclose(d, 1e-3, atol=1e-12)
    # ideal sampling: engine speed equals truth at the send time up to the 0.25 rpm resolution
    ed = out.messages["EngineData"]
    truth = np.interp(ed.t, res.t, res["omega_e"]) * RPM
    assert np.max(np.abs(ed.signals["EngineSpeed"] - truth)) <= 0.125 + 1e-9


def test_deterministic_and_seed_dependent(res):
    a = S.bus_samples(res, "production", seed=7)
    b = S.bus_samples(res, "production", seed=7)
    c = S.bus_samples(res, "production", seed=8)
    assert a == b
    assert a != c


def test_units_and_shafts(res, prod):
    # EngineSpeed rpm of omega_e; OutputShaftSpeed is omega_out (before the final drive)
    # a 10 ms edge window ending 2 ms before the send time sees the truth of ~7 ms before it;
    # achieved median |error| 0.6-1.1 rpm (pitch error, edge jitter, 0.25 rpm resolution)
    for msg, sig, src, tol in [("EngineData", "EngineSpeed", "omega_e", 2.0),
                               ("TransmissionSpeeds", "InputShaft1Speed", "omega_s1", 2.0),
                               ("TransmissionSpeeds", "InputShaft2Speed", "omega_s2", 2.0),
                               ("TransmissionOutput", "OutputShaftSpeed", "omega_out", 2.0)]:
        t, y = _series(prod, msg, sig)
        truth = np.interp(t - 0.007, res.t, res[src]) * RPM
        sel = t > 0.2
        assert np.median(np.abs(y[sel] - truth[sel])) < tol, sig
    t, ped = _series(prod, "EngineData", "AcceleratorPedal")
    assert np.allclose(ped, 30.0, atol=0.2)  # pedal 0.3 -> 30 %, 0.4 %/bit


def test_wheels_driven_axle_slip_and_scale(res, prod):
    r_w = res.meta["params"]["r_w"]
    t, fl = _series(prod, "WheelSpeeds", "WheelSpeedFL")
    _, rl = _series(prod, "WheelSpeeds", "WheelSpeedRL")
    sel = t > 0.5
    # a 20 ms window ending 5 ms before the send time: compare with truth 15 ms earlier
    v_drv = np.interp(t - 0.015, res.t, res["omega_w"]) * r_w * 3.6 * (1 + S.PRODUCTION.wheel_scale_error[0])
    v_und = np.interp(t - 0.015, res.t, res["v"]) * 3.6 * (1 + S.PRODUCTION.wheel_scale_error[2])
    assert np.mean(np.abs(fl[sel] - v_drv[sel])) < 0.15
    assert np.mean(np.abs(rl[sel] - v_und[sel])) < 0.15
    assert np.mean(fl[sel] - rl[sel]) > 0.5  # 2 % drive slip + scale error on the front axle
    # rear-wheel drive swaps the axles
    rwd = S.bus_sample_arrays(res, S.PRODUCTION.replace(driven_axle="rear"), seed=1,
                              messages=["WheelSpeeds"]).messages["WheelSpeeds"]
    assert np.mean(rwd.signals["WheelSpeedRL"] - rwd.signals["WheelSpeedFL"]) > 0.0


def test_tooth_model_constant_speed_exact_without_noise():
    t = np.arange(0, 2.0, 1e-3)
    sensor = S.ToothSensor(teeth=48, window=0.02, max_age=0.08)
    ts = np.linspace(0.1, 1.9, 200)
    for omega in (5.0, 40.0, 150.0):
        w = S.tooth_speed(t, np.full_like(t, omega), ts, sensor, rng=None)
        np.testing.assert_allclose(w, omega, rtol=1e-9)


def test_tooth_model_noise_scales_with_pitch_error():
    t = np.arange(0, 5.0, 1e-3)
    ts = np.arange(0.2, 4.9, 0.02)
    errs = []
    for pe in (0.002, 0.01):
        sensor = S.ToothSensor(teeth=48, window=0.02, max_age=0.08, pitch_error=pe, edge_jitter=2e-6)
        w = S.tooth_speed(t, np.full_like(t, 40.0), ts, sensor, rng=np.random.default_rng(3))
        errs.append(np.std(w / 40.0 - 1))
    assert 0 < errs[0] < errs[1]
    assert errs[1] < 0.01  # ±1 % pitch pattern over ~6 pitches per window: well under 1 %


def test_tooth_model_low_speed_and_standstill():
    t = np.arange(0, 3.0, 1e-3)
    sensor = S.ToothSensor(teeth=48, window=0.02, max_age=0.08)
    w_min = 2 * math.pi / 48 / 0.08  # minimum detectable speed
    ts = np.linspace(0.5, 2.9, 50)
    slow = S.tooth_speed(t, np.full_like(t, 0.5 * w_min), ts, sensor)
    assert np.all(slow == 0.0)
    fast = S.tooth_speed(t, np.full_like(t, 2.0 * w_min), ts, sensor)
    np.testing.assert_allclose(fast, 2.0 * w_min, rtol=1e-6)  # fallback on the last two edges
    stop = np.where(t < 1.0, 30.0, 0.0)
    w = S.tooth_speed(t, stop, np.array([0.9, 1.2, 2.0]), sensor)
    assert w[0] == pytest.approx(30.0, rel=1e-6) and w[1] == 0.0 and w[2] == 0.0


def test_tooth_count_method_is_coarser():
    t = np.arange(0, 3.0, 1e-3)
    ts = np.arange(0.2, 2.9, 0.02)
    omega = np.full_like(t, 44.0)
    edge = S.tooth_speed(t, omega, ts, S.ToothSensor(48, 0.02, 0.08))
    count = S.tooth_speed(t, omega, ts, S.ToothSensor(48, 0.02, 0.08, method="count"))
    assert np.std(edge) < 1e-9
    assert np.std(count) > 1.0  # ±1 edge in 20 ms = ±6.5 rad/s steps
    assert np.mean(count) == pytest.approx(44.0, rel=0.05)


def test_latency_delays_ramp():
    slope = 100.0  # rad/s per s
    r = _const_result(omega_e=lambda t: 100.0 + slope * t)
    lat = 0.004
    prof = S.SensorProfile.ideal(0.01).replace(latency={"EngineSpeed": lat})
    ed = S.bus_sample_arrays(r, prof, messages=["EngineData"]).messages["EngineData"]
    err = ed.signals["EngineSpeed"] - (100.0 + slope * ed.t) * RPM
    assert np.mean(err[5:]) == pytest.approx(-slope * lat * RPM, abs=0.2)


def test_ecu_torque_gain_bias_lag():
    step = lambda t: np.where(t >= 1.0, 200.0, 0.0)
    r = _const_result(duration=3.0, T_e=step)
    prof = S.SensorProfile.ideal(1e-3).replace(ecu_torque_gain=1.05, ecu_torque_bias=-8.0,
                                               ecu_torque_tau=0.05)
    ed = S.bus_sample_arrays(r, prof, messages=["EngineData"]).messages["EngineData"]
    y = ed.signals["EngineTorqueActual"]
    assert y[ed.t < 0.99] == pytest.approx(-8.0, abs=0.06)
    assert y[ed.t > 2.5].mean() == pytest.approx(1.05 * 200 - 8.0, abs=0.1)
    # one time constant after the step: 63.2 % of the way
    y_tau = np.interp(1.05, ed.t, y)
    assert (y_tau + 8.0) / 210.0 == pytest.approx(1 - math.exp(-1), abs=0.01)
    plant = S.bus_sample_arrays(r, prof.replace(ecu_torque_source="plant"),
                                messages=["EngineData"]).messages["EngineData"]
    np.testing.assert_allclose(plant.signals["EngineTorqueActual"],
                               np.round(np.interp(plant.t, r.t, r["T_e_ecu"]) * 10) / 10, atol=1e-9)


def test_accelerometer_measures_grade_and_noise():
    grade = math.atan(0.05)
    r = synthetic_result(duration=4.0, shift_at=None, a=0.5, grade=grade)
    arr = S.bus_sample_arrays(r, "production", seed=2, messages=["ChassisData"]).messages["ChassisData"]
    a = arr.signals["LongitudinalAccel"]
    p = S.PRODUCTION
    expected = 0.5 * (1 + p.accel_pitch_gain) + 9.81 * math.sin(grade) + p.accel_bias
    assert np.mean(a[10:]) == pytest.approx(expected, abs=0.01)
    assert 0.5 * p.noise["LongitudinalAccel"] < np.std(a[10:]) < 2.0 * p.noise["LongitudinalAccel"]
    quiet = S.bus_sample_arrays(r, "production", seed=2, noise=False, messages=["ChassisData"])
    assert np.std(quiet.messages["ChassisData"].signals["LongitudinalAccel"][10:]) < 0.006


def test_signed_output_speed_and_clamping():
    r = _const_result(omega_out=-50.0, omega_e=2000.0)  # rolling back; engine over the DBC range
    prof = S.SensorProfile.ideal(0.01)
    out = S.bus_sample_arrays(r, prof, messages=["TransmissionOutput", "EngineData"])
    np.testing.assert_allclose(out.messages["TransmissionOutput"].signals["OutputShaftSpeed"],
                               round(-50.0 * RPM * 4) / 4)
    assert np.all(out.messages["EngineData"].signals["EngineSpeed"] == 16383.75)
    tooth = S.bus_sample_arrays(r, "production", messages=["TransmissionOutput"], noise=False)
    assert np.median(tooth.messages["TransmissionOutput"].signals["OutputShaftSpeed"]) == \
        pytest.approx(-50.0 * RPM, abs=0.5)


def test_truth_is_exact_at_send_time(res, prod):
    t, tc1 = _series(prod, "SimTruthClutch", "TrueClutch1Torque")
    np.testing.assert_allclose(tc1, np.round(np.interp(t, res.t, res["T_c1"]) * 10) / 10, atol=1e-9)
    t, to = _series(prod, "SimTruthDriveline", "TrueOutputShaftTorque")
    np.testing.assert_allclose(to, np.round(np.interp(t, res.t, res["T_o"]) * 2) / 2, atol=1e-9)
    t, ph = _series(prod, "SimTruthClutch", "TrueShiftPhase")
    idx = np.searchsorted(res.t, t, side="right") - 1
    np.testing.assert_array_equal(ph, res["phase"][idx])
    assert set(ph) == {0, 1, 2}
    no_truth = S.bus_samples(res, "production", seed=1, truth=False)
    assert {s.message for s in no_truth} == set(S.BASE_INPUTS)


def test_gears_are_held_not_interpolated(res, prod):
    _, g = _series(prod, "TransmissionOutput", "GearActual")
    assert set(g) == {1.0, 2.0}


def test_columnar_equals_list(res):
    arr = S.bus_sample_arrays(res, "production", seed=3)
    lst = S.bus_samples(res, "production", seed=3)
    assert list(arr.iter_samples()) == lst
    assert len(arr) == len(lst)
    t, mi, row = arr.merged_order()
    assert np.all(np.diff(t) >= 0) and t.size == len(lst)


def test_first_order_lag_matches_recursion():
    rng = np.random.default_rng(0)
    x = rng.standard_normal(20000)
    dt, tau = 1e-3, 0.02
    a = math.exp(-dt / tau)
    y = np.empty_like(x)
    prev = x[0]
    for i, xi in enumerate(x):
        prev = a * prev + (1 - a) * xi
        y[i] = prev
    np.testing.assert_allclose(S.first_order_lag(x, dt, tau), y, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(S.first_order_lag(x, dt, 0.0), x)


@pytest.mark.parametrize("bad, match", [
    (dict(profile="nope"), "unknown sensor profile"),
    (dict(seed=-1), "seed"),
    (dict(messages=["Bogus"]), "unknown message"),
])
def test_bad_arguments_one_line_errors(res, bad, match):
    kw = dict(profile="production", seed=0)
    kw.update(bad)
    with pytest.raises(S.SensorModelError, match=match) as ei:
        S.bus_samples(res, **kw)
    assert "\n" not in str(ei.value)


def test_missing_or_nonfinite_truth_is_clear_error(res):
    sig = dict(res.signals)
    del sig["omega_t"]
    with pytest.raises(S.SensorModelError, match="no 'omega_t'"):
        S.bus_samples(SimResult(res.t, sig, res.meta))
    sig = dict(res.signals)
    sig["T_o"] = sig["T_o"].copy()
    sig["T_o"][5] = np.nan
    with pytest.raises(S.SensorModelError, match="non-finite"):
        S.bus_samples(SimResult(res.t, sig, res.meta))
    with pytest.raises(S.SensorModelError, match="r_w"):
        S.bus_samples(SimResult(res.t, res.signals, {}))


def test_profile_validation():
    with pytest.raises(S.SensorModelError, match="period"):
        S.PRODUCTION.replace(periods={"EngineData": 0.0})
    with pytest.raises(S.SensorModelError, match="driven_axle"):
        S.PRODUCTION.replace(driven_axle="middle")
    with pytest.raises(S.SensorModelError, match="teeth"):
        S.ToothSensor(teeth=0, window=0.01)
    q = S.PRODUCTION.noiseless()
    assert q.noise == {} and all(s.pitch_error == 0 for s in q.speed_sensors.values())


def test_brake_pressure_units(res):
    r = _const_result(p_brake=35e5)  # 35 bar in Pa (SI, conventions)
    prof = S.SensorProfile.ideal(0.02)
    pa = S.bus_sample_arrays(r, prof, messages=["ChassisData"]).messages["ChassisData"]
    assert np.allclose(pa.signals["BrakePressure"], 35.0)
    meta = dict(r.meta, units={"p_brake": "bar"})
    rb = SimResult(r.t, dict(r.signals, p_brake=np.full_like(r.t, 35.0)), meta)
    bar = S.bus_sample_arrays(rb, prof, messages=["ChassisData"]).messages["ChassisData"]
    assert np.allclose(bar.signals["BrakePressure"], 35.0)


def test_noise_flag_changes_only_random_parts(res):
    a = S.bus_sample_arrays(res, "production", seed=4, noise=False)
    b = S.bus_sample_arrays(res, S.PRODUCTION.noiseless(), seed=4)
    for m in a.messages:
        np.testing.assert_array_equal(a.messages[m].t, b.messages[m].t)  # same schedule
        for k in a.messages[m].signals:
            np.testing.assert_array_equal(a.messages[m].signals[k], b.messages[m].signals[k])
    noisy = S.bus_sample_arrays(res, "production", seed=4)
    np.testing.assert_array_equal(noisy.messages["EngineData"].t, a.messages["EngineData"].t)
    assert not np.array_equal(noisy.messages["EngineData"].signals["EngineTorqueActual"],
                              a.messages["EngineData"].signals["EngineTorqueActual"])


def test_driven_axle_auto_follows_plant_params(res):
    awd = SimResult(res.t, res.signals, dict(res.meta, params=dict(res.meta["params"], awd=True)))
    ws = S.bus_sample_arrays(awd, S.PRODUCTION.noiseless(), messages=["WheelSpeeds"]).messages["WheelSpeeds"]
    err = S.PRODUCTION.wheel_scale_error
    # all four wheels read omega_w: front/rear differ only by the ABS scale errors (≈ 1 %)
    ratio = np.mean(ws.signals["WheelSpeedFL"][25:]) / np.mean(ws.signals["WheelSpeedRL"][25:])
    assert ratio == pytest.approx((1 + err[0]) / (1 + err[2]), rel=1e-3)
    fwd = S.bus_sample_arrays(res, S.PRODUCTION.noiseless(), messages=["WheelSpeeds"]).messages["WheelSpeeds"]
    ratio_fwd = np.mean(fwd.signals["WheelSpeedFL"][25:]) / np.mean(fwd.signals["WheelSpeedRL"][25:])
    assert ratio_fwd == pytest.approx(1.02 * (1 + err[0]) / (1 + err[2]), rel=2e-3)  # + 2 % drive slip
    with pytest.raises(S.SensorModelError, match="driven_axle"):
        S.PRODUCTION.replace(driven_axle="middle")


def test_brake_pressure_unit_inferred_from_magnitude():
    r = _const_result(p_brake=lambda t: np.where(t > 1.0, 40.0, 0.0))  # vehicle_sim's kernel: bar
    ch = S.bus_sample_arrays(r, S.SensorProfile.ideal(0.02), messages=["ChassisData"]).messages["ChassisData"]
    assert ch.signals["BrakePressure"].max() == pytest.approx(40.0)
    bad = SimResult(r.t, r.signals, dict(r.meta, units={"p_brake": "psi"}))
    with pytest.raises(S.SensorModelError, match="p_brake"):
        S.bus_samples(bad, S.SensorProfile.ideal(0.02), messages=["ChassisData"])


def test_truth_reference_and_bus_errors(res):
    r_w = res.meta["params"]["r_w"]
    np.testing.assert_allclose(S.truth_reference(res, "EngineSpeed"), res["omega_e"] * RPM)
    np.testing.assert_allclose(S.truth_reference(res, "WheelSpeedFL"), res["omega_w"] * r_w * 3.6)
    np.testing.assert_allclose(S.truth_reference(res, "WheelSpeedRL"), res["v"] * 3.6)
    np.testing.assert_allclose(S.truth_reference(res, "EngineTorqueActual", [1.0]),
                               np.interp(1.0, res.t, res["T_e"]))
    with pytest.raises(S.SensorModelError, match="no ideal reference"):
        S.truth_reference(res, "GearActual")
    ideal = S.bus_sample_arrays(res, S.SensorProfile.ideal(0.01), seed=0)
    e = S.bus_errors(res, ideal)
    assert abs(e["EngineSpeed"]["bias"]) < 0.02 and e["EngineSpeed"]["p99"] <= 0.125 + 1e-9
    prod = S.bus_sample_arrays(res, "production", seed=0)
    ep = S.bus_errors(res, prod, t_min=0.3)
    # systematic errors show up where the profile puts them
    assert ep["WheelSpeedFL"]["bias"] > 0.4  # +1.5 % ABS scale error at ≈ 45 km/h
    ed = prod.messages["EngineData"]
    T_e = np.interp(ed.t[ed.t >= 0.3], res.t, res["T_e"])
    p = S.PRODUCTION
    assert ep["EngineTorqueActual"]["bias"] == pytest.approx(
        (p.ecu_torque_gain - 1) * T_e.mean() + p.ecu_torque_bias, abs=0.5)  # achieved 0.27 off (lag)
    assert ep["LongitudinalAccel"]["bias"] == pytest.approx(p.accel_pitch_gain * 1.5 + p.accel_bias, abs=0.01)
    delayed = S.bus_errors(res, prod, t_min=0.3, delay={"EngineSpeed": 0.007})
    assert delayed["EngineSpeed"]["std"] < ep["EngineSpeed"]["std"]


def test_message_streams_independent_of_selection(res):
    full = S.bus_sample_arrays(res, "production", seed=5)
    one = S.bus_sample_arrays(res, "production", seed=5, messages=["WheelSpeeds"])
    w_full, w_one = full.messages["WheelSpeeds"], one.messages["WheelSpeeds"]
    np.testing.assert_array_equal(w_full.t, w_one.t)
    for k in w_full.signals:
        np.testing.assert_array_equal(w_full.signals[k], w_one.signals[k])


def test_fixed_phase_and_no_drift():
    r = synthetic_result(duration=1.0, shift_at=None)
    prof = S.PRODUCTION.noiseless().replace(phase={"EngineData": 0.004}, jitter={}, clock_ppm=0.0)
    ed = S.bus_sample_arrays(r, prof, messages=["EngineData"]).messages["EngineData"]
    np.testing.assert_allclose(ed.t, 0.004 + 0.01 * np.arange(ed.t.size), atol=1e-12)
    assert ed.t.size == 100
