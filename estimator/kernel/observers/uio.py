"""Unknown-input observer for the lumped clutch torque T_c = T_c1 + T_c2 on turbine speed, eq. (14).

Model, eq. (2) with T_c slowly varying (eq. 14's assumption dT_c/dt ~ 0):

    J_t d(omega_t)/dt = T_t - T_c,        d(T_c)/dt = 0

Observer, eq. (14):

    d(omega_t_hat)/dt = (T_t - T_c_hat)/J_t + L1 (omega_t - omega_t_hat)
    d(T_c_hat)/dt     = -L2 (omega_t - omega_t_hat)

Error dynamics (x~ = x_hat - x), eq. (20): [[-L1, -1/J_t], [L2, 0]], characteristic polynomial
s^2 + L1 s + L2/J_t. The paper prints "(S + L1)S + L2/S = S^2 + L2 S + L2/S" after eq. (20), which is
garbled (wrong power of S, L2 in place of L1, the 1/J_t lost); the consistent form from the matrix of
eq. (20) is s^2 + L1 s + L2/J_t, so L1 = 2 zeta omega_n, L2 = J_t omega_n^2 place both poles at
-zeta omega_n +- j omega_n sqrt(1 - zeta^2).

Discretisation (what runs): one correction per sample, filter form. With h the time from this correction
to the next, the error over one cycle is  e+ = Phi(h) (I - K C) e  with Phi(h) = [[1, -h/J_t], [0, 1]]
(exact: the model is a double integrator with constant input), C = [1, 0], K = [k1, -k2]. Its
characteristic polynomial z^2 - (2 - k1 - h k2/J_t) z + (1 - k1) is placed at (z - z1)(z - z2) with
z_i = exp(s_i h) (the continuous poles mapped exactly): k1 = 1 - z1 z2, k2 = (1 - (z1 + z2) + z1 z2) J_t/h.
For small h, k1 -> L1 h and k2 -> L2 h (eq. 14's gains).
"""
from __future__ import annotations

import cmath
import math

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: cimported C functions (uio.pxd)
    round_half_even = round            # the builtin round() of a float is dbc.layout.round_half_even, in C


def continuous_gains(J_t: float, omega_n: float, zeta: float) -> tuple[float, float]:
    """(L1, L2) of eq. (14) for the error polynomial s^2 + L1 s + L2/J_t = s^2 + 2 zeta w s + w^2."""
    return 2.0 * zeta * omega_n, J_t * omega_n * omega_n


def continuous_poles(omega_n: float, zeta: float) -> tuple[complex, complex]:
    r = cmath.sqrt(zeta * zeta - 1.0)
    return (-zeta + r) * omega_n, (-zeta - r) * omega_n


def discrete_gains(J_t: float, omega_n: float, zeta: float, h: float) -> tuple[float, float]:
    """(k1, k2) placing the error poles of one correct-then-predict cycle of length h at exp(s_i h)."""
    if zeta < 1.0:
        wd = omega_n * math.sqrt(1.0 - zeta * zeta)
        s = math.exp(-zeta * omega_n * h) * 2.0 * math.cos(wd * h)          # z1 + z2
    else:
        r = omega_n * math.sqrt(zeta * zeta - 1.0)
        s = math.exp((-zeta * omega_n + r) * h) + math.exp((-zeta * omega_n - r) * h)
    p = math.exp(-2.0 * zeta * omega_n * h)                                  # z1 z2
    return 1.0 - p, (1.0 - s + p) * J_t / h


def error_matrix(J_t: float, k1: float, k2: float, h: float) -> list[list[float]]:
    """Phi(h) (I - K C): the discrete error transition of one cycle (for tests / analysis)."""
    a = 1.0 - k1 - h * k2 / J_t
    return [[a, -h / J_t], [k2, 1.0]]


class LumpedClutchUIO:
    """Eq. (14) discretised as above. State: ``omega_t_hat``, ``T_c_hat``.

    ``correct(y, h)`` applies the innovation of a turbine-speed sample (taken at the current internal
    time) with the gains for a cycle of length ``h``; ``predict(tau, T_t)`` integrates the model exactly
    over ``tau`` with T_t held. Gains for the nominal cycle are cached; other h are computed on demand.
    """

    def __init__(self, J_t: float, omega_n: float, zeta: float):
        self.J_t, self.omega_n, self.zeta = J_t, omega_n, zeta
        self._cache: dict[int, tuple[float, float]] = {}
        self.k1 = self.k2 = 0.0
        self.reset()

    def reset(self) -> None:
        self.omega_t_hat = 0.0
        self.T_c_hat = 0.0
        self.initialised = False

    def init(self, omega_t: float, T_c: float) -> None:
        self.omega_t_hat = omega_t
        self.T_c_hat = T_c
        self.initialised = True

    def gains(self, h: float) -> None:
        """self.k1, self.k2 for a cycle of length h, placed for h rounded to 10 us (cached: bus jitter makes
        every interval different; the pole error of the rounding is < 0.2 % at 300 rad/s)."""
        key = round_half_even(h * 1e5)
        g = self._cache.get(key)
        if g is None:
            g = discrete_gains(self.J_t, self.omega_n, self.zeta, max(key, 1) * 1e-5)
            if len(self._cache) < 8192:
                self._cache[key] = g
        self.k1, self.k2 = g

    def correct(self, y: float, h: float) -> float:
        """Innovation update with turbine-speed sample ``y``; returns the innovation."""
        self.gains(h)
        k1, k2 = self.k1, self.k2
        e = y - self.omega_t_hat
        self.omega_t_hat += k1 * e
        self.T_c_hat -= k2 * e      # eq. (14): dT_c_hat/dt = -L2 (omega_t - omega_t_hat)
        return e

    def predict(self, tau: float, T_t: float) -> None:
        self.omega_t_hat += tau * (T_t - self.T_c_hat) / self.J_t   # eq. (2), exact for held T_t
