"""Torque converter, eq. (8): T_p = C(SR)·ω_e·|ω_e| on the pump, T_t = TR(SR)·T_p on the turbine.

The paper writes eq. (8) as ``T_t = T_r(s)·C(s)·ω_e²`` with a "capacity factor" C. Tables follow the
ADVISOR default converter [ADV]: torque ratio 2.00 at SR 0 falling (linearly, assumed) to 1.00 at
SR ≥ 0.9; K-factor K = n_in/√T_in from the input speed needed to absorb 100 N·m: 1444 rpm (SR 0),
1973 (0.8), 2107 (0.85), 2272 (0.9), 3044 (0.95); the SR 0.1–0.7 values in between are an assumed
smooth, nearly flat rise (typical of a "loose" passenger-car converter).

Tabulated quantity: C = 1/K² in SI (N·m per (rad/s)²). K → ∞ at SR = 1 but C stays finite (zero),
which is why the table holds C, not K (issue 2 item 2).

Coast (SR > 1, the wheels drive the engine): the converter works as a reversed fluid coupling — the
turbine is the pumping member, so the torque scales with the *turbine* speed squared at the reversed
speed ratio SR' = ω_e/ω_t < 1:  T_p = T_t = −c_coast·C(SR')·ω_t²  (TR = 1) [ASSUMP: the drive capacity
curve mirrored, scaled by c_coast = 0.7 — coast capacity of a converter is lower than drive]. Written
over the engine speed this is C(SR) = −c_coast·C(1/SR)·SR² for SR > 1 (the `converter_tables` rows
above SR 1); it is finite at every SR and continuous through SR = 1. (Scaling the coast torque with
ω_e² instead, as a plain SR table would, makes it vanish when a closed-throttle engine falls far below
the turbine — the engine would then drop under idle while coasting at speed.) Dissipation
T_p·ω_e − T_t·ω_t ≥ 0 everywhere (TR·SR ≤ 1 in drive; T < 0 with ω_e < ω_t in coast).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from ._num import interp1
from .params import RPM

_SR = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0,
                1.05, 1.1, 1.15, 1.2])
# K-factor, rpm/sqrt(N·m): [ADV] at 0, 0.8, 0.85, 0.9, 0.95; assumed in between
_K_RPM = np.array([144.4, 144.8, 145.5, 146.6, 148.4, 151.5, 157.0, 170.0, 197.3, 210.7, 227.2, 304.4])


COAST_FACTOR = 0.7


def converter_tables():
    """Drive tables used by the kernel: (SR grid 0…1, C(SR) N·m/(rad/s)², TR(SR))."""
    sr = _SR[_SR <= 1.0]
    C = np.zeros(sr.size)
    C[:12] = 1.0 / (_K_RPM * RPM) ** 2             # SR 0 … 0.95
    C[12] = 0.0                                    # SR = 1: no slip, no torque
    TR = np.where(sr < 0.9, 2.0 - sr / 0.9, 1.0)
    return sr.copy(), C, TR


def converter_tables_with_coast(c_coast: float = COAST_FACTOR):
    """The same model tabulated over SR 0…1.2 in ω_e² form (coast rows: −c_coast·C(1/SR)·SR²)."""
    sr_d, C_d, TR_d = converter_tables()
    C = np.interp(_SR, sr_d, C_d)
    TR = np.interp(_SR, sr_d, TR_d)
    hi = _SR > 1.0
    C[hi] = -c_coast * np.interp(1.0 / _SR[hi], sr_d, C_d) * _SR[hi] ** 2
    return _SR.copy(), C, TR


def K_factor_rpm(sr: float) -> float:
    """K = n_in/√T_in in rpm/√(N·m) at speed ratio ``sr`` (drive side), from the C table."""
    sr_g, C, _ = converter_tables()
    c = float(np.interp(sr, sr_g, C))
    return math.inf if c <= 0 else 1.0 / (math.sqrt(c) * RPM)


@njit
def converter_torques(conv_sr, conv_C, conv_TR, c_coast, omega_e, omega_t):
    """Pump and turbine torque (T_p, T_t) of eq. (8) from the two speeds (drive and coast)."""
    if omega_t <= omega_e:             # drive: the pump drives the turbine
        we = omega_e
        if we < 1.0:                   # stalled engine: no meaningful speed ratio
            we = 1.0
        sr = omega_t / we
        C = interp1(conv_sr, conv_C, sr)
        TR = interp1(conv_sr, conv_TR, sr)
        T_p = C * omega_e * abs(omega_e)
        return T_p, TR * T_p
    # coast: reversed coupling, the turbine pumps (TR = 1)
    sr_r = omega_e / omega_t
    T = -c_coast * interp1(conv_sr, conv_C, sr_r) * omega_t * omega_t
    return T, T


# ------------------------------------------------------------------ a car's own converter curve
#: resolution of the dense table a car's curve is tabulated on for the kernel's linear lookup (SR step);
#: the linear lookup then differs from the cubic by < 0.03 % of C below SR 0.97 (measured over the test
#: fleet; tests/test_sim_fleet.py holds < 0.2 %)
CAR_TABLE_POINTS = 801


def check_nodes(sr, K) -> None:
    """A car's K-curve nodes: SR strictly increasing from 0 to 1, K > 0 rising (C = 1/K² falling), K = inf
    (C = 0) only at SR 1. ValueError with one line otherwise."""
    sr = np.asarray(sr, float)
    K = np.asarray(K, float)
    if sr.size < 3 or sr.size != K.size:
        raise ValueError(f"conv_sr_nodes/conv_K_nodes: need >= 3 nodes of equal count, got {sr.size}/{K.size}")
    if sr[0] != 0.0 or sr[-1] != 1.0 or np.any(np.diff(sr) <= 0):
        raise ValueError("conv_sr_nodes must rise strictly from 0.0 to 1.0")
    if not (np.all(np.isfinite(K[:-1])) and np.all(K[:-1] > 0) and (K[-1] > 0 or np.isinf(K[-1]))):
        raise ValueError("conv_K_nodes must be > 0 (finite below SR 1, inf allowed at SR 1)")
    if np.any(np.diff(K) <= 0):
        raise ValueError("conv_K_nodes must rise with the speed ratio (the converter loosens towards coupling)")


def pchip(x, y, xq):
    """Monotone piecewise-cubic Hermite interpolation (Fritsch & Carlson 1980; the slopes of Fritsch &
    Butland, harmonic means of the secants, zero at a local extremum; end slopes by the three-point
    formula, limited). Monotone data give a monotone curve through every node."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    h = np.diff(x)
    d = np.diff(y) / h
    m = np.zeros_like(y)
    w1 = 2.0 * h[1:] + h[:-1]
    w2 = h[1:] + 2.0 * h[:-1]
    same = d[:-1] * d[1:] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        m[1:-1] = np.where(same, (w1 + w2) / (w1 / d[:-1] + w2 / d[1:]), 0.0)

    def end(h0, h1, d0, d1):
        s = ((2.0 * h0 + h1) * d0 - h0 * d1) / (h0 + h1)
        if np.sign(s) != np.sign(d0):
            return 0.0
        if np.sign(d0) != np.sign(d1) and abs(s) > 3.0 * abs(d0):
            return 3.0 * d0
        return s

    m[0] = end(h[0], h[1], d[0], d[1])
    m[-1] = end(h[-1], h[-2], d[-1], d[-2])
    xq = np.asarray(xq, float)
    i = np.clip(np.searchsorted(x, xq, side="right") - 1, 0, x.size - 2)
    t = (xq - x[i]) / h[i]
    h00 = (1 + 2 * t) * (1 - t) ** 2
    h10 = t * (1 - t) ** 2
    h01 = t * t * (3 - 2 * t)
    h11 = t * t * (t - 1)
    return h00 * y[i] + h10 * h[i] * m[i] + h01 * y[i + 1] + h11 * h[i] * m[i + 1]


def car_tables(sr_nodes, K_nodes, points: int = CAR_TABLE_POINTS):
    """Drive tables of a car's own converter: C = 1/K² at its nodes, a monotone cubic between them
    (not the calibration's piecewise-linear table on its nodes), tabulated on a dense SR grid for the
    kernel's lookup; torque ratio as `converter_tables`. Returns (SR grid, C, TR)."""
    check_nodes(sr_nodes, K_nodes)
    K = np.asarray(K_nodes, float)
    C_nodes = np.where(np.isinf(K), 0.0, 1.0 / (K * RPM) ** 2)
    sr = np.linspace(0.0, 1.0, int(points))
    C = np.maximum(pchip(sr_nodes, C_nodes, sr), 0.0)
    TR = np.where(sr < 0.9, 2.0 - sr / 0.9, 1.0)
    return sr, C, TR
