"""Sliding-mode observer for the output-shaft torque T_o, eqs. (21)-(25).

Reduced model, eqs. (21)-(24) (wheel side; omega_o is AFTER the final drive, omega_o = omega_out/i_f):

    J_o domega_o = T_in - T_o,    T_in = i_f (i_t1 T_c1 + i_t2 T_c2)          (21)
    J_v domega_w = T_o - T_L                                                   (22)
    dT_o = k_o (omega_o - omega_w) + b_o (domega_o - domega_w)                 (23)

Observer (eq. 25 as implemented), e_o = omega_o - omega_o_hat, e_w = omega_w - omega_w_hat:

    domega_o_hat = l1 e_o                                        [paper: T_in unknown]
                 = (T_in - T_o_hat)/J_o + l1 e_o                 [eq. 21 in full, when T_in is given]
    domega_w_hat = (T_o_hat - T_L_hat)/J_v + l2 e_w + lam |e_w|^(1/2) sgn(e_w)
    dT_o_hat     = k_o (omega_o_hat - omega_w_hat) - (b_o/J_v)(T_o_hat - T_L_hat)
                   + l3 e_o + l4 e_w + J_v alpha sgn(e_w)

Deviations from the printed eq. (25), and why:

* Line 1: substituting eqs. (16)-(17) (which are built from T_o_hat itself) makes the bracket vanish, so
  the printed omega_o_hat line collapses to l1 (omega_o - omega_o_hat): a first-order filter of the
  measurement. The paper variant keeps exactly that.
* Line 3 prints l3 (omega_w - omega_w_hat) + l4 (omega_w - omega_w_hat): one of them must be the omega_o
  channel; we read l3 (omega_o - omega_o_hat). With l3 = b_o l1 this term restores b_o domega_o of
  eq. (23) (domega_o_hat = l1 e_o), which the collapse of line 1 removed from the b_o/J_o bracket of
  eq. (24).
* Switching terms. Section 4.2's Lyapunov argument (|Df| < k for V = S^2/2, S = x - x_hat) is a
  first-order argument; it does not cover k2 sgn(omega_w - omega_w_hat) acting on T_o_hat, two
  integrations away from the measured omega_w (relative degree 2). We keep that term and add the one the
  paper lacks, lam |e_w|^(1/2) sgn(e_w) on the omega_w_hat line: the pair is then the super-twisting
  observer (Davila, Fridman & Levant 2005) with T_o_hat/J_v as its second state. Its error
  (e1 = e_w, e2 = (T_o - T_o_hat - (T_L - T_L_hat))/J_v) obeys
      de1 = -lam |e1|^(1/2) sgn(e1) + e2 (+ linear terms),   de2 = -alpha sgn(e1) + rho(t)
  and converges in finite time if |rho| <= L, alpha > L and lam > sqrt(2/(alpha - L)) (alpha + L)
  (the p -> 0 limit of their condition); see :func:`sto_condition`. L = delta_T / J_v, where delta_T
  (N m/s, calibration [smo] delta_T) bounds the torque-rate error of the model line of dT_o_hat (the
  unmodelled b_o/k_o terms, speed-sensor scale error k_o beta omega_w, load change). We choose
  alpha = 2 L and lam = 1.2 x the bound. The paper's k1 sgn(omega_o - omega_o_hat) has no such
  argument and is left out (gain 0).
* Linear gains by pole placement on the (e_w, e_T) pair: with l2, l4 the error polynomial is
  s^2 + (l2 + b_o/J_v) s + (k_o + l4 + b_o l2)/J_v = s^2 + 2 zeta omega_n s + omega_n^2.

Discretisation: explicit Euler at the observer step (1 ms), as the paper's 1 ms observer.
"""
from __future__ import annotations

import math

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: libc's sqrt (smo.pxd), the same function
    from math import sqrt


class SMOGains:
    """l1..l4 linear gains, lam / alpha super-twisting gains, L the disturbance bound they were sized for."""

    def __init__(self, l1: float, l2: float, l3: float, l4: float, lam: float, alpha: float, L: float):
        self.l1, self.l2, self.l3, self.l4 = l1, l2, l3, l4
        self.lam = lam          # super-twisting gain on the omega_w_hat line (units of sqrt(L))
        self.alpha = alpha      # super-twisting gain (rad/s^2) ; J_v alpha is the T_o_hat slew from it
        self.L = L              # disturbance bound the gains were sized for (rad/s^3)


def sto_lambda_min(alpha: float, L: float) -> float:
    """Smallest lam of the super-twisting sufficient condition (p -> 0): sqrt(2/(alpha - L)) (alpha + L)."""
    if not alpha > L:
        return math.inf
    return math.sqrt(2.0 / (alpha - L)) * (alpha + L)


def sto_condition(lam: float, alpha: float, L: float) -> bool:
    """Davila-Fridman-Levant finite-time convergence condition for |rho| <= L."""
    return alpha > L and lam > sto_lambda_min(alpha, L)


def design(J_v: float, k_o: float, b_o: float, omega_n: float, zeta: float, delta_T: float,
           l1: float) -> SMOGains:
    """Gains from the linear spec (omega_n, zeta), the torque-rate uncertainty bound and l1."""
    l2 = 2.0 * zeta * omega_n - b_o / J_v
    l4 = J_v * omega_n * omega_n - k_o - b_o * l2
    L = max(delta_T / J_v, 1e-9)
    alpha = 2.0 * L
    lam = 1.2 * sto_lambda_min(alpha, L)
    return SMOGains(l1=l1, l2=l2, l3=b_o * l1, l4=l4, lam=lam, alpha=alpha, L=L)


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


class OutputShaftSMO:
    """Eq. (25) as above. ``step(omega_o, omega_w, T_L_hat, dt)`` (Euler)."""

    def __init__(self, gains: SMOGains, J_v: float, k_o: float, b_o: float):
        self.g, self.J_v, self.k_o, self.b_o = gains, J_v, k_o, b_o
        self.reset()

    def reset(self) -> None:
        self.omega_o_hat = self.omega_w_hat = self.T_o_hat = 0.0
        self.initialised = False

    def init(self, omega_o: float, omega_w: float, T_o: float) -> None:
        self.omega_o_hat, self.omega_w_hat, self.T_o_hat = omega_o, omega_w, T_o
        self.initialised = True

    def step(self, omega_o: float, omega_w: float, T_L_hat: float, dt: float) -> None:
        """Eq. (25) as implemented in the paper variant (T_in unknown: line 1 is the l1 filter)."""
        g = self.g
        e_o = omega_o - self.omega_o_hat
        e_w = omega_w - self.omega_w_hat
        To = self.T_o_hat
        d_o = g.l1 * e_o
        s = _sgn(e_w)
        d_w = (To - T_L_hat) / self.J_v + g.l2 * e_w + g.lam * sqrt(abs(e_w)) * s
        d_T = (self.k_o * (self.omega_o_hat - self.omega_w_hat) - self.b_o / self.J_v * (To - T_L_hat)
               + g.l3 * e_o + g.l4 * e_w + self.J_v * g.alpha * s)
        self.omega_o_hat += dt * d_o
        self.omega_w_hat += dt * d_w
        self.T_o_hat = To + dt * d_T
