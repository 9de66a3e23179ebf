"""The split's flag (SplitEstValid) as a claim about its error (issue 11 item 3; docs/observers.md "The split's
claim", [validity] split_timing_uncertainty, stiffness_tolerance): in a shift `improved` claims T_c1/T_c2 only
while the 1-sigma of eqs. (16)-(17) — T_c's and T_o's errors through split.condition, of which the parts common
to both since the twist loop last closed cancel, plus T_c_hat's lag against T_o_hat times dT_c/dt — times
claim_sigmas stays within the claim of the clutches' scale.

Tuning cars (not test cars), found with benchmarks/cw_diagnose.py: car 1004's tip-out during a 3-4 torque phase
(T_c falls ~200 -> 0 N·m in 0.2 s, T_c_hat lags T_o_hat, the split handed ~200 N·m to clutch 2 against a true
9 N·m, flagged valid), car 1000's random drive (a 5-4 torque phase, T_c1 329 N·m against a true 0)."""
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks import fleet, harness  # noqa: E402

SPLIT = ("T_c1", "T_c2")


def _replay(log, **validity):
    from estimator.calibration import Section
    from estimator.kernel.pipeline import Pipeline
    from estimator.service.replay import run_replay
    from estimator.service.setup import load_setup

    s = load_setup(None, {"estimator": {"variant": "improved"}})
    cal = s.calibration
    if validity:
        cal = replace(cal, validity=Section("validity", {**cal.validity.as_dict(), **validity}))
    p = Pipeline(s.config, cal, s.codec, out_codec=s.out_codec)
    res = run_replay([str(log)], p, collect=True)
    return res.estimates, res.truth


def _cw(est, truth, signals=SPLIT):
    return [iv for s in signals for iv in harness.confidently_wrong(truth, est, s)]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("split-claim")
    out = {}
    for car, cls in ((1004, "tip-out"), (1000, "random"), (1000, "power-on upshift")):
        p = d / f"{car}-{cls}.log"
        fleet.write_drive_log(car, cls, p)
        out[(car, cls)] = p
    return out


def test_the_packaged_split_claim_is_on():
    from estimator.calibration import load_calibration

    va = load_calibration().validity
    assert va.claim_sigmas > 0.0 and va.split_timing_uncertainty > 0.0 and va.stiffness_tolerance > 0.0


@pytest.mark.parametrize("case", [(1004, "tip-out"), (1000, "random")])
def test_a_torque_phase_split_the_lag_makes_wrong_is_not_claimed(logs, case):
    # before: only the clip of eqs. (16)-(17) to [0, T_c] (claim_sigmas = 0 switches the split's sigma off)
    before, truth = _replay(logs[case], claim_sigmas=0.0)
    after, truth2 = _replay(logs[case])
    assert len(_cw(before, truth)) >= 1
    assert _cw(after, truth2) == []


def test_split_sigma_is_the_worst_clutch_of_the_split_equations_moved_by_the_errors():
    from estimator.kernel.observers.split import condition, split_pair, split_sigma

    rng = np.random.default_rng(11)
    ratios = [3.78, 2.18, 1.43, 1.03, 0.935, 0.84]
    for _ in range(200):
        g = int(rng.integers(0, 5))
        i_a, i_b = (ratios[g], ratios[g + 1]) if g % 2 == 0 else (ratios[g + 1], ratios[g])
        T_c, T_o = rng.uniform(-100, 400), rng.uniform(-1500, 6000)
        base = split_pair(T_c, T_o, i_a, i_b, 3.7)
        e_c, e_u = rng.uniform(0, 30), rng.uniform(0, 30)
        # each error alone: the split moves the worse clutch by exactly split_sigma
        d_c = max(abs(x - y) for x, y in zip(split_pair(T_c + e_c, T_o, i_a, i_b, 3.7), base))
        d_u = max(abs(x - y) for x, y in zip(split_pair(T_c, T_o + 3.7 * e_u, i_a, i_b, 3.7), base))
        assert split_sigma(i_a, i_b, e_c, 0.0) == pytest.approx(d_c, rel=1e-9, abs=1e-9)
        assert split_sigma(i_a, i_b, 0.0, e_u) == pytest.approx(d_u, rel=1e-9, abs=1e-9)
        assert split_sigma(i_a, i_b, e_c, e_u) == pytest.approx(np.hypot(d_c, d_u), rel=1e-9)
        c_b, c_o = condition(i_a, i_b)
        assert split_sigma(i_a, i_b, 0.0, 1.0) == pytest.approx(c_o)
        assert split_sigma(i_a, i_b, 1.0, 0.0) >= c_b - 1e-12
    assert split_sigma(2.0, 2.0, 10.0, 10.0) == 0.0


def test_an_error_common_to_t_c_and_t_o_does_not_move_the_split_between_the_clutches():
    # why _split_sigma counts only T_c's change since the twist loop last closed: T_o_hat inherited T_c_hat's
    # error dT through the gear (i_f i_a dT) there; eqs. (16)-(17) then put all of dT on the clutch that carried
    # T_c and none of it on the other
    from estimator.kernel.observers.split import split_pair

    i_a, i_b, i_f = 1.43, 1.03, 3.7
    T_ca, T_cb = 150.0, 40.0
    T_o = i_f * (i_a * T_ca + i_b * T_cb)
    for dT in (-30.0, 7.0, 55.0):
        a, b = split_pair(T_ca + T_cb + dT, T_o + i_f * i_a * dT, i_a, i_b, i_f)
        assert a == pytest.approx(T_ca + dT) and b == pytest.approx(T_cb)
        a, b = split_pair(T_ca + T_cb + dT, T_o, i_a, i_b, i_f)      # uncorrelated: amplified
        assert abs(b - T_cb) == pytest.approx(i_a / (i_a - i_b) * abs(dT))


def test_a_power_on_upshift_split_stays_claimed(logs):
    # where the split is right (a power-on upshift: T_c steady through the torque phase, T_o's change
    # within the stiffness's share) the claim is kept; the figures are what this car achieves
    before, truth = _replay(logs[(1000, "power-on upshift")], claim_sigmas=0.0)
    after, truth2 = _replay(logs[(1000, "power-on upshift")])
    assert _cw(after, truth2) == []
    sb = [w["share"] for w in harness.shift_window_valid_shares(truth, before, signal="T_c1")]
    sa = [w["share"] for w in harness.shift_window_valid_shares(truth2, after, signal="T_c1")]
    assert len(sa) == len(sb) and sa
    assert np.median(sa) >= 0.9 and min(sa) >= min(sb) - 0.15
