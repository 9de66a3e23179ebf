"""Plausibility of the mapped measurements, as an ECU checks its inputs beyond the receive checks. Pure,
deterministic, counted (docs/dbc.md, "Plausibility").

The receive checks (checks.py) judge a frame; this judges the values a frame carries, in SI units, against
physics and against each other:

* ``not_available``: a not-available / error pattern (a DBC value-table entry named SNA / not available /
  invalid / error, e.g. 0xFFFF of a 16-bit speed; the signal map's `invalid` values) — the input stage
  reports it (`not_available`);
* ``rate``: a speed changed faster than `max_rate_powertrain` / `max_rate_input_shafts` (rad/s²) /
  `max_rate_wheels` (m/s²) allow,
  |Δv| > max_rate · (Δt + 5 ms) against the last plausible sample (within `stale` s); the sample is
  dropped, the reference kept, so a single spike is one failure;
* ``frozen``: a speed bit-identical for `frozen_time` while its partner signal (engine <-> turbine, input
  shafts -> output shaft, output shaft -> a driven wheel, a wheel -> the other wheel of its axle) moved
  by more than `frozen_move_*`; a constant value below `still` (standstill) is never frozen; latched
  until the value changes;
* ``inconsistent``: a cross-signal check fails for `debounce` s in a row — the clutch lock (gear steady
  for `lock_settle` s, its input shaft above `lock_min_speed`: turbine and that shaft within
  `lock_tolerance`), the gear ratio (gear steady, output above `ratio_min_speed`: the gear's shaft at
  i_n · omega_out within `ratio_tolerance`) and the wheels (omega_out · r_w / i_f against the mean of the
  driven wheels within `wheel_tolerance`, above `wheel_min_speed`); the measurements of a failed check
  are implausible until it passes again (a check that does not apply keeps its verdict).

A measurement that is implausible is handed to the core as an invalid sample (the path of a timed-out or
out-of-range input): estimates that need it are invalid, the others are not. Counts are onsets per
measurement (a measurement turning implausible of a kind), not frames; a cross-check failure counts once
per onset. Thresholds: the calibration's [plausibility] table (0 switches a check off); without a
calibration only the not-available patterns are checked.

What it costs a frame (the plain-Python fallback runs this for every sample; docs/compiling.md): a sample
of a measurement no check reads (engine torque, pedal, brake, acceleration) only clears its not-available
flag; a speed's sample is its rate and frozen test; the cross checks run after a frame only for the checks
whose inputs got a sample (`dirty`, a bit per check) or when time alone can change a verdict: an input going
stale, the gear becoming steady, a failure's debounce ending — the earliest of these is `x_due`, kept at or
before the true instant, so a check is never skipped when its verdict could change, and skipping one whose
inputs and clock state are unchanged changes nothing (its evaluation would repeat the last one).
"""
from __future__ import annotations

import math

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / libc (_contract.pxd, plausibility.pxd)
    from math import fabs

    from estimator.kernel.contract import (GEAR_ACTUAL, GEAR_TARGET, N_CROSS, N_MEAS, N_PLAUS, OMEGA_E,
                                           OMEGA_OUT, OMEGA_S1, OMEGA_S2, OMEGA_T, P_FROZEN, P_INCONSISTENT,
                                           P_NOT_AVAILABLE, P_RATE, V_W_FL, V_W_FR, V_W_RL, V_W_RR)
from estimator.kernel.contract import MEASUREMENT_NAMES, PLAUS_NAMES

RATE_SLACK = 0.005      # s added to the sample interval of the rate check (stamp jitter, quantisation)
X_LOCK, X_RATIO, X_WHEELS = 0, 1, 2
B_LOCK, B_RATIO, B_WHEELS, B_ALL = 1, 2, 4, 7     # bit of each cross check in `dirty` / `dep`
CROSS_NAMES = ("clutch lock: turbine vs input shaft", "gear vs speed ratio", "output shaft vs wheel speeds")
POWERTRAIN = (0, 1, 2, 3, 4)            # OMEGA_E .. OMEGA_OUT
WHEELS = (5, 6, 7, 8)                   # V_W_FL .. V_W_RR
M_OTHER, M_GEAR, M_SPEED = 0, 1, 2      # what a sample is checked for: nothing (its not-available flag
#                                         only), the gear's steady time, a speed's rate and frozen tests
# the state of a cross check, as the set of its results (bit r + 1 of r = -1 does not apply, 0 fails,
# 1 passes) that change it: passing or not applying (a failure), failing and debouncing (every result),
# failed, its measurements inconsistent until it passes (a pass)
X_QUIET, X_FAILING, X_FLAGGED = 0b010, 0b111, 0b100
DUE_MARGIN = 1e-6       # s: `x_due` this much before the instant it stands for (float rounding of t - t0)
INF = math.inf


class Plausibility:
    """Plausibility state and counts of every measurement (see the module docstring)."""

    def __init__(self, cal=None, mapped=(), stale: float = 0.1):
        """`cal`: a Calibration (None: not-available patterns only); `mapped`: the measurement indices
        the signal map provides; `stale`: s after which a sample is too old for the rate and cross checks."""
        self.on = cal is not None
        self.stale = stale
        self.n_events = 0
        self.last_text = ""
        self.n_new = 0
        if not cython.compiled:
            self.rate_max = [0.0] * N_MEAS
            self.move = [0.0] * N_MEAS
            self.still = [0.0] * N_MEAS
            self.partner = [-1] * N_MEAS
            self.kind = [M_OTHER] * N_MEAS
            self.dep = [0] * N_MEAS
            self.val = [0.0] * N_MEAS
            self.vt = [0.0] * N_MEAS
            self.same_t = [0.0] * N_MEAS
            self.ref0 = [0.0] * N_MEAS
            self.has = [False] * N_MEAS
            self.has_ref0 = [False] * N_MEAS
            self.frozen = [False] * N_MEAS
            self.good = [False] * N_MEAS
            self.na = [False] * N_MEAS
            self.incons = [0] * N_MEAS
            self.counts = [0] * (N_MEAS * N_PLAUS)
            self.kind_total = [0] * N_PLAUS
            self.newly = [0] * (3 * N_CROSS)
            self.x_fail_t = [0.0] * N_CROSS
            self.x_state = [X_QUIET] * N_CROSS
            self.x_inv = [0] * (3 * N_CROSS)
            self.x_n_inv = [0] * N_CROSS
            self.x_counts = [0] * N_CROSS
            self.ratios = [0.0] * 17
        for i in range(N_MEAS * N_PLAUS):
            self.counts[i] = 0
        for i in range(N_PLAUS):
            self.kind_total[i] = 0
        for c in range(N_CROSS):
            self.x_counts[c] = 0
        for i in range(N_MEAS):
            self.rate_max[i] = 0.0
            self.move[i] = 0.0
            self.still[i] = 0.0
            self.partner[i] = -1
            self.kind[i] = M_OTHER
            self.dep[i] = 0
        for i in range(17):
            self.ratios[i] = 0.0
        self.n_gears = 0
        self.i_f = self.r_w = 1.0
        self.wheel_a, self.wheel_b = V_W_FL, V_W_FR
        self.frozen_time = self.debounce = self.lock_settle = 0.0
        self.lock_min_speed = self.lock_tol = self.ratio_min_speed = self.ratio_tol = 0.0
        self.wheel_min_speed = self.wheel_tol = 0.0
        self.mapped_mask = 0
        for i in mapped:
            self.mapped_mask |= 1 << i
        if self.on:
            self._configure(cal)
        self.restart()

    def _configure(self, cal) -> None:
        pc = cal.plausibility
        d = cal.driveline
        self.frozen_time = pc.frozen_time
        self.debounce = pc.debounce
        self.lock_settle = pc.lock_settle
        self.lock_min_speed, self.lock_tol = pc.lock_min_speed, pc.lock_tolerance
        self.ratio_min_speed, self.ratio_tol = pc.ratio_min_speed, pc.ratio_tolerance
        self.wheel_min_speed, self.wheel_tol = pc.wheel_min_speed, pc.wheel_tolerance
        gears = list(d.gear_ratios)
        self.n_gears = min(len(gears), 16)
        for g in range(self.n_gears):
            self.ratios[g + 1] = gears[g]
        self.i_f, self.r_w = d.i_f, d.r_w
        if cal.vehicle.driven_axle == "rear":
            self.wheel_a, self.wheel_b = V_W_RL, V_W_RR
        for i in POWERTRAIN:
            self.rate_max[i] = pc.max_rate_input_shafts if i == OMEGA_S1 or i == OMEGA_S2 else pc.max_rate_powertrain
            self.still[i] = pc.still_powertrain
            self.kind[i] = M_SPEED
        for i in WHEELS:
            self.rate_max[i] = pc.max_rate_wheels
            self.still[i] = pc.still_wheels
            self.kind[i] = M_SPEED
        self.kind[GEAR_ACTUAL] = self.kind[GEAR_TARGET] = M_GEAR
        pairs = ((OMEGA_E, OMEGA_T), (OMEGA_T, OMEGA_E), (OMEGA_S1, OMEGA_OUT), (OMEGA_S2, OMEGA_OUT),
                 (OMEGA_OUT, self.wheel_a), (V_W_FL, V_W_FR), (V_W_FR, V_W_FL), (V_W_RL, V_W_RR),
                 (V_W_RR, V_W_RL))
        for i, p in pairs:
            if (self.mapped_mask >> p) & 1:
                self.partner[i] = p
                self.move[i] = pc.frozen_move_wheels if p >= V_W_FL else pc.frozen_move_powertrain
        # the cross checks that read a measurement (cross: the steady gear reads both gears and both shafts)
        for i in (GEAR_ACTUAL, GEAR_TARGET, OMEGA_S1, OMEGA_S2):
            self.dep[i] = B_LOCK | B_RATIO
        self.dep[OMEGA_T] = B_LOCK
        self.dep[OMEGA_OUT] = B_RATIO | B_WHEELS
        self.dep[self.wheel_a] = B_WHEELS
        self.dep[self.wheel_b] = B_WHEELS

    def restart(self) -> None:
        """Forget the history (a new time base); the counts stay."""
        for i in range(N_MEAS):
            self.has[i] = False
            self.vt[i] = -INF           # (so t - vt[i] <= stale is False: no sample yet)
            self.has_ref0[i] = False
            self.frozen[i] = False
            self.good[i] = False
            self.na[i] = False
            self.incons[i] = 0
        for c in range(N_CROSS):
            self.x_state[c] = X_QUIET
            self.x_n_inv[c] = 0
        self.gear_t = 0.0
        self.n_new = 0
        self.dirty = B_ALL
        self.x_due = -INF               # (the next cross() evaluates every check and sets it)
        self.x_t = -INF

    # ------------------------------------------------------------------------------------ samples
    def not_available(self, i: int, t: float) -> None:
        """Measurement `i` arrived with a not-available / error pattern at `t`."""
        self.good[i] = False
        self.dirty |= self.dep[i]
        if not self.na[i]:
            self.na[i] = True
            self._count(i, P_NOT_AVAILABLE)

    def sample(self, i: int, t: float, v: float) -> int:
        """A sample of measurement `i` (SI). Returns -1 (plausible) or the kind that makes it implausible
        (P_RATE, P_FROZEN, P_INCONSISTENT); the caller hands an implausible one to the core as invalid."""
        self.na[i] = False
        kind = self.kind[i]
        if kind == M_OTHER:             # (no check reads it, and it is never frozen or inconsistent)
            return -1
        self.dirty |= self.dep[i]
        val = self.val
        vt = self.vt
        last = val[i]                   # the last plausible sample, dt ago
        dt = t - vt[i]
        fresh = dt <= self.stale        # (False before the first sample: vt = -inf)
        if kind == M_GEAR:              # no rate, no partner: never frozen
            if not fresh or v != last:
                self.gear_t = t
                self._due_by(t + self.lock_settle)      # (the gear steady then)
            if not (fresh and self.good[i]):
                self._due_by(t + self.stale)            # usable from now on: stale then, if not sampled
            val[i] = v
            vt[i] = t
            self.has[i] = True
            self.good[i] = True
            return P_INCONSISTENT if self.incons[i] > 0 else -1
        rate = self.rate_max[i]
        if fresh and rate > 0.0 and fabs(v - last) > rate * (dt + RATE_SLACK):
            self.good[i] = False
            self._count(i, P_RATE)
            return P_RATE
        p = self.partner[i]
        frozen = False
        if fresh and v == last:
            frozen = self.frozen[i]
            if not frozen and p >= 0 and fabs(v) > self.still[i] and self.frozen_time > 0.0:
                if not self.has_ref0[i]:
                    if self.has[p]:
                        self.ref0[i] = val[p]
                        self.has_ref0[i] = True
                elif (t - self.same_t[i] >= self.frozen_time and self.good[p]
                      and t - vt[p] <= self.stale and fabs(val[p] - self.ref0[i]) > self.move[i]):
                    frozen = True
                    self.frozen[i] = True
                    self._count(i, P_FROZEN)
        else:                           # a new value: not frozen, the partner's value is the reference
            self.same_t[i] = t
            self.frozen[i] = False
            if p >= 0 and self.has[p]:
                self.ref0[i] = val[p]
                self.has_ref0[i] = True
            else:
                self.has_ref0[i] = False
        if not frozen and not (fresh and self.good[i]):
            self._due_by(t + self.stale)                # usable from now on: stale then, if not sampled
        val[i] = v
        vt[i] = t
        self.has[i] = True
        self.good[i] = not frozen
        if frozen:
            return P_FROZEN
        if self.incons[i] > 0:
            return P_INCONSISTENT
        return -1

    def implausible(self, i: int) -> bool:
        """Measurement `i` is implausible now (its last sample failed, it is frozen or inconsistent)."""
        return self.has[i] and (not self.good[i] or self.incons[i] > 0) or self.na[i]

    # ------------------------------------------------------------------------------ cross checks
    def cross(self, t: float) -> int:
        """Evaluate the cross-signal checks at `t` (after a frame's samples). Returns how many
        measurements turned inconsistent now, listed in newly[0:n].

        Only the checks whose inputs changed (`dirty`) are evaluated, all of them once `x_due` is reached
        (or time went back): the verdicts are those of evaluating every check after every frame."""
        if not self.on:
            return 0
        d = self.dirty
        full = t >= self.x_due or t < self.x_t
        self.x_t = t
        if full:
            d = B_ALL
        elif d == 0:
            self.n_new = 0
            return 0
        self.dirty = 0
        good = self.good                # (usable: good, which implies a sample, and not stale)
        vt = self.vt
        val = self.val
        stale = self.stale
        n = 0
        g = 0
        shaft = OMEGA_S1
        if d & (B_LOCK | B_RATIO):
            # the steady gear: gear actual = target, steady for lock_settle, its input shaft usable; 0: none
            # (the clutch-lock and gear-ratio checks do not apply)
            if (good[GEAR_ACTUAL] and t - vt[GEAR_ACTUAL] <= stale
                    and good[GEAR_TARGET] and t - vt[GEAR_TARGET] <= stale):
                # (plain Python: int() truncates as the C cast; Cython's shadow cast() costs ~4 % of a replay)
                g = cython.cast(cython.int, val[GEAR_ACTUAL]) if cython.compiled else int(val[GEAR_ACTUAL])
                if g != val[GEAR_TARGET] or g < 1 or g > self.n_gears or t - self.gear_t < self.lock_settle:
                    g = 0
                else:
                    shaft = OMEGA_S1 if g % 2 == 1 else OMEGA_S2
                    if not (good[shaft] and t - vt[shaft] <= stale):
                        g = 0
            if d & B_LOCK:              # clutch lock: turbine and the gear's shaft together
                r = -1
                if g != 0 and not (self.lock_tol <= 0.0 or not (good[OMEGA_T] and t - vt[OMEGA_T] <= stale)
                                   or val[shaft] < self.lock_min_speed):
                    r = 1 if fabs(val[OMEGA_T] - val[shaft]) <= self.lock_tol else 0
                if (self.x_state[X_LOCK] >> (r + 1)) & 1:      # (a result that changes its state)
                    n = self._verdict(X_LOCK, r, t, n, OMEGA_T, shaft, -1)
        if d & (B_RATIO | B_WHEELS):
            u_out = good[OMEGA_OUT] and t - vt[OMEGA_OUT] <= stale
            if d & B_RATIO:             # gear ratio: the gear's shaft at i_n * omega_out
                r = -1
                if g != 0 and not (self.ratio_tol <= 0.0 or not u_out or val[OMEGA_OUT] < self.ratio_min_speed):
                    expect = self.ratios[g] * val[OMEGA_OUT]
                    r = 1 if fabs(val[shaft] - expect) <= self.ratio_tol * expect else 0
                if (self.x_state[X_RATIO] >> (r + 1)) & 1:
                    n = self._verdict(X_RATIO, r, t, n, shaft, OMEGA_OUT, GEAR_ACTUAL)
            if d & B_WHEELS:            # wheels: omega_out * r_w / i_f against the driven wheels' mean
                a = self.wheel_a
                b = self.wheel_b
                r = -1
                if not (self.wheel_tol <= 0.0 or not (u_out and good[a] and t - vt[a] <= stale
                                                      and good[b] and t - vt[b] <= stale)):
                    v_out = fabs(val[OMEGA_OUT]) * self.r_w / self.i_f
                    v_w = 0.5 * (val[a] + val[b])
                    top = v_out if v_out > v_w else v_w
                    if not (top < self.wheel_min_speed):
                        r = 1 if fabs(v_out - v_w) <= self.wheel_tol * top else 0
                if (self.x_state[X_WHEELS] >> (r + 1)) & 1:
                    n = self._verdict(X_WHEELS, r, t, n, OMEGA_OUT, a, b)
        if full:
            self._set_due(t)
        self.n_new = n
        return n

    def _verdict(self, c: int, r: int, t: float, n: int, a: int, b: int, m3: int) -> int:
        """Apply result `r` of check `c` at `t` (one that changes its state: X_QUIET ...); `a`, `b`, `m3`
        (-1: none): the measurements a failure marks. Returns `n` plus the measurements that turned inconsistent now (newly[n:])."""
        st = self.x_state[c]
        if r < 0:                       # does not apply now: the debounce restarts, the verdict stays
            if st == X_FAILING:
                self.x_state[c] = X_QUIET
            return n
        if r == 1:
            if st == X_FLAGGED:
                for j in range(self.x_n_inv[c]):
                    self.incons[self.x_inv[3 * c + j]] -= 1
            self.x_state[c] = X_QUIET
            return n
        if st == X_FLAGGED:
            return n
        # the measurements a failure marks (kept while it is flagged; read only once it is)
        self.x_inv[3 * c] = a
        self.x_inv[3 * c + 1] = b
        self.x_n_inv[c] = 2
        if m3 >= 0:
            self.x_inv[3 * c + 2] = m3
            self.x_n_inv[c] = 3
        if st == X_QUIET:
            self.x_state[c] = X_FAILING
            self.x_fail_t[c] = t
            self._due_by(t + self.debounce)         # (its debounce ends then)
        if t - self.x_fail_t[c] >= self.debounce:
            self.x_state[c] = X_FLAGGED
            self.x_counts[c] += 1
            self.kind_total[P_INCONSISTENT] += 1
            self.n_events += 1
            names = []
            for j in range(self.x_n_inv[c]):
                m = self.x_inv[3 * c + j]
                self.incons[m] += 1
                names.append(MEASUREMENT_NAMES[m])
                if self.incons[m] == 1:
                    self.newly[n] = m
                    n += 1
            self.last_text = f"{CROSS_NAMES[c]} inconsistent ({', '.join(names)})"
        return n

    def _due_by(self, x: float) -> None:
        """Time alone may change a verdict at `x`: `x_due` no later than it (less DUE_MARGIN)."""
        if x - DUE_MARGIN < self.x_due:
            self.x_due = x - DUE_MARGIN

    def _set_due(self, t: float) -> None:
        """`x_due` after evaluating every check at `t`: the earliest instant (less DUE_MARGIN) at which time
        alone can change a verdict — a usable input of a check going stale, the gear becoming steady, a
        failing check's debounce ending (inf: none)."""
        due = INF
        stale = self.stale
        for i in range(N_MEAS):
            if self.dep[i] != 0 and self.good[i] and t - self.vt[i] <= stale:
                if self.vt[i] + stale - DUE_MARGIN < due:
                    due = self.vt[i] + stale - DUE_MARGIN
        if t - self.gear_t < self.lock_settle and self.gear_t + self.lock_settle - DUE_MARGIN < due:
            due = self.gear_t + self.lock_settle - DUE_MARGIN
        for c in range(N_CROSS):
            if self.x_state[c] == X_FAILING and self.x_fail_t[c] + self.debounce - DUE_MARGIN < due:
                due = self.x_fail_t[c] + self.debounce - DUE_MARGIN
        self.x_due = due

    def _count(self, i: int, kind: int) -> None:
        self.counts[i * N_PLAUS + kind] += 1
        self.kind_total[kind] += 1
        self.n_events += 1
        self.last_text = f"{MEASUREMENT_NAMES[i]}: {PLAUS_NAMES[kind]}"

    # ------------------------------------------------------------------------------------ counts
    def total(self, kind: int) -> int:
        """Onsets of `kind` over every measurement (inconsistent: onsets of a failed cross check)."""
        return self.kind_total[kind]

    def totals(self) -> dict[str, int]:
        return {name: self.total(k) for k, name in enumerate(PLAUS_NAMES)}

    def by_measurement(self) -> dict[str, dict[str, int]]:
        """Onsets per measurement and kind (inconsistent: per measurement of a failed check)."""
        out: dict[str, dict[str, int]] = {}
        for i in range(N_MEAS):
            for k in range(N_PLAUS):
                if k != P_INCONSISTENT and self.counts[i * N_PLAUS + k]:
                    out.setdefault(MEASUREMENT_NAMES[i], {})[PLAUS_NAMES[k]] = self.counts[i * N_PLAUS + k]
        return out

    def by_check(self) -> dict[str, int]:
        return {CROSS_NAMES[c]: self.x_counts[c] for c in range(N_CROSS) if self.x_counts[c]}
