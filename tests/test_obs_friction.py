"""The clutch friction law (issue 13 item 1; estimator/kernel/adaptation.ClutchFriction, docs/observers.md
"Adaptation") on the plant: each clutch's real friction off the TCU's friction model by a known amount
(vehicle_sim params mu_level_c1/c2: the clutch transmits mu_level x the commanded torque), the TCU's command
on the bus (ClutchCommand, the sensor profile production-cmd, the signal map ours_cmd), 60 s of mixed
driving; and a bus without the command runs exactly as before. The ECU torque's gain and bias have their
own valid bits."""
from __future__ import annotations

from dataclasses import replace
import numpy as np
import pytest

from dbc import _compiled
from estimator.kernel.adaptation import ClutchFriction, ParameterEstimates
from estimator.kernel.core import EstimatorCore
from kernel_util import compiled_and_plain
from test_obs_adaptation import DRIVE_SEED, DURATION, adaptive_cal

LEVELS = (0.15, -0.15)


def drive(level: float, scenario=None):
    """(SimResult, canonical measurements incl. the clutch commands) of the mixed drive (or `scenario`) on a car
    whose clutch 1 transmits (1 + level) x its command and clutch 2 (1 - level) x."""
    import vehicle_sim
    from estimator.service.signal_map import load_signal_map
    from vehicle_sim import scenarios, sensors
    from vehicle_sim.params import default_params

    P = replace(default_params(), mu_level_c1=1.0 + level, mu_level_c2=1.0 - level)
    sc = scenario if scenario is not None else scenarios.random_scenario(DRIVE_SEED, duration=DURATION)
    res = vehicle_sim.simulate(sc, params=P)
    apply = load_signal_map("ours_cmd").apply
    meas = [(float(s.t), n, float(v)) for s in sensors.bus_samples(res, profile="production-cmd", seed=DRIVE_SEED,
                                                                 truth=False) for n, v in apply(s.message, s.signals)]
    meas.sort(key=lambda r: r[0])
    return res, meas


def cmd_bus(cal):
    """The bus of the signal map ours_cmd (ours + the TCU's clutch commands)."""
    from estimator.kernel.busprofile import BusProfile
    from estimator.service.signal_map import load_signal_map

    return BusProfile.from_signal_map(load_signal_map("ours_cmd"), cal)


def run_tracking(meas, cal):
    """(core, [(t, n_upd, c_1, c_2)] after every advance, every step's estimate) on the bus of ours_cmd,
    advancing up to each sample's predecessor."""
    core = EstimatorCore(cal, "improved", bus=cmd_bus(cal))
    fr = core.observer.fric
    track, est_all, t_prev = [], [], meas[0][0]

    def note(est):
        est_all.extend(est)
        if est:
            track.append((est[-1].t, fr.kf.n_upd, fr.kf.x[0], fr.kf.x[1]))

    for t, name, value in meas:
        if t > t_prev:
            note(core.advance(t_prev))
            t_prev = t
        core.update(name, t, value)
    note(core.advance(t_prev))
    return core, track, est_all


@pytest.fixture(scope="module")
def runs():
    out = {}
    for lv in LEVELS:
        res, meas = drive(lv)
        out[lv] = {"res": res, "meas": meas, "run": run_tracking(meas, adaptive_cal(True))}
    return out


@pytest.mark.parametrize("level", LEVELS)
def test_friction_scales_converge_to_the_clutches_real_level(runs, level):
    """mu +-15 % off the TCU's model: after 60 s of mixed driving each scale within 7 % of the truth (measured:
    clutch 1 at 1.15 -> 1.092, -5.8 %; at 0.85 -> 0.854, +0.4 %; clutch 2 at 0.85 -> 0.845, -0.5 %; at 1.15 ->
    1.115, -3.5 %; the goal 3 % is not met where a clutch slips under load in only one or two short inertia
    phases: there the UIO's T_c reads 4-8 % low against the plant's, and the scale with it), at least 60 % of
    the offset learnt, and its 1-sigma (the filter's and the converter map's share of T_c it cannot see) covers
    the error at 2 sigma."""
    core, track, _ = runs[level]["run"]
    fr = core.observer.fric
    truth = (1.0 + level, 1.0 - level)
    for k in (0, 1):
        err = abs(fr.scale(k) - truth[k])
        assert err < 0.07, (k, fr.scale(k))
        assert err < 0.4 * abs(level)
        assert err <= 2.0 * fr.sigma(k)
    assert fr.kf.n_upd >= 100          # observations in the inertia phases of the drive's shifts


def test_friction_frozen_outside_its_condition(runs):
    """The scales move only on observations, and an observation is taken only with both clutches slipping
    (the plant's truth: |slip| of either clutch above 5 rad/s, the law's threshold 10 rad/s on the measured
    speeds): the locked-gear driving in between leaves them exactly where they are."""
    res = runs[0.15]["res"]
    core, track, _ = runs[0.15]["run"]
    t = np.asarray(res.t)
    s1 = np.asarray(res["omega_t"]) - np.asarray(res["omega_s1"])
    s2 = np.asarray(res["omega_t"]) - np.asarray(res["omega_s2"])
    moved = [(b[0], a[2:] != b[2:]) for a, b in zip(track, track[1:]) if b[1] > a[1] or a[2:] != b[2:]]
    assert moved
    for tm, _ in moved:
        i = int(np.searchsorted(t, tm))
        w = slice(max(0, i - 20), i + 1)     # the last 20 ms of the plant (the sample's time and latency)
        assert np.max(np.abs(s1[w])) > 5.0 and np.max(np.abs(s2[w])) > 5.0, tm
    steady = [x for a, x in zip(track, track[1:]) if x[1] == a[1]]
    assert len(steady) > 0.9 * len(track)       # most of the drive: no observation, the scales held


def test_no_command_on_the_bus_learns_nothing(runs):
    """The same drive without the ClutchCommand samples (a bus without the message): not one observation, the
    scales stay at their prior 1.0, and every estimate equals the one of the drive with the commands but the
    split prior off (the law only reads them; only the split prior, item 5, uses the command)."""
    meas = runs[0.15]["meas"]
    t0 = next(m[0] for m in meas if not m[1].startswith("clutch_cmd"))
    meas = [m for m in meas if m[0] >= t0]              # (the same first sample: the same step grid)
    plain = [m for m in meas if not m[1].startswith("clutch_cmd")]
    core, track, est = run_tracking(plain, adaptive_cal(True))
    fr = core.observer.fric
    assert fr.kf.n_upd == 0 and fr.kf.x == [1.0, 1.0] and core.observer.fric_on
    core2, track2, est2 = run_tracking(meas, adaptive_cal(True, clutch_split_prior=False))
    assert core2.observer.fric.kf.n_upd > 0 and not core2.observer.fric_split
    assert est == est2
    assert core.observer.fric_split          # (packaged: on, but without a command it changes nothing)


def test_law_settles_and_needs_excitation():
    """ClutchFriction alone: nothing is taken within `settle` of entering the condition or with less than
    `min_torque` commanded; a restart (condition left) waits for `settle` again; the lag follows the
    command with its time constant."""
    f = ClutchFriction(0.15, 0.0, 0.4, 0.03, 10.0, 0.0, 30.0, 0.05)
    f.command(0.0, 200.0, 0.0)
    assert (f.u1, f.u2) == (200.0, 0.0)          # the lag starts at the first command
    assert not f.observe(0.00, 170.0, 1.0, 1.0, 0.0) and not f.observe(0.04, 170.0, 1.0, 1.0, 0.0)
    assert f.observe(0.06, 170.0, 1.0, 1.0, 0.0) and f.kf.x[0] < 1.0 and f.kf.x[1] == 1.0   # u2 = 0: c_2 untouched
    f.restart()
    assert not f.observe(0.07, 170.0, 1.0, 1.0, 0.0)
    f.command(1.0, 10.0, 10.0)                   # a gap longer than 10 tau: the lag restarts at the command
    assert (f.u1, f.u2) == (10.0, 10.0)
    assert not f.observe(2.0, 17.0, 1.0, 1.0, 0.0)          # 20 N m < min_torque
    f.command(1.03, 110.0, 10.0)
    assert f.u1 == pytest.approx(10.0 + 100.0 * (1.0 - np.exp(-1.0)))
    for j in range(400):                          # converges on exact data (clutch 2 slipping backwards)
        f.command(1.03 + 0.05 * j, 60.0 + 50.0 * (j % 7), 30.0 + 40.0 * (j % 5))
        f.observe(1.03 + 0.05 * j, 0.7 * f.u1 - 1.3 * f.u2, 1.0, -1.0, 0.0)
    assert f.kf.x[0] == pytest.approx(0.7, abs=2e-3) and f.kf.x[1] == pytest.approx(1.3, abs=2e-3)
    f.observe(6.0, 2.0 * f.u1, 1.0, 1.0, 0.0)    # a wild sample: the scales stay within 1 +- limit
    assert 0.6 <= f.kf.x[0] <= 1.4 and 0.6 <= f.kf.x[1] <= 1.4


def _params_after(gain_sigma: float, bias_sigma: float):
    """ParameterEstimates of an adaptive observer whose ECU filter has the given 1-sigmas (reports repeated
    past the excitation counter)."""
    cal = adaptive_cal(True)
    core = EstimatorCore(cal, "improved")
    obs = core.observer
    kf = obs.ecu_ad.kf
    kf.n_upd = 100
    kf.P[0], kf.P[1], kf.P[2], kf.P[3] = gain_sigma ** 2, 0.0, 0.0, bias_sigma ** 2
    obs.ecu_ad.T_p_mean = 20.0
    p = ParameterEstimates(cal)
    for _ in range(30):
        p.update_from(obs)
    return p


def test_ecu_gain_and_bias_have_their_own_valid_bits():
    """EngineTorqueGainValid and EngineTorqueBiasValid are separate claims: a gain learnt to 0.5 % with the bias
    still at its prior (10 N m) is valid, its bias not; and the bias learnt to 1 N m with the gain unlearnt:
    the bias valid, the gain not. On the bus (ParameterEst) each bit is its own."""
    from estimator.kernel.outputs import OutputFrames, extra_ids
    from estimator.service.setup import load_setup

    p = _params_after(0.005, 10.0)
    assert p.gain_ok and not p.bias_ok
    q = _params_after(0.05, 1.0)
    assert q.bias_ok and not q.gain_ok
    s = load_setup(None, {})
    oc = s.out_codec
    ids = extra_ids(oc, oc, (0x300, 0x301, 0x310))
    assert "ParameterEst" in ids and "ClutchFrictionEst" not in ids      # no command on this bus
    for params, bits in ((p, (1, 0)), (q, (0, 1))):
        out = OutputFrames(oc, 0x300, 0x301, 0x310, ids)
        out.param_frame(1000, params)
        (_, aid, _, data), = out.take()
        row = oc.decode(aid, bytes(data))
        assert (row["EngineTorqueGainValid"], row["EngineTorqueBiasValid"]) == bits


def _replay(log, tmp_path, smap: str, name: str, cal=None):
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"files": {"signal_map": smap}})
    p = Pipeline(s.config, cal or s.calibration, s.codec, out_codec=s.out_codec)
    out = tmp_path / f"{name}.log"
    run_replay([str(log)], p, out_path=str(out))
    return p, out.read_bytes(), s.out_codec


def test_a_map_without_the_command_runs_exactly_as_before(runs, tmp_path):
    """The bus log with the TCU's ClutchCommand frames, replayed with the packaged `ours` map (which does not
    map it): the output log is byte for byte the one of the same log without those frames (adaptation off, the
    packaged calibration; and on), and no ClutchFrictionEst is sent. With `ours_cmd` the law runs: one
    ClutchFrictionEst per second with the kernel's scales."""
    import can

    from benchmarks import harness

    res = runs[0.15]["res"]
    with_cmd, without = tmp_path / "cmd.log", tmp_path / "plain.log"
    harness.write_bus_log(res, "production-cmd", DRIVE_SEED, with_cmd)
    lines = with_cmd.read_text().splitlines(keepends=True)
    without.write_text("".join(x for x in lines if " 112#" not in x))
    assert len(lines) - len(without.read_text().splitlines()) > 0.9 * DURATION / 0.010
    for cal in (None, adaptive_cal(True)):
        p1, a, _ = _replay(with_cmd, tmp_path, "ours", "a", cal)
        p2, b, _ = _replay(without, tmp_path, "ours", "b", cal)
        assert a == b and p1.fric_id == -1 and not p1.core.observer.fric_on
    p, out, oc = _replay(with_cmd, tmp_path, "ours_cmd", "c", adaptive_cal(True))
    assert p.fric_id == 0x315 and p.core.observer.fric_on
    with can.CanutilsLogReader(str(tmp_path / "c.log")) as reader:
        rows = [(m.timestamp, oc.decode(0x315, bytes(m.data))) for m in reader if m.arbitration_id == 0x315]
    assert len(rows) >= 55
    last = rows[-1][1]
    fr = p.core.observer.fric
    assert last["Clutch1FrictionScaleDev"] == pytest.approx(100 * (fr.scale(0) - 1), abs=0.3)
    assert last["Clutch1FrictionScaleDev"] == pytest.approx(15.0, abs=7.0)     # (measured 9.2 %: one event)
    assert last["Clutch2FrictionScaleDev"] == pytest.approx(-15.0, abs=3.0)
    # a valid bit is a claim: never set while off the truth by more than 5 %
    for _, r in rows:
        for k, tr in (("1", 15.0), ("2", -15.0)):
            if r[f"Clutch{k}FrictionValid"]:
                assert abs(r[f"Clutch{k}FrictionScaleDev"] - tr) <= 5.0


@pytest.mark.skipif(not _compiled.compiled(), reason=f"kernel not compiled: {_compiled.status()}")
def test_compiled_equals_plain_with_the_friction_law(tmp_path):
    """The friction law compiled and as plain Python (a subprocess with CTE_PURE_PYTHON=1): the same scales,
    covariance and estimates bit for bit (the first 25 s of the +15 % drive: its first shifts)."""
    got = compiled_and_plain(tmp_path,
                             "import test_obs_friction as F\n"
                             "res, meas = F.drive(0.15)\n"
                             "meas = [m for m in meas if m[0] < 25.0]\n"
                             "core, track, est = F.run_tracking(meas, F.adaptive_cal(True))\n"
                             "fr = core.observer.fric\n"
                             "print(json.dumps({'status': _compiled.status(), 'est': [list(e) for e in est],\n"
                             "                  'x': fr.kf.x + fr.kf.P + fr.sys, 'n': fr.kf.n_upd}))\n")
    assert got["0"]["n"] > 0 and got["0"]["x"] == got["1"]["x"] and got["0"]["n"] == got["1"]["n"]
    assert got["0"]["est"] == got["1"]["est"]


def torque_phase_nrmse(res, est, signal):
    """RMS error of a clutch torque over the plant's torque phases (every step), over the drive's peak |truth|;
    and the number of those instants where the split is claimed valid."""
    t, ph = np.asarray(res.t), np.asarray(res["phase"])
    te = np.array([e.t for e in est])
    x = np.interp(t, te, np.array([getattr(e, signal) for e in est]))
    m = ph == 1
    v = np.interp(t, te, np.array([e.valid_T_c12 for e in est], float)) > 0.5
    tr = np.asarray(res[signal])
    return float(np.sqrt(np.mean((x[m] - tr[m]) ** 2)) / np.max(np.abs(tr))), int((m & v).sum())


@pytest.mark.parametrize("name", ["upshift-1-2", "tip-out"])
def test_split_prior_from_the_command(name):
    """The torque-phase split (eqs. 16-17: ill-conditioned, 1/|i_1 - i_2|) fused with the slipping clutch's
    c_k x command (clutch 1 at +15 %, clutch 2 at -15 %, the scales barely learnt in a 3-5 s drive: their prior
    1 +- 15 %), every step of the torque phases: T_c2's error measured 6.3 -> 3.2 % (upshift 1-2), 55.2 ->
    12.5 % (tip-out), T_c1's 3.4 -> 1.7 % / 6.7 -> 6.3 %; the split claimed valid as often (202 -> 199 steps;
    the tip-out's torque phase is never claimed, with or without: the split's own 1-sigma)."""
    from vehicle_sim import scenarios

    res, meas = drive(0.15, scenarios.get(name))
    off = run_tracking(meas, adaptive_cal(True, clutch_split_prior=False))[2]
    on = run_tracking(meas, adaptive_cal(True))[2]
    (e2_off, n_off), (e2_on, n_on) = torque_phase_nrmse(res, off, "T_c2"), torque_phase_nrmse(res, on, "T_c2")
    assert e2_on < 0.6 * e2_off and n_on >= 0.95 * n_off
    assert torque_phase_nrmse(res, on, "T_c1")[0] <= torque_phase_nrmse(res, off, "T_c1")[0] + 0.002
