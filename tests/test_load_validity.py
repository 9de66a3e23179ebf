"""The load torque's own flag (LoadEstValid, docs/observers.md "Validity"): T_L = T_o - J_v domega_w (eq. 22)
is claimed only while its inertia term, with the car's mass known to [validity] load_mass_tolerance, stays
within the claim. Tuning car 1002 (not a test car): a tip-in with the car heavier than the calibration —
before, T_L was flagged valid (on T_o's flag) 1.19-6.0 s while 945 N·m off a 110 N·m peak."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet, harness  # noqa: E402


def _run(tmp_path_factory, car, cls):
    log = tmp_path_factory.mktemp("load-validity") / "drive.log"
    fleet.write_drive_log(car, cls, log)
    return harness.replay_service(log, "improved")


@pytest.fixture(scope="module")
def tip_in(tmp_path_factory):
    return _run(tmp_path_factory, 1002, "tip-in")


@pytest.fixture(scope="module")
def random_drive(tmp_path_factory):
    return _run(tmp_path_factory, 1002, "random")


def test_an_accelerating_car_of_unknown_mass_does_not_claim_its_load_torque(tip_in):
    est, truth = tip_in
    assert harness.confidently_wrong(truth, est, "T_L") == []
    _, v_o = harness.held_estimates(truth, est, "T_o")
    x_L, v_L = harness.held_estimates(truth, est, "T_L")
    assert v_o.mean() > 0.5                                 # T_o is claimed: its flag is its own
    err = np.abs(x_L - np.asarray(truth["T_L"]))
    assert (v_o & ~v_L & (err > 300.0)).sum() > 100        # what T_o's flag alone claimed of T_L, > 1 s


def test_the_load_flag_is_claimed_in_steady_driving_and_only_with_T_o(random_drive):
    est, truth = random_drive
    v_o, v_l, v = (np.asarray(est[k], dtype=bool) for k in ("valid_o", "valid_l", "valid"))
    assert not (v_l & ~v_o).any()
    assert v_l.mean() > 0.3                                 # a random drive has steady stretches
    assert (v & ~v_l).any()                                 # `valid` (all outputs) does not wait for T_L
