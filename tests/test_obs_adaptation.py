"""Online adaptation (issue 13; estimator/kernel/adaptation.py, docs/observers.md "Adaptation") on the
plant (vehicle_sim): a car whose converter K-curve is off by +-15 % (capacity x 1/1.15^2 = 0.756 or
x 1/0.85^2 = 1.384) and whose ECU engine torque is biased (gain 1.06, +4 N m), 60 s of mixed driving
(the seeded random drive: throttle steps and ramps, brakes, coasting, up- and downshifts)."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from dbc import _compiled
from estimator.calibration import calibration_from_dict, default_calibration_path
from estimator.kernel.adaptation import ConverterScales, ScalarKF
from estimator.kernel.core import EstimatorCore

DRIVE_SEED, DURATION = 3, 60.0
ECU_GAIN, ECU_BIAS = 1.06, 4.0


def adaptive_cal(enabled: bool = True, **keys):
    """The packaged calibration with [adaptation] enabled and the [adaptation] keys given."""
    d = tomllib.loads(default_calibration_path().read_text())
    d["adaptation"].update(keys, enabled=enabled)
    return calibration_from_dict(d)


#: the converter law applied in T_t, on a car whose shaft stiffness is known (the plant's k_o is the
#: calibration's: its 1-sigma 3 %, not the packaged 17 % of a +-30 % tolerance)
APPLIED = {"apply_converter": True, "stiffness_sigma": 0.03}


def drive(k_level: float):
    """(SimResult, canonical measurements) of the mixed drive on a car with its K-curve x (1 + k_level)."""
    import vehicle_sim
    from benchmarks import harness
    from vehicle_sim import fleet, scenarios, sensors
    from vehicle_sim.params import default_params

    n = len(fleet.CONVERTER_NODES) - 1
    P = default_params().with_(conv_sr_nodes=fleet.CONVERTER_NODES,
                               conv_K_nodes=fleet.converter_nodes(k_level, np.zeros(n)))
    res = vehicle_sim.simulate(scenarios.random_scenario(DRIVE_SEED, duration=DURATION), params=P)
    prof = sensors.PRODUCTION.replace(ecu_torque_gain=ECU_GAIN, ecu_torque_bias=ECU_BIAS)
    return res, harness.to_measurements(sensors.bus_samples(res, profile=prof, seed=DRIVE_SEED, truth=False))


def run(meas, cal):
    """(core, every step's estimate), advancing up to each sample's predecessor (as the service does)."""
    from benchmarks import harness

    core = EstimatorCore(cal, "improved")
    return core, harness.advance_before_each(core, meas)


def nrmse(res, est, signal, t_from=30.0):
    """RMS error after t_from over the drive's peak |truth| (every step, valid or not)."""
    tt, tr = np.asarray(res.t), np.asarray(res[signal])
    e = [(x.t, getattr(x, signal)) for x in est if x.t >= t_from]
    t = np.array([a for a, _ in e])
    return float(np.sqrt(np.mean((np.array([b for _, b in e]) - np.interp(t, tt, tr)) ** 2)) / np.max(np.abs(tr)))


@pytest.fixture(scope="module")
def runs():
    """k_level -> {adaptation on/off: (core, estimates)} and the truth."""
    out = {}
    for kl in (0.0, 0.15, -0.15):
        res, meas = drive(kl)
        out[kl] = {"res": res, True: run(meas, adaptive_cal(True, **APPLIED)), False: run(meas, adaptive_cal(False))}
    return out


def kappa_at(core, sr):
    return core.observer.conv.scale(sr)


@pytest.mark.parametrize("k_level", [0.15, -0.15])
def test_converter_scale_converges_to_the_plants_capacity(runs, k_level):
    """kappa at the drive nodes where the car runs locked (SR 0.8-0.9) -> C_car / C_map = 1/(1 + level)^2,
    relative to the nominal car's kappa (the map and the plant's own converter differ a little)."""
    want = 1.0 / (1.0 + k_level) ** 2
    for sr in (0.8, 0.85, 0.9):
        got = kappa_at(runs[k_level][True][0], sr) / kappa_at(runs[0.0][True][0], sr)
        assert got == pytest.approx(want, rel=0.06), sr     # measured within 2.4-5.2 %
        assert runs[k_level][True][0].observer.conv.sigma_at(sr) < 0.05   # learnt: 1-sigma 0.025-0.029


@pytest.mark.parametrize("k_level", [0.15, -0.15])
def test_T_c_error_on_an_off_converter_close_to_the_nominal_map_error(runs, k_level):
    """Issue 13 goal: T_c within 1.3x its nominal-map error (the nominal car, adaptation off) after 60 s of
    mixed driving (here: over the second half of the drive); without adaptation it is 3.4-3.5x."""
    nominal = nrmse(runs[0.0]["res"], runs[0.0][False][1], "T_c")
    off = nrmse(runs[k_level]["res"], runs[k_level][False][1], "T_c")
    on = nrmse(runs[k_level]["res"], runs[k_level][True][1], "T_c")
    assert on <= 1.3 * nominal              # measured 1.16x (+15 %) / 0.84x (-15 %)
    assert off >= 3.0 * nominal             # measured 3.4x / 3.5x: the error the adaptation removes
    # the nominal car gains by it (measured 1.86 % vs 2.86 % without: kappa applied only where learnt)
    assert nrmse(runs[0.0]["res"], runs[0.0][True][1], "T_c") <= nominal


def test_ecu_torque_gain_learnt_against_the_driveline(runs):
    """EngineTorqueActual = 1.06 T_e + 4 N m: the gain against the output side within 4 % (measured
    1.069-1.096: the learnt converter level's error goes into it), reported (times the level rho) within
    4 % (measured 1.035-1.092); the bias is poorly separated from the gain in this drive (measured
    -0.3-4.6 N m)."""
    for kl in (0.0, 0.15, -0.15):
        obs = runs[kl][True][0].observer
        g, b = obs.ecu_ad.kf.x
        assert g == pytest.approx(ECU_GAIN, rel=0.04), kl
        assert g * obs.conv.rho == pytest.approx(ECU_GAIN, rel=0.04), kl
        assert -3.0 < b < 10.0


def test_timing_skew_learnt_near_zero_on_the_compensated_bus(runs):
    """The production bus's latencies are the signal map's: the residual skew of the output-shaft speed
    against the wheel speeds is learnt within 3 ms of 0 (measured 1.6-1.9 ms; prior 0 +- 10 ms)."""
    for kl in (0.0, 0.15, -0.15):
        assert abs(runs[kl][True][0].observer.conv.skew()) < 0.003, kl


def test_wheel_speed_scale_learnt_with_the_converter(runs):
    """The production profile's wheel-speed scale error is learnt from the twist (no start-up failure:
    beta is a parameter of the filter with a prior of 0, not a ratio taken at the first sample)."""
    from vehicle_sim import sensors

    err = float(np.mean(sensors.PRODUCTION.wheel_scale_error[:2]))     # the driven (front) wheels: 1.5 %
    for kl in (0.0, 0.15, -0.15):
        obs = runs[kl][True][0].observer
        assert obs.conv.beta() == pytest.approx(err, abs=0.002), kl     # measured 1.47 %
        assert obs.conv.beta() == pytest.approx(obs.beta, abs=0.003)    # and agrees with the ratio's


def test_adaptation_switched_off_learns_nothing(runs):
    obs = runs[0.15][False][0].observer
    assert obs.conv.kf.n_upd == 0 and obs.ecu_ad.kf.n_upd == 0
    assert all(x == 1.0 for x in obs.conv.kf.x[:obs.conv.n])


def test_kalman_filter_bounded_walk_and_sparse_update():
    """The filter's random walk never grows a variance beyond its prior (no wind-up while unexcited), and a
    sparse update equals the dense Kalman update."""
    kf = ScalarKF([1.0, 0.0, 0.0], [0.04, 100.0, 1e-4], [1.0, 1.0, 0.0], [0.5, -1e9, -1.0], [1.5, 1e9, 1.0])
    for _ in range(1000):
        kf.walk(1.0)
    assert [kf.P[i * 4] for i in range(3)] == [0.04, 100.0, 1e-4]
    x0, P0 = np.array(kf.x), np.array(kf.P).reshape(3, 3)
    H, y, r = np.array([2.0, 1.0, -3.0]), 2.5, 0.3
    kf.update5(0, 2.0, 1, 1.0, 2, -3.0, 2, 0.0, 2, 0.0, y, r)
    S = H @ P0 @ H + r
    K = P0 @ H / S
    assert np.allclose(kf.x, x0 + K * (y - H @ x0))
    assert np.allclose(np.array(kf.P).reshape(3, 3), P0 - np.outer(K, H @ P0))


def test_node_interpolation():
    c = ConverterScales([0.0, 0.5, 1.0], 0.2, 0.0, 0.0, 0.5, 0.02, 0.05, 0.01)
    c.kf.x[0], c.kf.x[1], c.kf.x[2] = 1.0, 1.2, 0.8
    assert c.scale(0.25) == pytest.approx(1.1) and c.scale(0.75) == pytest.approx(1.0)
    assert c.scale(-1.0) == 1.0 and c.scale(3.0) == 0.8


@pytest.mark.skipif(not _compiled.compiled(), reason=f"kernel not compiled: {_compiled.status()}")
def test_compiled_equals_plain_with_adaptation(tmp_path):
    """tests/test_kernel_replay.py runs the packaged calibration (adaptation off): the adaptive path, compiled
    and as plain Python (a subprocess with CTE_PURE_PYTHON=1), gives the same estimates bit for bit."""
    from kernel_util import compiled_and_plain

    got = compiled_and_plain(tmp_path,
                             "import test_obs_adaptation as A\n"
                             "res, meas = A.drive(0.15)\n"
                             "meas = [m for m in meas if m[0] < 15.0]\n"
                             "core, est = A.run(meas, A.adaptive_cal(True, **A.APPLIED))\n"
                             "o = core.observer\n"
                             "print(json.dumps({'status': _compiled.status(), 'est': [list(e) for e in est],\n"
                             "                  'x': o.conv.kf.x + o.ecu_ad.kf.x}))\n")
    assert got["0"]["x"] == got["1"]["x"]
    assert got["0"]["est"] == got["1"]["est"]


ROAD_CASES = [(1.25, 0.06), (0.75, -0.06), (1.25, -0.06), (0.75, 0.06)]


@pytest.fixture(scope="module")
def road_runs():
    """(mass factor, grade) -> (true mass, true sin(grade), core with the accelerometer, core without)."""
    import math
    from dataclasses import replace

    import vehicle_sim
    from benchmarks import harness
    from vehicle_sim import scenarios, sensors

    out = {}
    for mf, gr in ROAD_CASES:
        sc = replace(scenarios.random_scenario(DRIVE_SEED, duration=DURATION), mass=1600.0 * mf,
                     grade=((0.0, math.atan(gr)),))
        res = vehicle_sim.simulate(sc)
        prof = sensors.PRODUCTION.replace(ecu_torque_gain=ECU_GAIN, ecu_torque_bias=ECU_BIAS)
        meas = harness.to_measurements(sensors.bus_samples(res, profile=prof, seed=DRIVE_SEED, truth=False))
        cal = adaptive_cal(True, **APPLIED)
        out[(mf, gr)] = (1600.0 * mf, math.sin(math.atan(gr)), run(meas, cal)[0],
                         run([m for m in meas if m[1] != "a_x"], cal)[0])
    return out


@pytest.mark.parametrize("case", ROAD_CASES)
def test_mass_and_grade_after_60_s(road_runs, case):
    """Mass +-25 %, grade +-6 % (the estimator's calibration: 1600 kg, flat): after 60 s of mixed driving the
    mass within 7 % (goal 5 %; measured -5.3 .. +5.1 %), the grade within 0.7 % (goal 0.5 %): the road law's
    (s - f_r with the nominal f_r) fused with the accelerometer's measured within 0.07-0.28 percentage points,
    the road law's alone 0.15-0.26, the accelerometer's alone 0.28-0.58 (its offset: 0.05 m/s^2 = 0.5 points)."""
    m, sin_g, acc, no_acc = road_runs[case]
    for core, have in ((acc, True), (no_acc, False)):
        rl = core.observer.road
        assert rl.mass() == pytest.approx(m, rel=0.07), have
        assert abs(rl.grade_fused(have) - sin_g) < 0.004, have
        assert rl.sigma_mass() < 0.06 * m          # the filter's own 1-sigma (measured 1.7-4.3 %)
    assert acc.observer.road.mass() == no_acc.observer.road.mass()   # the accelerometer is the grade's only


def replay_params(res, tmp_path, cal, variant="improved", prof=None):
    """The drive through the service's pipeline (bus log -> replay): the decoded ParameterEst frames and
    the pipeline."""
    import can

    from benchmarks import harness
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup
    from vehicle_sim import sensors

    log, out = tmp_path / f"in-{variant}.log", tmp_path / f"out-{variant}.log"
    prof = prof or sensors.PRODUCTION.replace(ecu_torque_gain=ECU_GAIN, ecu_torque_bias=ECU_BIAS)
    harness.write_bus_log(res, prof, DRIVE_SEED, log)
    s = load_setup(None, {"estimator": {"variant": variant}})
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    run_replay([str(log)], p, out_path=str(out))
    assert p.param_id == 0x313
    with can.CanutilsLogReader(str(out)) as reader:
        rows = [(m.timestamp, s.out_codec.decode(0x313, bytes(m.data))) for m in reader if m.arbitration_id == 0x313]
    return rows, p


def within_claims(row: dict, truth: dict) -> list:
    """The parameters of one decoded ParameterEst frame whose valid bit is set while the value is off the
    truth by more than the bit claims (adaptation.claims())."""
    from estimator.kernel.adaptation import claims

    c_m, c_g, c_k, c_e, c_b, c_w, _c_f = claims()
    checks = [("MassValid", abs(row["VehicleMassEst"] / truth["mass_t"] - 1.0) <= c_m),
              ("GradeValid", abs(row["RoadGradeEst"] - truth["grade_pct"]) <= 100 * c_g),
              ("ConverterScaleValid", abs(row["ConverterCapacityDev"] - truth["conv_pct"]) <= 100 * c_k),
              ("EngineTorqueGainValid", abs(row["EngineTorqueGainDev"] - truth["gain_pct"]) <= 100 * c_e),
              ("EngineTorqueBiasValid", abs(row["EngineTorqueBiasEst"] - truth["bias_Nm"]) <= c_b),
              ("WheelScaleValid", abs(row["WheelSpeedScaleEst"] - truth["wheel_pct"]) <= 100 * c_w)]
    return [bit for bit, ok in checks if row[bit] and not ok]


def test_parameter_message_on_the_bus(runs, tmp_path):
    """ParameterEst (0x313) once per tx.parameter_period with what the observer learnt, each value with its
    valid bit, and a valid bit is a claim: in no frame is a parameter valid while off the car's truth by more
    than its claim. The adaptation off or another variant: every bit 0, the nominal values."""
    import math

    from vehicle_sim import scenarios, sensors

    res = runs[0.15]["res"]
    sc = scenarios.random_scenario(DRIVE_SEED, duration=DURATION)
    truth = {"mass_t": sc.mass / 1e3, "grade_pct": 100 * math.sin(sc.grade[0][1]), "conv_pct": 100 * (1 / 1.15 ** 2 - 1),
             "gain_pct": 100 * (ECU_GAIN - 1), "bias_Nm": ECU_BIAS,
             "wheel_pct": 100 * float(np.mean(sensors.PRODUCTION.wheel_scale_error[:2]))}
    rows, p = replay_params(res, tmp_path, adaptive_cal(True, **APPLIED))
    t = np.array([r[0] for r in rows])
    assert len(rows) >= 55 and np.allclose(np.diff(t), 1.0, atol=1e-6)
    assert [(r[0], within_claims(r[1], truth)) for r in rows if within_claims(r[1], truth)] == []
    last = rows[-1][1]
    # learnt and claimed after 60 s: the converter's level (measured -20 %: true -24.4 %) and the wheel scale;
    # not (yet) claimed: the ECU's correction (its bias's error bound takes 5 % of the mean pump torque, ~7 N m,
    # over the 5 N m claim), the mass (measured 9-11 % high, 1926-1950 vs 1762 kg: its 1-sigma with the
    # noise's correlation, T_o's level and the tyre radius is 13 %), the grade (5.55 % vs 5.64 %, but still
    # moving: its 1-sigma with the spread of its last reports 0.54 points, the claim 1 point at 2 sigma)
    assert last["ConverterScaleValid"] == 1 and last["WheelScaleValid"] == 1
    assert last["EngineTorqueBiasValid"] == 0 and last["MassValid"] == 0
    assert last["RoadGradeEst"] == pytest.approx(truth["grade_pct"], abs=0.5)
    obs = p.core.observer
    assert last["WheelSpeedScaleEst"] == pytest.approx(100.0 * obs.conv.beta(), abs=0.05)
    assert 1e3 * last["VehicleMassEst"] == pytest.approx(obs.road.mass(), rel=0.03)   # (its last second)
    assert rows[0][1]["ConverterScaleValid"] == 0 and rows[0][1]["MassValid"] == 0    # nothing learnt at 1 s
    for cal, variant in ((adaptive_cal(False), "improved"), (adaptive_cal(True), "kalman")):
        rows, _ = replay_params(res, tmp_path, cal, variant)
        assert rows and all(sum(r[k] for k in ("MassValid", "GradeValid", "ConverterScaleValid",
                                               "EngineTorqueGainValid", "EngineTorqueBiasValid",
                                               "WheelScaleValid")) == 0 for _, r in rows)
        assert rows[-1][1]["VehicleMassEst"] == 1.6 and rows[-1][1]["ConverterCapacityDev"] == 0.0


def test_a_value_outside_its_signal_range_is_never_valid(runs, tmp_path):
    """The ABS reads 4 % fast: the learnt wheel-speed scale (~4 %) is beyond WheelSpeedScaleEst's range
    (+-3.2 %), sent clamped at 3.1 %, so its valid bit stays 0 while the others are still sent."""
    from vehicle_sim import sensors

    prof = sensors.PRODUCTION.replace(ecu_torque_gain=ECU_GAIN, ecu_torque_bias=ECU_BIAS,
                                      wheel_scale_error=(0.04, 0.04, 0.005, 0.005))
    rows, p = replay_params(runs[0.15]["res"], tmp_path, adaptive_cal(True, **APPLIED), prof=prof)
    assert p.core.observer.conv.beta() > 0.032 and p.params.wheel_ok      # learnt, and the kernel would claim it
    assert all(r["WheelScaleValid"] == 0 for _, r in rows)
    assert rows[-1][1]["WheelSpeedScaleEst"] == pytest.approx(3.1) and rows[-1][1]["ConverterScaleValid"] == 1
