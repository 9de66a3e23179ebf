"""T_c's and T_o's flags as a claim about the converter map's error (docs/observers.md "Validity",
[validity] claim_sigmas, converter_tolerance, converter_tolerance_coast): `improved` does not claim T_c while
the 1-sigma of the turbine torque from the map's tolerances at the operating point (sig_t), times claim_sigmas,
exceeds the claim of T_c's scale; T_o not while that sigma through the gear (the twist loop's reference) exceeds
T_o's. Tuning car 1000 (not a test car), a coast downshift: right after the 2-1 the speed ratio is 1.07-1.09, on
the coast branch where the ECU's drag has not yet replaced the map's scale; before (claim_sigmas = 0) T_c1 was
flagged valid 17 N·m off a 53 N·m peak and T_o 254 N·m off a 743 N·m peak (benchmarks/cw_diagnose.py).
These tests take the coast branch's map path (`[improved] ecu_fusion_coast = false`, packaged); the opt-in coast
fusion, whose estimate is right there, is tests/test_coast_fusion.py."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet, harness  # noqa: E402
from replay_util import replay_with  # noqa: E402

SIGNALS = ("T_c", "T_c1", "T_c2", "T_o")


def _replay(log, **validity):
    """The coast branch's map path (ecu_fusion_coast = false) with these [validity] keys."""
    return replay_with(log, improved={"ecu_fusion_coast": False}, validity=validity)


@pytest.fixture(scope="module")
def coast_downshift(tmp_path_factory):
    log = tmp_path_factory.mktemp("map-validity") / "drive.log"
    fleet.write_drive_log(1000, "coast downshift", log)
    return log


def _cw(est, truth):
    return [iv for s in SIGNALS for iv in harness.confidently_wrong(truth, est, s)]


def test_the_packaged_claim_is_checked_and_the_built_in_default_is_the_packaged_one():
    from estimator.calibration import load_calibration

    va = load_calibration().validity
    assert va.claim_sigmas > 0.0 and 0.0 < va.converter_tolerance < va.converter_tolerance_coast


def test_a_coast_branch_the_ecu_has_not_learnt_is_not_claimed(coast_downshift):
    before, truth = _replay(coast_downshift, claim_sigmas=0.0)
    after, truth2 = _replay(coast_downshift)
    assert len(_cw(before, truth)) >= 2                     # T_c1 and T_o after the 2-1, flagged valid
    assert _cw(after, truth2) == []
    t = np.asarray(truth["t"])
    _, v0 = harness.held_estimates(truth, before, "T_c")
    _, v1 = harness.held_estimates(truth2, after, "T_c")
    assert not (v1 & ~v0).any()                             # only ever takes a claim away ...
    lost = v0 & ~v1
    # taken away at the start (the coast branch before the ECU's drag has replaced the map's scale: 0.27-0.72 s)
    # and after the 2-1 (the inertia phase and the new speed ratio, 1.5-1.85 s), nowhere else
    assert lost[t < 0.8].sum() > 10 and lost[(t > 1.4) & (t < 1.9)].sum() > 10
    assert not lost[(t >= 0.8) & (t <= 1.4)].any() and not lost[t >= 1.9].any()
    # where it is taken away after the 2-1, the map's error is real: up to more than the criterion's quarter
    x, _ = harness.held_estimates(truth, before, "T_c")
    err = np.abs(x - np.asarray(truth["T_c"]))
    assert np.max(err[lost & (t > 1.4)]) > 0.25 * np.max(np.abs(truth["T_c"]))
    late = t > 1.0
    assert v1[late].mean() > 0.75                           # before: 1.0


def test_the_claim_is_not_checked_with_claim_sigmas_zero(coast_downshift):
    """claim_sigmas = 0 is the flag as before (convergence only): the replay is the same estimate, more valid."""
    a, _ = _replay(coast_downshift, claim_sigmas=0.0)
    b, _ = _replay(coast_downshift)
    for s in SIGNALS:
        assert np.array_equal(a[s], b[s])                   # the estimates themselves do not change
    assert a["valid_c"].sum() > b["valid_c"].sum()
