"""The Kalman baseline through an input gap (issue 11.2, issue 12.8): it coasts on its own model, is valid
again within 100 ms after the input returns when the coasted state is consistent with the returned
samples, and is not when they show it is not (estimator/kernel/observers/kalman.py, Consistency)."""
import numpy as np

from estimator.kernel.core import EstimatorCore
from estimator.kernel.observers.kalman import N_BACK, NIS_START, Consistency
from test_obs_model import run_core
from test_obs_validity import cal, drive, first_valid_after, flags, samples, truth_at, without  # noqa: F401


def _gap(samples, name="omega_t", a=0.85, b=0.95):
    cut = without(samples, name, a, b)
    return cut, min(s[0] for s in cut if s[1] == name and s[0] >= b)


# ------------------------------------------------------------------ the gate on its own
def test_consistent_returned_samples_resume_the_state_before_the_gap():
    c = Consistency(30.0, 300.0)
    assert c.nis == NIS_START and not c.hold(False, False)      # nothing shown yet
    for _ in range(60):
        c.add(1.0, 1)
    assert c.hold(False, False)
    for _ in range(5):
        c.add(100.0, 1)                                          # inside the hysteresis band: still valid
    assert c.hold(False, False) and c.nis > 30.0
    assert not c.hold(False, True)                               # input 1 overdue: not claimed
    for j in range(N_BACK):
        assert not c.hold(False, False)                          # back, not checked yet
        c.add(5.0, 1)                                            # returned samples within the gate
    assert c.hold(False, False)                                  # resumed, hysteresis as before the gap


def test_an_inconsistent_returned_sample_must_show_consistency_afresh():
    c = Consistency(30.0, 300.0)
    for _ in range(60):
        c.add(1.0, 1)
    assert c.hold(False, False)
    c.hold(True, False)
    c.add(1.0, 1)                         # the input that was not overdue: not one of the checks
    c.add(1.0, 0)
    c.add(80.0, 0)                        # the second returned sample outside the gate
    assert not c.hold(False, False) and c.nis >= 80.0
    n = 0
    while not c.hold(False, False):
        c.add(1.0, 0)
        n += 1
    assert n > 5                          # it came below the entry threshold again, sample by sample


# ------------------------------------------------------------------ on the synthetic driveline
def test_kalman_coasts_on_its_model_through_a_turbine_gap(cal, drive, samples):
    """omega_t missing 100 ms: T_c stays within 5 % of the peak of the truth meanwhile and after the return
    (the converter map took the held turbine speed: omega_t's estimate ran 250 rad/s off, T_c 15 % low in
    the gap and 38 % high after it)."""
    cut, back = _gap(samples)
    ests = run_core(EstimatorCore(cal, "kalman"), cut)
    t = np.array([e.t for e in ests])
    err = np.abs(np.array([e.T_c for e in ests]) - truth_at(drive, "T_c", t))
    win = (t > 0.85) & (t < back + 0.1)
    assert err[win].max() < 0.05 * np.max(np.abs(drive["T_c"])), f"{err[win].max():.1f} N m"
    assert first_valid_after(ests, "valid_c", back) - back <= 0.015          # 10 ms: the second sample back


def test_kalman_is_not_valid_after_a_gap_when_the_returned_turbine_disagrees(cal, samples):
    """The turbine speed comes back 20 rad/s (4 %) off what it was (a sensor fault during the gap): the
    returned innovations are far outside the grown covariance, so T_c is not claimed within the 100 ms
    that a consistent return takes, although the consistency before the gap was good."""
    cut, back = _gap(samples)
    bad = [(ts, nm, v + 20.0 if nm == "omega_t" and ts >= back else v) for ts, nm, v in cut]
    ests = run_core(EstimatorCore(cal, "kalman"), bad)
    t, vc = flags(ests, "valid_c")
    assert vc[(t > 0.75) & (t < 0.85)].all()
    assert not vc[(t >= back) & (t < back + 0.1)].any()
