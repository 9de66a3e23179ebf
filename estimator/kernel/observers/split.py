"""Split of the lumped clutch torque into the two clutches, eqs. (15)-(17), for an N-speed DCT.

Eq. (15):  (T_c1 i_t1 + T_c2 i_t2) i_f = T_o       together with   T_c1 + T_c2 = T_c   (eq. 14)

gives eqs. (16)-(17). The paper drops the output-side inertia; with J_o d(omega_o)/dt kept (eq. 5),
eq. (15) reads i_f (i_a T_ca + i_b T_cb) = T_o + J_o d(omega_o)/dt, and

    T_ca = ((T_o + J_o domega_o)/i_f - i_b T_c) / (i_a - i_b)          (eq. 16 with J_o)
    T_cb = ((T_o + J_o domega_o)/i_f - i_a T_c) / (i_b - i_a)          (eq. 17 with J_o)

For an N-speed DCT the active pair (a, b) is the current and the target gear (odd gears on clutch 1), the
paper's i_t1, i_t2 in its 2-speed case. Conditioning: an error dT_c reaches T_cb multiplied by
i_a/(i_a - i_b) (3.78/(3.78 - 2.18) = 2.36 for a 1-2 shift), an error dT_o/i_f by 1/(i_a - i_b).
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: libc (split.pxd)
    from math import sqrt


def split_pair(T_c: float, T_o: float, i_a: float, i_b: float, i_f: float,
               J_o: float = 0.0, domega_o: float = 0.0) -> tuple[float, float]:
    """(T_ca, T_cb) of eqs. (16)-(17) (with the J_o term when given). Requires i_a != i_b."""
    T_in = (T_o + J_o * domega_o) / i_f
    d = i_a - i_b
    return (T_in - i_b * T_c) / d, (i_a * T_c - T_in) / d


def condition(i_a: float, i_b: float) -> tuple[float, float]:
    """Amplification of (dT_c, dT_o/i_f) errors into T_cb: (i_a/|i_a - i_b|, 1/|i_a - i_b|)."""
    d = abs(i_a - i_b)
    return abs(i_a) / d, 1.0 / d


def split_sigma(i_a: float, i_b: float, e_c: float, e_u: float) -> float:
    """1-sigma of either clutch's torque from eqs. (16)-(17) when T_c is uncertain by e_c and u = (T_o + J_o
    domega_o)/i_f by e_u (independent, N m): T_ca moves by i_b/|i_a - i_b| per N m of T_c, T_cb by i_a/|i_a - i_b|,
    both by 1/|i_a - i_b| per N m of u (condition); the larger of the two clutches' factors is taken.
    0 for a pair without a split (i_a == i_b)."""
    d = i_a - i_b if i_a > i_b else i_b - i_a
    if d <= 0.0:
        return 0.0
    a = i_a if i_a >= 0.0 else -i_a
    b = i_b if i_b >= 0.0 else -i_b
    c_c = (a if a > b else b) / d
    x = c_c * e_c
    y = e_u / d
    return sqrt(x * x + y * y)


def output_torque(T_c1: float, T_c2: float, i_1: float, i_2: float, i_f: float,
                  J_o: float = 0.0, domega_o: float = 0.0) -> float:
    """Forward map of eq. (15) (with eq. 5's J_o term): T_o from the clutch torques (for tests/checks)."""
    return i_f * (i_1 * T_c1 + i_2 * T_c2) - J_o * domega_o


def active_pair(gear_actual: int, gear_target: int, n_gears: int) -> tuple[int, int] | None:
    """Gears (on clutch 1, on clutch 2) of the active pair, or None when no forward gear is known.

    Current and target gear when they sit on different clutches; otherwise the current gear and its
    pre-selected neighbour on the other clutch (the next gear up, or down in top gear).
    """
    g, tg = int(gear_actual), int(gear_target)
    if not 1 <= g <= n_gears:
        if 1 <= tg <= n_gears:
            g = tg
        else:
            return None
    if not (1 <= tg <= n_gears) or tg % 2 == g % 2:
        tg = g + 1 if g < n_gears else g - 1
    return (g, tg) if g % 2 else (tg, g)
