"""The coast branch's pump torque from the ECU's drag (issue 11 item 3; docs/observers.md "Validity" and "The
improved variant" item 6, `[improved] ecu_fusion_coast = true`, opt-in): where the calibration's converter map is a
guess (SR > 1), T_t is the per-node coast scale learnt from the ECU's drag at a steady engine, fused with the live
engine balance (eq. 1, J_e domega_e = T_e - T_p) by their variances, the ECU's gain/bias error counted once (it is in
both). T_c's claim (ok_m) and T_o's (its eq. 21 reference) use that fused 1-sigma: the estimate is better known on
coast, the claim is not loosened. Tuning car 1000 (not a test car), a coast downshift 2-1: before
(ecu_fusion_coast = false, packaged) T_c was claimed in 71 % of its shift window, T_o in 67 % (the map's 50 %
tolerance until the ECU's scale had replaced it, ~0.7 s, and again at the speed ratios of the rev-matching blip).

Also the speed tracks' slope with samples faster than half its floor on the interval (1 ms, the `paper` sensor
profile): it stayed 0, so J_e domega_e was missing from the engine balance."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet, harness  # noqa: E402
from replay_util import replay_with  # noqa: E402

SIGNALS = ("T_c", "T_c1", "T_c2", "T_o")


def _replay(log, **improved):
    return replay_with(log, improved=improved)


@pytest.fixture(scope="module")
def coast_downshift(tmp_path_factory):
    log = tmp_path_factory.mktemp("coast-fusion") / "drive.log"
    fleet.write_drive_log(1000, "coast downshift", log)
    before = _replay(log, ecu_fusion_coast=False)
    after = _replay(log, ecu_fusion_coast=True)
    return before, after


def _share(est, truth, signal):
    w = harness.shift_window_valid_shares(truth, est, signal=signal)
    assert len(w) == 1
    return w[0]["share"]


def test_the_coast_fusion_is_opt_in():
    """Packaged false: on the own plant (its ECU +4 %, -4 N m) the coast branch would be the ECU's error (the coast
    downshift's steady T_c 10.2 -> 14.7 %, tests/test_obs_plant.py), and on test cars 5-19 the wider claim shows more
    confidently-wrong intervals (143 -> 150; docs/accuracy.md "The coast branch")."""
    from estimator.calibration import load_calibration

    im = load_calibration().improved
    assert not im.ecu_fusion_coast and not im.ecu_fusion


def test_coast_t_c_and_t_o_are_claimed_more_of_the_shift_window(coast_downshift):
    (b, tb), (a, ta) = coast_downshift
    assert _share(b, tb, "T_c") < 0.75 and _share(b, tb, "T_o") < 0.70       # before: 0.714, 0.672
    assert _share(a, ta, "T_c") >= 0.80 and _share(a, ta, "T_o") >= 0.99     # after: 0.807, 1.0


def test_no_confidently_wrong_coast_output_and_the_claim_still_applies(coast_downshift):
    (_, _), (a, ta) = coast_downshift
    assert [iv for s in SIGNALS for iv in harness.confidently_wrong(ta, a, s)] == []
    # where T_c is claimed its error is within the claim's criterion (25 % of the drive's peak |T_c|) ...
    x, v = harness.held_estimates(ta, a, "T_c")
    tc = np.asarray(ta["T_c"], dtype=float)
    assert np.max(np.abs(x - tc)[v]) < 0.25 * np.max(np.abs(tc))
    # ... and the claim is still taken away in the rev-matching blip (the engine accelerates at SR 1.1-1.3,
    # speed ratios the ECU's scale has not seen: J_e's error times domega_e, ~10 N m, is in the balance)
    t = np.asarray(ta["t"], dtype=float)
    blip = (t > 1.5) & (t < 1.75)
    assert v[blip].mean() < 0.5


def test_a_coast_start_is_claimed_without_waiting_for_the_scale(coast_downshift):
    """The drive starts coasting at SR 1.55: the live balance is as good as the ECU from its first sample, the
    learnt scale takes over as it learns. Before, T_c was claimed only once the scale had replaced the map's 50 %
    tolerance (0.74 s)."""
    (b, tb), (a, ta) = coast_downshift
    t = np.asarray(ta["t"], dtype=float)
    early = (t > 0.3) & (t < 0.7)
    _, v0 = harness.held_estimates(tb, b, "T_c")
    _, v1 = harness.held_estimates(ta, a, "T_c")
    assert not v0[early].any() and v1[early].all()


def test_a_track_of_samples_faster_than_half_the_interval_floor_has_a_slope():
    """Samples 1 ms apart, floor on the slope's interval 4 ms: the slope over the last sample it was taken at
    (before: the one before the last was only 2 ms back, so no slope was ever taken and it stayed 0)."""
    from estimator.kernel.observers.improved import Track

    tk = Track(1.0, 0.0, 0.004)
    for k in range(40):
        t = 1e-3 * k
        tk.add(t, 100.0 + 250.0 * t)          # 250 rad/s^2
    assert tk.slope == pytest.approx(250.0, rel=1e-6)
    # samples at or over the floor: each slope over the last interval, as before
    tk = Track(1.0, 0.0, 0.004)
    for k in range(10):
        t = 0.01 * k
        tk.add(t, 100.0 + 50.0 * t * t)
    assert tk.slope == pytest.approx(50.0 * (0.09 + 0.08), rel=1e-9)
