"""The plausibility checks skip a cross check whose inputs and clock state did not change
(estimator/kernel/plausibility.py, `dirty` / `x_due`): on random frame sequences full of faults (spikes,
frozen speeds, offsets, wrong gears, not-available patterns, gaps that make inputs stale, restarts,
time going back) every verdict, count and message equals that of the same checks evaluating every cross
check after every frame (`x_due` forced into the past before each cross())."""
from __future__ import annotations

import random
from types import SimpleNamespace

import pytest

from estimator.calibration import load_calibration
from estimator.kernel.contract import (A_X, GEAR_ACTUAL, GEAR_TARGET, MEASUREMENT_NAMES, N_MEAS, OMEGA_E,
                                       OMEGA_OUT, OMEGA_S1, OMEGA_S2, OMEGA_T, P_BRAKE, PEDAL, PLAUS_NAMES,
                                       T_E_ECU, V_W_FL, V_W_FR, V_W_RL, V_W_RR)
from estimator.kernel.plausibility import Plausibility

MESSAGES = ((OMEGA_E, T_E_ECU, PEDAL), (OMEGA_T, OMEGA_S1, OMEGA_S2), (GEAR_ACTUAL, OMEGA_OUT, GEAR_TARGET),
            (V_W_FL, V_W_FR, V_W_RL, V_W_RR), (P_BRAKE, A_X))
#: how often each message comes: the transmission's rarely, so that time alone (a gear becoming steady,
#: a debounce ending, an input going stale) turns verdicts between its frames, at the others' frames
WEIGHTS = (0.25, 0.15, 0.15, 0.25, 0.2)
STALE = 0.02            # s: a sample this old is not used (the transmission's frames ~6 ms apart)


def calibration(axle: str, debounce: float, lock_settle: float):
    """The packaged calibration with short times and tight tolerances: every check turns often."""
    cal = load_calibration()
    pc = {k: getattr(cal.plausibility, k) for k in (
        "max_rate_powertrain", "max_rate_input_shafts", "max_rate_wheels", "frozen_move_powertrain",
        "frozen_move_wheels", "still_powertrain", "still_wheels")}
    pc.update(frozen_time=0.03, debounce=debounce, lock_settle=lock_settle, lock_tolerance=8.0, ratio_tolerance=0.03,
              wheel_tolerance=0.05, lock_min_speed=40.0, ratio_min_speed=10.0, wheel_min_speed=1.0)
    d = cal.driveline
    return SimpleNamespace(plausibility=SimpleNamespace(**pc), vehicle=SimpleNamespace(driven_axle=axle),
                           driveline=SimpleNamespace(gear_ratios=list(d.gear_ratios), i_f=d.i_f, r_w=d.r_w))


class Drive:
    """A driveline's speeds with faults switched on and off at random."""

    def __init__(self, rng: random.Random, cal):
        self.rng = rng
        self.ratios = cal.driveline.gear_ratios
        self.k_w = cal.driveline.r_w / cal.driveline.i_f
        self.out = 80.0
        self.ga = self.gt = 2
        self.faults: dict[str, tuple] = {}      # fault -> (end time, the measurement it hits)
        self.held: dict[int, float] = {}

    def step(self, t: float) -> None:
        r = self.rng
        self.out = min(400.0, max(0.0, self.out + r.gauss(0.0, 2.0) + 0.01 * (100.0 - self.out)))
        if r.random() < 0.0005:
            self.out = 0.0                      # standstill: constant speeds are not frozen
        if self.ga == self.gt and r.random() < 0.01:
            self.gt = min(len(self.ratios), max(1, self.ga + r.choice((-1, 1))))
        elif self.ga != self.gt and r.random() < 0.05:
            self.ga = self.gt
        for f in [f for f, (end, _) in self.faults.items() if end < t]:
            del self.faults[f]
            self.held = {}
        if r.random() < 0.02:
            self.faults[r.choice(("lock", "ratio", "wheels", "freeze", "freeze all", "spike", "sna", "gear"))] = \
                (t + r.uniform(0.005, 0.2), r.randrange(N_MEAS))

    def value(self, i: int, t: float):
        """The sample of measurement `i` at `t`: a float, or None (a not-available pattern)."""
        r, f = self.rng, self.faults
        if "sna" in f and f["sna"][1] == i:
            return None
        g = self.ga
        if i == GEAR_ACTUAL:
            return float(g + (1 if "gear" in f and g < len(self.ratios) else 0))
        if i == GEAR_TARGET:
            return float(self.gt)
        w_s = self.ratios[g - 1] * self.out
        if i == OMEGA_OUT:
            v = self.out * (1.25 if "ratio" in f else 1.0)
        elif i == (OMEGA_S1 if g % 2 == 1 else OMEGA_S2):
            v = w_s
        elif i in (OMEGA_S1, OMEGA_S2):
            v = 0.6 * w_s
        elif i == OMEGA_T:
            v = w_s + (40.0 if "lock" in f else 0.0)
        elif i == OMEGA_E:
            v = w_s + 5.0
        elif i in (V_W_FL, V_W_FR, V_W_RL, V_W_RR):
            v = self.k_w * self.out * (0.8 if "wheels" in f else 1.0)
        else:
            return r.uniform(0.0, 1.0)
        if i != OMEGA_OUT or "ratio" not in f:
            v += r.gauss(0.0, 0.05)
        if "freeze all" in f or "freeze" in f and f["freeze"][1] == i:
            v = self.held.setdefault(i, v)
        if "spike" in f and r.random() < 0.2:
            v += r.choice((-1.0, 1.0)) * 300.0
        return v


def state(p: Plausibility) -> tuple:
    return (tuple(p.implausible(i) for i in range(N_MEAS)), p.totals(), p.by_measurement(), p.by_check(),
            p.n_events, p.last_text)


@pytest.mark.parametrize("seed,axle,debounce,lock_settle", [
    (1, "front", 0.015, 0.02), (2, "rear", 0.015, 0.02),        # debounce, gear settle shorter than STALE
    (3, "front", 0.03, 0.004), (4, "rear", 0.03, 0.004)])       # a gear steady long before a sample is stale
def test_skipped_cross_checks_change_nothing(seed, axle, debounce, lock_settle):
    rng = random.Random(seed)
    cal = calibration(axle, debounce, lock_settle)
    mapped = range(N_MEAS)
    fast, full = Plausibility(cal, mapped, STALE), Plausibility(cal, mapped, STALE)
    drive = Drive(rng, cal)
    silent = -1                               # a message silent for a while (its inputs go stale)
    silent_until = 0.0
    t = 0.0
    skipped = 0
    for k in range(30000):
        t += rng.uniform(0.0, 0.002) if rng.random() > 0.002 else rng.uniform(0.01, 0.1)
        if rng.random() < 0.0005:
            t -= rng.uniform(0.0, 0.05)       # time going back (not after the pipeline's clamp: still exact)
        if rng.random() < 0.0003:
            fast.restart()
            full.restart()
        drive.step(t)
        if t > silent_until and rng.random() < 0.02:
            silent, silent_until = rng.randrange(len(MESSAGES)), t + rng.uniform(0.005, 0.06)
        m = rng.choices(range(len(MESSAGES)), WEIGHTS)[0]
        if m == silent and t < silent_until:
            continue
        for i in MESSAGES[m] if rng.random() < 0.7 else (rng.choice(MESSAGES[m]),):   # (or one signal)
            v = drive.value(i, t)
            if v is None:
                fast.not_available(i, t)
                full.not_available(i, t)
            else:
                assert fast.sample(i, t, v) == full.sample(i, t, v), (k, MEASUREMENT_NAMES[i])
        if fast.dirty == 0 and fast.x_t <= t < fast.x_due:
            skipped += 1
        full.x_due = -float("inf")              # every check evaluated
        n = fast.cross(t)
        assert n == full.cross(t), k
        if hasattr(fast, "newly"):              # (plain Python; compiled, a C array)
            assert [fast.newly[j] for j in range(n)] == [full.newly[j] for j in range(n)], k
        assert state(fast) == state(full), k
    totals = fast.totals()
    assert all(totals[name] > 0 for name in PLAUS_NAMES), totals      # every kind happened
    assert len(fast.by_check()) == 3, fast.by_check()                 # every cross check failed
    assert skipped > 2000                                             # and many evaluations were skipped
