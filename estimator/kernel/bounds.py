"""Confidence bounds of the torque estimates (issue 13 item 2): one 1-sigma bound per estimate.

Pure, deterministic; the pipeline calls ``update`` once per estimate frame (tx.period) with that
estimate, the measured gears and the observer, and sends the bounds in ``TorqueEstBounds`` with the
estimate's step counter. docs/observers.md "Confidence bounds" has the derivation; in short, the error
of each estimate x (T_c, T_c1, T_c2, T_o, T_L) is modelled as the sum of three independent parts:

    sigma_x^2 = s0_x^2 + (rel_x * x)^2 + (lag_x * R_x)^2   [+ (rel_split * T_c)^2 for T_c1, T_c2 in a shift]

(T_c1 and T_c2 share rel_x, lag_x of their own: ``rel_clutches``, ``lag_clutches``; T_c ``rel_clutch``, ...)

* ``s0_x`` — floor: sensor resolution/noise through the observer and the bus resolution (N m);
* ``rel_x * x`` — parameter tolerance: an error of the model's gain (converter capacity fused with the
  ECU torque for T_c; shaft stiffness for T_o; road-load model for T_L) scales with the torque;
* ``lag_x * R_x`` — dynamics: an observer of bandwidth w tracks a ramp of rate dx/dt with an error
  ~ (2 zeta / w) dx/dt, plus the uncompensated sensor delay. ``R_x`` is an envelope of |dx/dt|
  (rate between estimate frames; it decays with time constant ``rate_decay``), so the bound widens in
  and just after transients;
* in a shift (GearTarget != GearActual) the split of eqs. (16)-(17) amplifies both input errors into
  each clutch (docs/observers.md "Clutch split": 2.4x for a 1-2 shift): ``rel_split * |T_c|``.

The ``kalman`` variant has its own covariance P: its 1-sigma of T_c1, T_c2, T_c = T_c1 + T_c2,
T_o = k_o theta + b_o (omega_o - omega_w) and T_L (d_L) from P, combined with the same floor ``s0_x``
(P describes the filter's model, not the bus resolution).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / libc (_contract.pxd, bounds.pxd)
    from math import exp, sqrt

    from estimator.kernel.contract import GEAR_ACTUAL, GEAR_TARGET

#: state indices of the kalman variant (estimator/kernel/observers/kalman.py): omega_o, omega_w, theta, T_c1,
#: T_c2, d_L
K_WO, K_WW, K_TH, K_TC1, K_TC2, K_DL = 2, 3, 4, 5, 6, 7


class EstimateBounds:
    """See module docstring. ``from_calibration(cal, variant)`` reads ``[bounds]``."""

    def __init__(self, cal, variant: str):
        b = cal.bounds
        self.s0_c, self.rel_c, self.lag_c = b.floor_clutch, b.rel_clutch, b.lag_clutch
        self.rel_k, self.lag_k, self.rel_split = b.rel_clutches, b.lag_clutches, b.rel_split
        self.s0_o, self.rel_o, self.lag_o = b.floor_output, b.rel_output, b.lag_output
        self.s0_L, self.rel_L, self.lag_L = b.floor_load, b.rel_load, b.lag_load
        self.rate_decay = b.rate_decay
        self.n_gears = len(cal.driveline.gear_ratios)
        self.kalman = variant == "kalman"
        self.k_o, self.b_o = cal.driveline.k_o, cal.driveline.b_o
        self.reset()

    @classmethod
    def from_calibration(cls, cal, variant: str) -> "EstimateBounds":
        return cls(cal, variant)

    def reset(self) -> None:
        self.has_last = False
        self.t_last = 0.0
        self.x_c = self.x_c1 = self.x_c2 = self.x_o = self.x_L = 0.0
        self.r_c = self.r_c1 = self.r_c2 = self.r_o = self.r_L = 0.0
        self.sigma_c = self.sigma_c1 = self.sigma_c2 = self.sigma_o = self.sigma_L = 0.0

    def update_from(self, core, valid: bool) -> None:
        """The pipeline's hook: the core's last step estimate, its measured gears and observer."""
        v = core.meas.value
        self.update(core.last_t, valid, core.T_c, core.T_c1, core.T_c2, core.T_o, core.T_L, v[GEAR_ACTUAL],
                    v[GEAR_TARGET], core.observer)

    def _env(self, r: float, x: float, x_last: float, h: float, a: float) -> float:
        """Decaying envelope of |dx/dt|."""
        d = (x - x_last) / h
        d = d if d >= 0.0 else -d
        r = r * a
        return d if d > r else r

    def update(self, t: float, valid: bool, T_c: float, T_c1: float, T_c2: float, T_o: float, T_L: float,
               g_a: float, g_t: float, observer) -> None:
        """The bounds of the estimate at time t (s); an invalid estimate restarts the rate envelopes."""
        if (T_c - T_c != 0.0 or T_c1 - T_c1 != 0.0 or T_c2 - T_c2 != 0.0 or T_o - T_o != 0.0
                or T_L - T_L != 0.0):      # nan/inf: sent as zeros marked invalid, so are the bounds
            self.reset()
            return
        if not valid:
            self.has_last = False
        h = t - self.t_last
        if self.has_last and h > 0.0:
            a = exp(-h / self.rate_decay)
            self.r_c = self._env(self.r_c, T_c, self.x_c, h, a)
            self.r_c1 = self._env(self.r_c1, T_c1, self.x_c1, h, a)
            self.r_c2 = self._env(self.r_c2, T_c2, self.x_c2, h, a)
            self.r_o = self._env(self.r_o, T_o, self.x_o, h, a)
            self.r_L = self._env(self.r_L, T_L, self.x_L, h, a)
        elif not self.has_last:
            self.r_c = self.r_c1 = self.r_c2 = self.r_o = self.r_L = 0.0
        self.has_last = valid
        self.t_last = t
        self.x_c, self.x_c1, self.x_c2, self.x_o, self.x_L = T_c, T_c1, T_c2, T_o, T_L
        n = self.n_gears
        shifting = 1.0 <= g_a <= n and 1.0 <= g_t <= n and g_a != g_t
        s0c2 = self.s0_c * self.s0_c
        split2 = (self.rel_split * T_c) ** 2 if shifting else 0.0
        if self.kalman and valid:
            self._kalman(observer, split2)
            return
        self.sigma_c = sqrt(s0c2 + (self.rel_c * T_c) ** 2 + (self.lag_c * self.r_c) ** 2)
        self.sigma_c1 = sqrt(s0c2 + (self.rel_k * T_c1) ** 2 + (self.lag_k * self.r_c1) ** 2 + split2)
        self.sigma_c2 = sqrt(s0c2 + (self.rel_k * T_c2) ** 2 + (self.lag_k * self.r_c2) ** 2 + split2)
        self.sigma_o = sqrt(self.s0_o * self.s0_o + (self.rel_o * T_o) ** 2 + (self.lag_o * self.r_o) ** 2)
        self.sigma_L = sqrt(self.s0_L * self.s0_L + (self.rel_L * T_L) ** 2 + (self.lag_L * self.r_L) ** 2)

    def _kalman(self, observer, split2: float) -> None:
        """1-sigma from the filter's covariance (+ the floors)."""
        P = observer.P
        p11, p22, p12 = float(P[K_TC1, K_TC1]), float(P[K_TC2, K_TC2]), float(P[K_TC1, K_TC2])
        s0c2 = self.s0_c * self.s0_c
        self.sigma_c = sqrt(s0c2 + max(0.0, p11 + p22 + 2.0 * p12))
        self.sigma_c1 = sqrt(s0c2 + max(0.0, p11))
        self.sigma_c2 = sqrt(s0c2 + max(0.0, p22))
        k, b = self.k_o, self.b_o
        # T_o = k theta + b (omega_o - omega_w): a' P a with a = (b, -b, k) on (omega_o, omega_w, theta)
        v = (k * k * float(P[K_TH, K_TH]) + b * b * (float(P[K_WO, K_WO]) + float(P[K_WW, K_WW])
                                                   - 2.0 * float(P[K_WO, K_WW]))
             + 2.0 * k * b * (float(P[K_TH, K_WO]) - float(P[K_TH, K_WW])))
        self.sigma_o = sqrt(self.s0_o * self.s0_o + max(0.0, v))
        self.sigma_L = sqrt(self.s0_L * self.s0_L + max(0.0, float(P[K_DL, K_DL])))
