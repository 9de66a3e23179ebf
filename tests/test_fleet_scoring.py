"""The fleet's scoring definitions (benchmarks/harness.py, benchmarks/fleet.py; docs/accuracy.md "The
fleet") on synthetic data, and one real drive through the bus path (sensor model -> codec -> candump
log -> the service's replay)."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet as fb  # noqa: E402
from benchmarks import harness  # noqa: E402


def _truth(n=200, dt=0.01):
    t = np.arange(n) * dt
    phase = np.zeros(n, dtype=int)
    phase[100:120] = 1                      # one shift: 1.00 … 1.19 s, window 0.50 … 1.69 s
    x = 100.0 * np.sin(2 * np.pi * t / 2.0)
    return {"t": t, "phase": phase, "T_c": x}


def _est(truth, err, valid):
    return {"t": truth["t"].copy(), "T_c": truth["T_c"] + err, "valid": valid}


def test_confidently_wrong_counts_valid_errors_above_a_quarter_peak_longer_than_50_ms():
    tr = _truth()
    n = tr["t"].size
    err = np.zeros(n)
    valid = np.ones(n, dtype=bool)
    err[20:26] = 30.0           # 6 instants = 60 ms above 25 % of the 100 N·m peak: counted
    err[40:45] = -30.0          # 5 instants = 50 ms: not longer than 50 ms
    err[60:80] = 30.0
    valid[60:80] = False        # invalid: honest, not counted
    err[150:190] = 20.0         # long but below 25 %
    cw = harness.confidently_wrong(tr, _est(tr, err, valid), "T_c")
    assert len(cw) == 1
    iv = cw[0]
    assert iv["t0"] == pytest.approx(0.20) and iv["duration"] == pytest.approx(0.06)
    assert iv["max_err"] == pytest.approx(30.0) and iv["scale"] == pytest.approx(100.0, rel=1e-3)
    # an idle clutch (peak = its 1 N·m drag): errors below the 5 N·m floor are its quantisation, not counted
    small = dict(tr, T_c=tr["T_c"] / 100.0)
    assert harness.confidently_wrong(small, _est(small, np.full(n, 2.0), np.ones(n, bool)), "T_c") == []
    assert len(harness.confidently_wrong(small, _est(small, np.full(n, 6.0), np.ones(n, bool)), "T_c")) == 1
    # a stale estimate held past its time counts too (zero-order hold as estimator.evaluate)
    est = {"t": np.array([0.0, 0.5]), "T_c": np.array([0.0, 1e4]), "valid": np.array([True, True])}
    cw = harness.confidently_wrong(tr, est, "T_c")
    assert len(cw) == 1 and cw[0]["t1"] == pytest.approx(1.99) and cw[0]["max_err"] > 9e3


def test_shift_window_valid_share_after_the_first_second():
    tr = _truth()
    valid = np.ones(tr["t"].size, dtype=bool)
    valid[100:110] = False                          # 10 of the 70 instants 1.00 … 1.69 s
    shares = harness.shift_window_valid_shares(tr, _est(tr, 0.0, valid))
    assert len(shares) == 1
    assert shares[0]["n"] == 70 and shares[0]["share"] == pytest.approx(60 / 70)
    tr["phase"][:] = 0
    tr["phase"][30:32] = 2                          # window 0 … 0.81 s, inside the first second: left out
    assert harness.shift_window_valid_shares(tr, _est(tr, 0.0, valid)) == []


def test_percentiles_and_missing_windows():
    assert fb.p90([1, 2, 3, 4, 5, 6, 7, 8, 9, 10]) == 9 and fb.p90([1, math.inf]) == math.inf
    row = {"metrics": {"signals": {"T_c": {"shift": {"nrmse": None}}}, "windows": {"shift": {"n": 10}}}}
    assert fb.nrmse_of(row, "T_c") == math.inf                 # a window without a valid estimate
    row["metrics"]["windows"]["shift"]["n"] = 0
    assert fb.nrmse_of(row, "T_c") is None                     # no shift in the drive
    assert fb.parse_seeds("0-2,5") == [0, 1, 2, 5]
    doc = {"a": math.inf, "b": [1.0, math.inf]}
    p = Path(__file__).parent / "_fleet_tmp.json"
    try:
        fb.write_json(doc, p)
        assert fb.read_json(p) == doc
    finally:
        p.unlink(missing_ok=True)


def test_one_fleet_drive_through_the_bus_path(tmp_path):
    pytest.importorskip("vehicle_sim.fleet")
    rows = fb.run_job({"car": 2, "class": "power-on upshift", "variants": ["improved"]})
    assert len(rows) == 1
    r = rows[0]
    assert r["error"] is None and r["plant_problems"] == [] and r["frames"] > 1000
    m = r["metrics"]
    assert m["windows"]["shift"]["n"] > 50                      # the shift is in the SimTruth frames
    assert 0.0 < fb.nrmse_of(r, "T_c") < 0.5
    assert all(0.0 <= s["share"] <= 1.0 for s in r["valid_shares"])
    # the log is a real candump log the CLI would replay
    log = tmp_path / "d.log"
    info = fb.write_drive_log(2, "power-on upshift", log)
    first = log.read_text().splitlines()[0]
    assert first.startswith("(") and "#" in first and info["frames"] == len(log.read_text().splitlines())
    est, truth = harness.replay_service(log, "improved")
    assert set(est) >= {"t", "step", "valid", "T_c", "T_c1", "T_c2", "T_o", "T_L"}
    assert set(truth) >= {"t", "phase", "T_c", "T_o"}
    assert fb.score(truth, est)["metrics"] == m


def test_the_tuner_trains_on_tuning_cars_only(tmp_path):
    from tools import tune_kalman
    from vehicle_sim import fleet

    with pytest.raises(SystemExit, match="TEST cars"):
        tune_kalman.load_fleet_training([fleet.TEST_SEEDS[0]], tmp_path)
    logs = tune_kalman.load_fleet_training([fleet.TUNING_SEEDS[0]], tmp_path)
    assert len(logs) == len(fleet.CLASSES) and all(Path(p).stat().st_size > 0 for p in logs)
    # the objective replays the logs through the service with the candidate tuning
    tune_kalman._DATA = logs[:1]
    try:
        f = tune_kalman._objective(tune_kalman.load_tuning().as_dict())
    finally:
        tune_kalman._DATA = []
    assert 0.0 < f < 1.0


def test_common_scores_put_two_variants_on_the_same_instants():
    """A variant valid only where its error is small scores better on its own instants; on the instants
    both claim valid, the same error scores the same."""
    n = 200
    t = np.arange(n) * 0.01
    phase = np.zeros(n, dtype=int)
    phase[60:140] = 1                                   # a shift: window 0.10 … 1.89 s
    x = 100.0 * np.sin(2 * np.pi * t / 2.0) + 150.0
    truth = {"t": t, "phase": phase, **{s: x.copy() for s in fb.GOAL_SIGNALS}}
    err = np.where(t < 1.0, 2.0, 20.0)                 # both: small error first, large later
    easy = (t < 1.0).astype(float)                      # "kalman" claims validity only in the easy part

    def est(valid):
        return {"t": t.copy(), **{s: x + err for s in fb.GOAL_SIGNALS}, "valid": valid, "valid_c": valid,
                "valid_o": valid}

    ests = {"improved": est(np.ones(n)), "kalman": est(easy)}
    common = fb.common_scores(truth, ests)
    own = {v: harness.held_estimates(truth, e, "T_c")[1].sum() for v, e in ests.items()}
    assert own["kalman"] < own["improved"]
    for s in fb.GOAL_SIGNALS:
        assert common["improved"][s] == pytest.approx(common["kalman"][s])
        assert common["improved"][s] == pytest.approx(2.0 / 250.0, rel=0.05)   # only the easy instants


def test_each_signal_is_scored_on_its_own_flag():
    """T_c on EstimateValid, T_c1/T_c2 on SplitEstValid, T_o on OutputEstValid, T_L on LoadEstValid — not on the
    overall `valid` (T_c's and T_o's together): an error while only another signal's flag is off counts."""
    n = 200
    t = np.arange(n) * 0.01
    phase = np.zeros(n, dtype=int)
    phase[60:140] = 1
    x = 100.0 + 50.0 * np.sin(2 * np.pi * t / 2.0)
    truth = {"t": t, "phase": phase, **{s: x.copy() for s in fb.SIGNALS}}
    est = {"t": t.copy(), **{s: x.copy() for s in fb.SIGNALS}}
    est["T_c"] = x + np.where((t >= 0.8) & (t < 1.0), 40.0, 0.0)   # wrong while T_o is not claimed
    est["T_L"] = x + np.where(t >= 1.0, 60.0, 0.0)                 # wrong while T_L's own flag is off
    v_c = np.ones(n, bool)
    v_o = ~((t >= 0.8) & (t < 1.0))
    v_l = v_o & (t < 1.0)
    est.update(valid_c=v_c, valid_s=v_c, valid_o=v_o, valid_l=v_l, valid=v_c & v_o)
    m = fb.score(truth, est)["metrics"]["signals"]
    assert m["T_c"]["shift"]["nrmse"] > 0.05                        # the 0.8-1.0 s error counts for T_c ...
    assert m["T_o"]["shift"]["nrmse"] == pytest.approx(0.0)
    assert m["T_L"]["shift"]["nrmse"] == pytest.approx(0.0)         # ... T_L's does not (its flag is off)
    assert m["T_c"]["shift"]["valid_fraction"] == pytest.approx(1.0)
    assert m["T_L"]["shift"]["valid_fraction"] < m["T_o"]["shift"]["valid_fraction"] < 1.0
    old = dict(est, valid_c=est["valid"], valid_s=est["valid"], valid_o=est["valid"], valid_l=est["valid"])
    assert fb.score(truth, old)["metrics"]["signals"]["T_c"]["shift"]["nrmse"] == pytest.approx(0.0)
    shares = fb.score(truth, est)["valid_shares_by_signal"]
    assert shares["T_c"][0]["share"] == pytest.approx(1.0) and shares["T_L"][0]["share"] == pytest.approx(0.0)
