"""Clutch diagnostics (issue 13 item 4): slip energy per clutch per shift and a thermal load index.

Pure, deterministic, fed by the pipeline after every advance of the core with the estimate of the last
step (T_c1, T_c2), the latest measured speeds (slip_k = omega_t - omega_sk, docs/conventions.md) and
gears, and whether that estimate is valid. docs/observers.md "Clutch diagnostics" has the equations.

* Slip power of clutch k: P_k = max(0, T_ck * slip_k) where |slip_k| >= slip_min (a locked clutch's
  measured slip is sensor noise), else 0. A slipping clutch's torque has the sign of its slip, so the
  product is the power it dissipates; a negative product is estimation error and counts as 0.
* Between two updates (at t_a, t_b) P_k is integrated by the trapezoid rule when both ends are valid and
  t_b - t_a <= max_gap; otherwise the interval counts as "not observed" (P = 0: the clutch only cools,
  and the open shift event and the thermal index lose their validity).
* Shift event: opens when GearTarget != GearActual (both 1..N), closes when they agree again and the
  slip power of the clutch of the engaged gear has stayed below p_end for end_hold (the on-coming clutch
  may still slip after the TCU reports the new gear; the released one's drag goes on), or max_event
  after opening. Its energies E_1, E_2 (J) are latched as "the last
  shift", with the shift count (mod 256) and whether every interval of it was observed.
* Thermal model of each clutch pack, first order (heat capacity C_th, time constant tau_th towards the
  oil): C dtheta/dt = P - C theta / tau, exact for a constant power over an interval:
  theta <- theta e^(-h/tau) + P_mean (tau / C) (1 - e^(-h/tau)). Index = 100 % theta / theta_ref. It is
  valid after thermal_settle seconds of observed intervals without a gap (the state before is unknown).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / libc (_contract.pxd, diagnostics.pxd)
    from math import exp

    from estimator.kernel.contract import GEAR_ACTUAL, GEAR_TARGET, OMEGA_S1, OMEGA_S2, OMEGA_T


class ClutchDiagnostics:
    """See module docstring. ``from_calibration(cal)`` reads ``[diagnostics]``."""

    def __init__(self, n_gears: int, slip_min: float, max_gap: float, p_end: float, end_hold: float,
                 max_event: float, C_th: float, tau_th: float, theta_ref: float, thermal_settle: float):
        self.n_gears = n_gears
        self.slip_min, self.max_gap = slip_min, max_gap
        self.p_end, self.end_hold, self.max_event = p_end, end_hold, max_event
        self.C_th, self.tau_th, self.theta_ref = C_th, tau_th, theta_ref
        self.thermal_settle = thermal_settle
        self.reset()

    @classmethod
    def from_calibration(cls, cal) -> "ClutchDiagnostics":
        d = cal.diagnostics
        return cls(len(cal.driveline.gear_ratios), d.slip_min, d.max_gap, d.shift_end_power, d.shift_end_hold,
                   d.shift_max_duration, d.heat_capacity, d.thermal_time_constant, d.thermal_reference,
                   d.thermal_settle)

    def reset(self) -> None:
        self.has_last = False
        self.t_last = 0.0
        self.P1 = self.P2 = 0.0         # slip power at the last update (W), 0 where not valid
        self.last_ok = False            # the last update was valid
        self.E1_total = self.E2_total = 0.0    # J, every observed interval since start
        self.theta1 = self.theta2 = 0.0        # K above the oil
        self.t_observed = 0.0           # observed time since the last gap (s)
        self.in_shift = False
        self.t_open = self.t_quiet = 0.0
        self.E1 = self.E2 = 0.0         # the open event's energies (J)
        self.ev_ok = False
        self.shift_count = 0            # closed events since start
        self.last_E1 = self.last_E2 = 0.0
        self.last_dur = 0.0
        self.last_shift_ok = False
        self.has_shift = False
        self.gaps = 0                   # intervals not observed (counted)

    # ------------------------------------------------------------------------------------ inputs
    def update_from(self, core, valid: bool) -> None:
        """The pipeline's hook: the core's last step estimate + its measurements."""
        v = core.meas.value
        self.update(core.last_t, valid, core.T_c1, core.T_c2, v[OMEGA_T] - v[OMEGA_S1], v[OMEGA_T] - v[OMEGA_S2],
                    v[GEAR_ACTUAL], v[GEAR_TARGET])

    def power(self, T: float, slip: float) -> float:
        if slip < self.slip_min and slip > -self.slip_min:
            return 0.0
        p = T * slip
        return p if p > 0.0 else 0.0

    def update(self, t: float, valid: bool, T_c1: float, T_c2: float, slip1: float, slip2: float,
               g_a: float, g_t: float) -> None:
        """State at time t (s): clutch torques (N m), slips (rad/s), measured gears (nan if unknown)."""
        ok = valid and T_c1 == T_c1 and T_c2 == T_c2 and slip1 == slip1 and slip2 == slip2
        P1 = self.power(T_c1, slip1) if ok else 0.0
        P2 = self.power(T_c2, slip2) if ok else 0.0
        if not self.has_last or t < self.t_last:        # first update, or a new time base
            self.has_last = True
            self.t_last, self.P1, self.P2, self.last_ok = t, P1, P2, ok
            self.t_observed = 0.0
            return
        h = t - self.t_last
        if h <= 0.0:
            self.P1, self.P2, self.last_ok = P1, P2, ok and self.last_ok
            return
        observed = ok and self.last_ok and h <= self.max_gap
        if observed:
            m1, m2 = 0.5 * (P1 + self.P1), 0.5 * (P2 + self.P2)
            self.t_observed += h
        else:
            m1 = m2 = 0.0
            self.t_observed = 0.0
            self.gaps += 1
        e1, e2 = m1 * h, m2 * h
        self.E1_total += e1
        self.E2_total += e2
        # ---- thermal model, exact for the interval's mean power
        a = exp(-h / self.tau_th)
        r = self.tau_th / self.C_th * (1.0 - a)
        self.theta1 = self.theta1 * a + m1 * r
        self.theta2 = self.theta2 * a + m2 * r
        # ---- shift events
        n = self.n_gears
        shifting = 1.0 <= g_a <= n and 1.0 <= g_t <= n and g_a != g_t
        if shifting and not self.in_shift:      # the interval that ends with the first shifting update counts
            self.in_shift = True
            self.t_open = self.t_last
            self.E1 = self.E2 = 0.0
            self.ev_ok = True
        if self.in_shift:
            self.E1 += e1
            self.E2 += e2
            if not observed:
                self.ev_ok = False
            # the carrying clutch (of the gear now engaged: odd gears on clutch 1) must have stopped slipping;
            # the released one's drag (a few N m at hundreds of rad/s, ~1 kW) keeps going and is no shift
            engaged = 1.0 <= g_a <= n
            P_on = 0.0
            if engaged:
                P_on = P1 if (cython.cast(cython.longlong, g_a) if cython.compiled else int(g_a)) % 2 == 1 else P2
            if shifting or not engaged or P_on >= self.p_end:
                self.t_quiet = t
            if t - self.t_quiet >= self.end_hold or t - self.t_open >= self.max_event:
                self._close(t)
        self.t_last, self.P1, self.P2, self.last_ok = t, P1, P2, ok

    def _close(self, t: float) -> None:
        self.in_shift = False
        self.last_E1, self.last_E2 = self.E1, self.E2
        self.last_dur = t - self.t_open
        self.last_shift_ok = self.ev_ok
        self.shift_count += 1
        self.has_shift = True

    # ------------------------------------------------------------------------------------ outputs
    def thermal_valid(self) -> bool:
        return self.has_last and self.t_observed >= self.thermal_settle

    def load1(self) -> float:
        """Thermal load index of clutch 1 (% of theta_ref)."""
        return 100.0 * self.theta1 / self.theta_ref

    def load2(self) -> float:
        return 100.0 * self.theta2 / self.theta_ref

    def summary(self) -> dict:
        """Python-side view (tests, tools)."""
        return {"shift_count": self.shift_count, "last_E1": self.last_E1, "last_E2": self.last_E2,
                "last_duration": self.last_dur, "last_shift_ok": self.last_shift_ok, "E1_total": self.E1_total,
                "E2_total": self.E2_total, "theta1": self.theta1, "theta2": self.theta2,
                "thermal_valid": self.thermal_valid(), "gaps": self.gaps}
