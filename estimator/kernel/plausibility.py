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
"""
from __future__ import annotations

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
CROSS_NAMES = ("clutch lock: turbine vs input shaft", "gear vs speed ratio", "output shaft vs wheel speeds")
POWERTRAIN = (0, 1, 2, 3, 4)            # OMEGA_E .. OMEGA_OUT
WHEELS = (5, 6, 7, 8)                   # V_W_FL .. V_W_RR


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
            self.newly = [0] * (3 * N_CROSS)
            self.x_fail_t = [0.0] * N_CROSS
            self.x_failing = [False] * N_CROSS
            self.x_flag = [False] * N_CROSS
            self.x_inv = [0] * (3 * N_CROSS)
            self.x_n_inv = [0] * N_CROSS
            self.x_counts = [0] * N_CROSS
            self.ratios = [0.0] * 17
        for i in range(N_MEAS * N_PLAUS):
            self.counts[i] = 0
        for c in range(N_CROSS):
            self.x_counts[c] = 0
        for i in range(N_MEAS):
            self.rate_max[i] = 0.0
            self.move[i] = 0.0
            self.still[i] = 0.0
            self.partner[i] = -1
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
        for i in WHEELS:
            self.rate_max[i] = pc.max_rate_wheels
            self.still[i] = pc.still_wheels
        pairs = ((OMEGA_E, OMEGA_T), (OMEGA_T, OMEGA_E), (OMEGA_S1, OMEGA_OUT), (OMEGA_S2, OMEGA_OUT),
                 (OMEGA_OUT, self.wheel_a), (V_W_FL, V_W_FR), (V_W_FR, V_W_FL), (V_W_RL, V_W_RR),
                 (V_W_RR, V_W_RL))
        for i, p in pairs:
            if (self.mapped_mask >> p) & 1:
                self.partner[i] = p
                self.move[i] = pc.frozen_move_wheels if p >= V_W_FL else pc.frozen_move_powertrain

    def restart(self) -> None:
        """Forget the history (a new time base); the counts stay."""
        for i in range(N_MEAS):
            self.has[i] = False
            self.has_ref0[i] = False
            self.frozen[i] = False
            self.good[i] = False
            self.na[i] = False
            self.incons[i] = 0
        for c in range(N_CROSS):
            self.x_failing[c] = False
            self.x_flag[c] = False
            self.x_n_inv[c] = 0
        self.gear_t = 0.0
        self.n_new = 0

    # ------------------------------------------------------------------------------------ samples
    def not_available(self, i: int, t: float) -> None:
        """Measurement `i` arrived with a not-available / error pattern at `t`."""
        self.good[i] = False
        if not self.na[i]:
            self.na[i] = True
            self._count(i, P_NOT_AVAILABLE)

    def sample(self, i: int, t: float, v: float) -> int:
        """A sample of measurement `i` (SI). Returns -1 (plausible) or the kind that makes it implausible
        (P_RATE, P_FROZEN, P_INCONSISTENT); the caller hands an implausible one to the core as invalid."""
        self.na[i] = False
        if not self.on:
            return -1
        last, t_last = self.val[i], self.vt[i]      # the last plausible sample
        fresh = self.has[i] and t - t_last <= self.stale
        rate = self.rate_max[i]
        if fresh and rate > 0.0 and fabs(v - last) > rate * (t - t_last + RATE_SLACK):
            self.good[i] = False
            self._count(i, P_RATE)
            return P_RATE
        if (i == GEAR_ACTUAL or i == GEAR_TARGET) and (not fresh or v != last):
            self.gear_t = t
        p = self.partner[i]
        if fresh and v == last:
            frozen = self.frozen[i]
            if not frozen and p >= 0 and fabs(v) > self.still[i] and self.frozen_time > 0.0:
                if not self.has_ref0[i]:
                    if self.has[p]:
                        self.ref0[i] = self.val[p]
                        self.has_ref0[i] = True
                elif (t - self.same_t[i] >= self.frozen_time and self._usable(p, t)
                      and fabs(self.val[p] - self.ref0[i]) > self.move[i]):
                    frozen = True
                    self.frozen[i] = True
                    self._count(i, P_FROZEN)
        else:                           # a new value: not frozen, the partner's value is the reference
            self.same_t[i] = t
            frozen = False
            self.frozen[i] = False
            ref = p >= 0 and self.has[p]
            if ref:
                self.ref0[i] = self.val[p]
            self.has_ref0[i] = ref
        self.val[i] = v
        self.vt[i] = t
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
        measurements turned inconsistent now, listed in newly[0:n]."""
        n = 0
        if not self.on:
            return 0
        g = self._steady_gear(t)        # (once for the clutch-lock and the gear-ratio check)
        u_out = self._usable(OMEGA_OUT, t)      # (once for the gear-ratio and the wheel check)
        for c in range(N_CROSS):
            r = self._check(c, t, g, u_out)
            if r < 0:                   # does not apply now: the debounce restarts, the verdict stays
                self.x_failing[c] = False
            elif r == 1:
                self.x_failing[c] = False
                if self.x_flag[c]:
                    self.x_flag[c] = False
                    for j in range(self.x_n_inv[c]):
                        self.incons[self.x_inv[3 * c + j]] -= 1
            else:
                if not self.x_failing[c]:
                    self.x_failing[c] = True
                    self.x_fail_t[c] = t
                if not self.x_flag[c] and t - self.x_fail_t[c] >= self.debounce:
                    self.x_flag[c] = True
                    self.x_counts[c] += 1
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
        self.n_new = n
        return n

    def _usable(self, i: int, t: float) -> bool:
        return self.has[i] and self.good[i] and t - self.vt[i] <= self.stale

    def _steady_gear(self, t: float) -> int:
        """The forward gear the clutch-lock and gear-ratio checks apply to at `t`: gear actual = target,
        steady for lock_settle, its input shaft usable; 0 if none (they do not apply)."""
        if not (self._usable(GEAR_ACTUAL, t) and self._usable(GEAR_TARGET, t)):
            return 0
        # (plain Python: int() truncates as the C cast; Cython's shadow cast() costs ~4 % of a replay)
        g = cython.cast(cython.int, self.val[GEAR_ACTUAL]) if cython.compiled else int(self.val[GEAR_ACTUAL])
        if g != self.val[GEAR_TARGET] or g < 1 or g > self.n_gears or t - self.gear_t < self.lock_settle:
            return 0
        if not self._usable(OMEGA_S1 if g % 2 == 1 else OMEGA_S2, t):
            return 0
        return g

    def _check(self, c: int, t: float, g: int, u_out: bool) -> int:
        """1 passes, 0 fails, -1 does not apply (inputs missing, stale, implausible, or off); `g`: the
        steady gear (_steady_gear), 0 if none; `u_out`: the output-shaft speed usable (_usable)."""
        if c == X_WHEELS:
            a, b = self.wheel_a, self.wheel_b
            if self.wheel_tol <= 0.0 or not (u_out and self._usable(a, t) and self._usable(b, t)):
                return -1
            v_out = fabs(self.val[OMEGA_OUT]) * self.r_w / self.i_f
            v_w = 0.5 * (self.val[a] + self.val[b])
            top = v_out if v_out > v_w else v_w
            if top < self.wheel_min_speed:
                return -1
            if fabs(v_out - v_w) <= self.wheel_tol * top:
                return 1
            self._involve(c, OMEGA_OUT, a, b)
            return 0
        # clutch lock and gear ratio: a forward gear, steady for lock_settle
        if g == 0:
            return -1
        shaft = OMEGA_S1 if g % 2 == 1 else OMEGA_S2
        if c == X_LOCK:
            if self.lock_tol <= 0.0 or not self._usable(OMEGA_T, t) or self.val[shaft] < self.lock_min_speed:
                return -1
            if fabs(self.val[OMEGA_T] - self.val[shaft]) <= self.lock_tol:
                return 1
            self._involve(c, OMEGA_T, shaft, -1)
            return 0
        if self.ratio_tol <= 0.0 or not u_out or self.val[OMEGA_OUT] < self.ratio_min_speed:
            return -1
        expect = self.ratios[g] * self.val[OMEGA_OUT]
        if fabs(self.val[shaft] - expect) <= self.ratio_tol * expect:
            return 1
        self._involve(c, shaft, OMEGA_OUT, GEAR_ACTUAL)
        return 0

    def _involve(self, c: int, a: int, b: int, d: int) -> None:
        """The measurements check `c` marks when it fails (kept while it is flagged; read only once it is)."""
        if self.x_flag[c]:
            return
        self.x_inv[3 * c] = a
        self.x_inv[3 * c + 1] = b
        self.x_n_inv[c] = 2
        if d >= 0:
            self.x_inv[3 * c + 2] = d
            self.x_n_inv[c] = 3

    def _count(self, i: int, kind: int) -> None:
        self.counts[i * N_PLAUS + kind] += 1
        self.n_events += 1
        self.last_text = f"{MEASUREMENT_NAMES[i]}: {PLAUS_NAMES[kind]}"

    # ------------------------------------------------------------------------------------ counts
    def total(self, kind: int) -> int:
        """Onsets of `kind` over every measurement (inconsistent: onsets of a failed cross check)."""
        n = 0
        if kind == P_INCONSISTENT:
            for c in range(N_CROSS):
                n += self.x_counts[c]
            return n
        for i in range(N_MEAS):
            n += self.counts[i * N_PLAUS + kind]
        return n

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
