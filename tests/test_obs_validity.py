"""Validity that means something (issue 11 items 2-3) on the synthetic driveline (test_obs_model.py):
short input gaps hold the observer (no reset, invalid while stale, valid again without re-settling),
slopes robust to near-coincident stamps, a start in motion with a wound-up shaft and a wheel-speed scale
error never confidently wrong, validity per output (T_c / T_o) from the observers' own convergence.

"Confidently wrong" as in benchmarks/fleet.py: flagged valid while |error| > 25 % of the drive's peak
|truth| for longer than 50 ms.
"""
from dataclasses import replace

import numpy as np
import pytest

from estimator.calibration import load_calibration
from estimator.kernel.core import EstimatorCore
from test_obs_model import bus, run_core, simulate

VARIANTS = ("paper", "improved", "kalman")


@pytest.fixture(scope="module")
def cal():
    return load_calibration()


@pytest.fixture(scope="module")
def drive():
    return simulate(T_end=2.2, t_shift=1.2)


@pytest.fixture(scope="module")
def samples(drive):
    return bus(drive, profile="production", seed=1)


def flags(ests, name):
    return np.array([e.t for e in ests]), np.array([bool(getattr(e, name)) for e in ests])


def first_valid_after(ests, name, t_from):
    return next(e.t for e in ests if e.t >= t_from and getattr(e, name))


def truth_at(sim, name, t):
    return np.interp(t, sim["t"], sim[name])


def confidently_wrong(sim, ests, name, flag, fraction=0.25, min_duration=0.05):
    """Longest stretch (s) flagged valid with |error| > fraction x peak |truth|."""
    t = np.array([e.t for e in ests])
    x = np.array([getattr(e, name) for e in ests])
    v = np.array([bool(getattr(e, flag)) for e in ests])
    bad = v & (np.abs(x - truth_at(sim, name, t)) > fraction * np.max(np.abs(sim[name])))
    longest = run = 0.0
    for j in range(1, len(t)):
        run = run + (t[j] - t[j - 1]) if bad[j] else 0.0
        longest = max(longest, run)
    return longest


def without(samples, name, a, b):
    return [s for s in samples if not (s[1] == name and a <= s[0] < b)]


# ------------------------------------------------------------------ short gaps hold, long gaps reset
@pytest.mark.parametrize("variant", VARIANTS)
def test_a_short_turbine_gap_holds_the_observer_and_recovers_within_100_ms(cal, samples, variant):
    """omega_t missing 0.85-0.95 s (before the shift at 1.2 s): invalid from the first overdue sample
    (3 usual intervals) until it is back, not reset meanwhile, T_c valid again <= 100 ms after it returns
    (the goal; measured: improved 20 ms = 3 UIO corrections, paper 75 ms = its UIO's 2 % settling,
    kalman 10 ms = its second turbine sample back, both consistent with the covariance grown over the gap;
    it was 380 ms while the converter map took the held turbine speed through the gap)."""
    clean = run_core(EstimatorCore(cal, variant), samples)
    cut = without(samples, "omega_t", 0.85, 0.95)
    last = max(s[0] for s in cut if s[1] == "omega_t" and s[0] < 0.85)
    back = min(s[0] for s in cut if s[1] == "omega_t" and s[0] >= 0.95)
    core = EstimatorCore(cal, variant)
    ests = run_core(core, cut)
    t, vc = flags(ests, "valid_c")
    assert flags(clean, "valid_c")[1][(t > 0.8) & (t < 1.15)].all()
    assert core.n_resets == 0                                      # held, never reset
    assert not vc[(t > last + core.timeout) & (t < back)].any()    # invalid while stale
    assert not vc[(t > last + 0.035) & (t < back)].any()           # ... from the first overdue sample
    rec = first_valid_after(ests, "valid_c", back) - back
    assert rec <= 0.100, f"{variant}: valid again {1e3 * rec:.0f} ms after"
    # and what it claims then is right (the clean run's estimate within 10 % of the peak T_c)
    peak = max(abs(x.T_c) for x in clean)
    e = {round(x.t, 6): x for x in ests}
    assert all(abs(e[round(x.t, 6)].T_c - x.T_c) < 0.1 * peak for x in clean
               if back + rec <= x.t < back + 0.2 and e[round(x.t, 6)].valid_c)


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_gap_longer_than_the_hold_resets_and_settles_again(cal, samples, variant):
    """omega_t missing 0.2-0.75 s, stale (older than the 0.1 s timeout) for longer than the hold (0.3 s
    here; the packaged [validity] hold_time is 0.5 s): the observer is reset once, and no estimate is
    valid before it has settled again after the input is back."""
    cut = without(samples, "omega_t", 0.2, 0.75)
    back = min(s[0] for s in cut if s[1] == "omega_t" and s[0] >= 0.75)
    assert EstimatorCore(cal, variant).hold_time == cal.validity.hold_time == 0.5
    core = EstimatorCore(cal, variant, hold_time=0.3)
    ests = run_core(core, cut)
    assert core.n_resets == 1
    t, v = flags(ests, "valid")
    assert not v[(t > 0.2 + core.timeout) & (t < back + core.settle_time)].any()
    assert flags(ests, "valid_c")[1][(t > back + core.settle_time + 0.05) & (t < 1.6)].any()


def test_estimates_coast_while_an_input_is_stale(cal, samples):
    """While held, the improved observer keeps stepping: estimates are its model's, not zeros, invalid."""
    cut = without(samples, "omega_t", 0.85, 0.95)
    ests = [e for e in run_core(EstimatorCore(cal, "improved"), cut) if 0.90 < e.t < 0.95]
    assert ests and not any(e.valid for e in ests)
    assert all(e.T_c > 50.0 and e.T_o > 1000.0 for e in ests)        # ~150 / ~2000 N m in this drive


def test_hold_time_zero_resets_as_before(cal, samples):
    core = EstimatorCore(cal, "improved", hold_time=0.0)
    run_core(core, without(samples, "omega_t", 0.85, 0.95))
    assert core.n_resets == 1


# ------------------------------------------------------------------ slopes: a floor on the interval
def _near_coincident(samples, names, t_at, dv, dt=1e-3):
    """(reference, faulted): the frame of ``names`` at or after t_at moved to 5 us before a step of the
    core's 1 ms grid (anchored on the first sample); the faulted one has a copy of it 10 us later, one
    quantum ``dv`` higher, so the two fall into consecutive steps."""
    t0 = samples[0][0]
    j = next(i for i, s in enumerate(samples) if s[1] == names[0] and s[0] >= t_at)
    ts = samples[j][0]
    t_step = t0 + np.ceil((ts - t0) / dt) * dt
    moved = [(t_step - 5e-6, n, v) if (n in names and abs(t - ts) < 1e-9) else (t, n, v) for t, n, v in samples]
    moved.sort(key=lambda s: s[0])
    extra = [(t_step + 5e-6, n, v + dv) for t, n, v in moved if n in names and t == t_step - 5e-6]
    return moved, sorted(moved + extra, key=lambda s: s[0])


@pytest.mark.parametrize("names,dv", [(("omega_out",), 0.026), (("v_w_fl", "v_w_fr"), 0.0087)],
                         ids=["output-shaft", "wheels"])
def test_two_frames_10_us_apart_do_not_move_T_o(cal, samples, names, dv):
    """Issue 11 cause 5: two frames 10 us apart made T_o jump to 14.5 kN m, flagged valid. With the floor
    on the slope interval ([improved] slope_min_interval 4 ms) T_o moves < 20 N m (measured 0-1 N m);
    without it (slope_min_interval = 0, the former behaviour) by kN m — the test can fail."""
    good, bad = _near_coincident(samples, names, 1.0, dv)
    ref = {round(e.t, 6): e.T_o for e in run_core(EstimatorCore(cal, "improved"), good)}

    def worst(c):
        ests = run_core(EstimatorCore(c, "improved"), bad)
        return max(abs(e.T_o - ref[round(e.t, 6)]) for e in ests if 1.0 <= e.t < 1.15)

    assert worst(cal) < 20.0
    no_floor = replace(cal, improved=type(cal.improved)("improved", {**cal.improved.as_dict(),
                                                                      "slope_min_interval": 0.0}))
    assert worst(no_floor) > 500.0


# ------------------------------------------------------------------ a start in motion
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("wind,wheel_scale", [(0.85, 1.0), (1.6, 1.02), (0.2, 0.98)],
                         ids=["near-steady", "wound-up+2%", "unwound-2%"])
def test_a_start_in_motion_is_never_confidently_wrong(cal, variant, wind, wheel_scale):
    """The drive starts at 8 m/s in 1st under load, the shaft wound to 0.2-1.6 x its steady twist, the
    wheel speeds 2 % off r_w; a 1-2 upshift at 1.2 s. No output is flagged valid while > 25 % of its peak
    off for > 50 ms, and each is valid within the first second. (The paper's split, eqs. 16-17 at every
    step, is not held: with no wheel-scale estimate its T_o is 10-20 % off and the split multiplies that
    where one clutch carries nothing — what the paper gives on such a bus; its T_c and T_o are held.)"""
    sim = simulate(T_end=2.2, t_shift=1.2, wind=wind)
    ests = run_core(EstimatorCore(cal, variant), bus(sim, profile="production", seed=3, wheel_scale=wheel_scale))
    held = (("T_c", "valid_c"), ("T_o", "valid_o"))
    if variant != "paper":
        held += (("T_c1", "valid_c"), ("T_c2", "valid_c"))
    for name, flag in held:
        assert confidently_wrong(sim, ests, name, flag) <= 0.05, (variant, name)
    assert first_valid_after(ests, "valid_c", 0.0) < 1.0
    assert first_valid_after(ests, "valid_o", 0.0) < 1.0


def test_the_wheel_scale_bias_is_not_set_by_the_first_sample(cal):
    """Cause 2: the bias was set from the first wheel sample's ratio (clipped at 5 %) while the shaft was
    winding up. Now it starts from the prior 0 and is a least-squares fit: in a drive starting with the
    shaft wound to 1.6 x its steady twist (true bias 0) its first learnt value is 1.5 % (before: the 5 %
    clip) and 1.1 % after 1 s (before 3.2 %). It still touches the clip transiently in this wind-up (the
    speeds oscillate +-20 %): not held."""
    sim = simulate(T_end=1.0, shift=False, wind=1.6)
    core = EstimatorCore(cal, "improved")
    betas = []
    for ts, nm, v in bus(sim, profile="production", seed=3):
        core.advance(ts - 1e-12)
        core.update(nm, ts, v)
        betas.append(core.observer.beta)
    assert abs(next(b for b in betas if b)) < 0.02
    assert abs(betas[-1]) < 0.015


# ------------------------------------------------------------------ per output
def test_T_c_is_valid_before_the_twist_loop_has_converged(cal, samples):
    """Validity per output: T_c (3 UIO corrections) long before T_o (its residual, not before the twist
    loop's designed settling 0.8 s from the start), measured 0.25 / 0.81 s."""
    ests = run_core(EstimatorCore(cal, "improved"), samples)
    t_c, t_o = first_valid_after(ests, "valid_c", 0.0), first_valid_after(ests, "valid_o", 0.0)
    assert t_c <= 0.26 and t_c + 0.1 < t_o < 1.0
    assert all(e.valid == (e.valid_c and e.valid_o) for e in ests)


# ------------------------------------------------------------------ the usual interval is re-learnt
def _burst_start(samples, every=2, t_burst=0.2, gap=0.003):
    """Every `every`-th sample of each measurement (a slower bus), and the ones before `t_burst` stamped in a
    burst `gap` apart from `t_burst` on (a receive backlog, a gateway forwarding what it buffered), each with
    the drive's value at its new stamp."""
    seen: dict[str, int] = {}
    kept = []
    series: dict[str, list] = {}
    for ts, nm, val in samples:
        series.setdefault(nm, []).append((ts, val))
        n = seen.get(nm, 0)
        seen[nm] = n + 1
        if n % every == 0:
            kept.append((ts, nm, val))
    early: dict[str, int] = {}
    out = []
    for ts, nm, val in kept:
        if ts < t_burst:
            j = early.get(nm, 0)
            early[nm] = j + 1
            ts = t_burst + gap * j
            val = min(series[nm], key=lambda s: abs(s[0] - ts))[1]
        out.append((ts, nm, val))
    out.sort(key=lambda s: s[0])
    return out


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_burst_at_the_start_does_not_fix_the_usual_interval(cal, samples, variant):
    """Frames 3 ms apart at the start, then every 20 / 40 ms: the usual interval (Measurements.h_avg, the
    observers' "overdue" test) is learnt afresh after RELEARN_AFTER intervals at the new rate. It was
    fixed at the burst's 3 ms for good: every later sample overdue, never valid (the VM fault suite).
    Valid after the start as on the same bus without the burst. (A burst of *old* values stamped new, as
    the VM suite's sender catching up sends, costs kalman 1.4 s of invalid estimates: its innovations stay
    inconsistent that long; paper and improved are valid as without it.)"""
    slow = _burst_start(samples, t_burst=-1.0)           # the same slower bus, no burst
    burst = _burst_start(samples)
    ref = run_core(EstimatorCore(cal, variant), slow)
    ests = run_core(EstimatorCore(cal, variant), burst)
    t, v = flags(ests, "valid_c")
    tr, vr = flags(ref, "valid_c")
    win, winr = (t > 0.7) & (t < 1.15), (tr > 0.7) & (tr < 1.15)
    assert vr[winr].mean() > 0.9, f"{variant}: the reference itself is not valid ({vr[winr].mean():.2f})"
    assert v[win].mean() >= vr[winr].mean() - 0.02, f"{variant}: {v[win].mean():.2f} valid vs {vr[winr].mean():.2f}"
    t, vo = flags(ests, "valid_o")
    assert vo[t > 1.6].any(), f"{variant}: T_o never valid after a start burst"


def test_one_gap_or_one_burst_keeps_the_usual_interval(cal):
    """A single long interval (a gap) or two short ones (a burst) are not the new rate: an input 3 usual
    intervals old is still overdue afterwards."""
    from estimator.kernel.contract import MEASUREMENT_INDEX
    from estimator.kernel.observers.base import Measurements

    i = MEASUREMENT_INDEX["omega_t"]
    for extra in ([0.5], [0.501, 0.502], [0.6, 0.601, 0.602]):
        m = Measurements()
        m.dt = 0.001
        ts = [0.01 * j for j in range(1, 30)] + [0.29 + x for x in extra] + [0.9 + 0.01 * j for j in range(3)]
        for s in ts:
            m.note_interval(i, s)
            m.set("omega_t", 0.0, stamp=s)
        m.t = ts[-1] + 0.035                            # 3.5 usual intervals after the last sample
        assert m.late(i), extra
        m.t = ts[-1] + 0.025
        assert not m.late(i), extra
