"""Validity as a claim about the error (issue 11 item 3) on a fleet drive through the bus path: the split
T_c1/T_c2 has its own flag (SplitEstValid), off while eqs. (16)-(17) of a torque phase fall outside
[0, T_c] by more than the claim (docs/observers.md "Validity"). Tuning car 1001 (not a test car), tip-out:
its 3-4 upshift splits a lagging T_c into the on-coming clutch (T_c2 290 N·m against 8, flagged valid
for 170 ms before)."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet, harness  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    log = tmp_path_factory.mktemp("fleet-validity") / "drive.log"
    fleet.write_drive_log(1001, "tip-out", log)
    return harness.replay_service(log, "improved")


def test_an_inconsistent_torque_phase_split_is_not_claimed(run):
    """From 1.07 s the split moves T_c into the on-coming clutch (T_c lags the tip-out: eqs. 16-17 read the
    falling T_o as torque transfer), from 1.12 s clipped to T_c1 = 0, T_c2 = T_c: from there, once the clip
    exceeds the claim, SplitEstValid is off (it was on: one flag for T_c and the split) and EstimateValid
    stays on. Before the clip the split is wrong by 140-250 N·m and still claimed (left: 1.07-1.13 s)."""
    est, truth = run
    t = np.asarray(truth["t"])
    x1, v_s = harness.held_estimates(truth, est, "T_c1")
    x2, _ = harness.held_estimates(truth, est, "T_c2")
    _, v_c = harness.held_estimates(truth, est, "T_c")
    clipped = (t > 1.145) & (t < 1.25) & (x1 == 0.0) & (x2 > 50.0)
    assert clipped.sum() >= 8
    assert not v_s[clipped].any()
    assert v_c[clipped].all()
    # the confidently-wrong T_c2 interval of this shift: 70 ms left (was 1.07-1.23 s, 170 ms)
    cw = [iv for iv in harness.confidently_wrong(truth, est, "T_c2") if iv["t0"] < 1.3 and iv["t1"] > 1.0]
    assert all(iv["duration"] <= 0.1 for iv in cw), cw


def test_the_split_flag_is_what_the_frame_carries(run):
    """valid_s is ClutchTorqueEst.SplitEstValid: never valid without EstimateValid, and the row's `valid`
    (all outputs) never without it."""
    est, _ = run
    v, v_c, v_s = (np.asarray(est[k], dtype=bool) for k in ("valid", "valid_c", "valid_s"))
    assert not (v_s & ~v_c).any()
    assert not (v & ~v_s).any()
    assert (v_c & ~v_s).any()                      # the split's own claim is off at some instants
