"""numba-compatible port of the ``improved`` observer (estimator/observers/improved.py), bit for bit.

The state of one :class:`~estimator.observers.improved.ImprovedObserver` lives in two flat arrays
(``S`` float64, ``I`` int64), all calibration numbers and tables in one float64 array ``P`` (table
offsets/lengths stored in ``P`` as floats). The kernels mirror the Python arithmetic operation by
operation (same order, association and branches; Python's ``min``/``max`` via :func:`_pmin`/:func:`_pmax`,
``bisect_right`` via :func:`_bisect_right`) so that every output has the same bits as the reference.

    P = improved_params(cal, dt)          # plain Python
    S, I = new_state(P)                   # plain Python, already reset
    imp_reset(P, S, I)                    # == ImprovedObserver.reset()
    imp_events(P, S, I, value, stamp, new, n_new, t)   # == ImprovedObserver._events(meas)
    imp_output(P, S, I, t, out)           # out[:9] = what step() returns after its events

One ``ImprovedObserver.step(meas)`` is ``imp_events`` (only when samples arrived: n_new > 0) then
``imp_output(t)``; ``coast(meas, dt, n)`` is ``imp_output`` at ``t0 + (k0 + j) * dt`` for j = 1..n. Before
initialisation ``imp_output`` gives the reference's all-zero output (ok = 0.0).

Measurement indices are positions in ``estimator.observers.base.MEASUREMENT_NAMES``. Parity tests:
tests/test_compiled_improved.py (numba and, with ``CTE_NO_NUMBA=1``, plain Python). Bit-identity also
relies on numba calling the same libm (exp, cos) as CPython for scalars (true without SVML; the tests
would show otherwise).
"""
from __future__ import annotations

import math

import numpy as np

from estimator.compiled._jit import njit

# ---------------------------------------------------------------- measurement indices
M_OMEGA_E, M_OMEGA_T, M_OMEGA_S1, M_OMEGA_S2, M_OMEGA_OUT = 0, 1, 2, 3, 4
M_T_E_ECU, M_GEAR_ACTUAL, M_GEAR_TARGET = 9, 11, 12
N_MEAS = 15

# event codes (same bits as improved.py)
_TRACK, _WHEEL, _OUT, _TURB, _MODE = 1, 2, 4, 8, 16
_RELEVANT = _WHEEL | _OUT | _TURB | _MODE

# trackers: the five powertrain speeds (= their measurement index) and omega_w
TR_E, TR_T, TR_S1, TR_S2, TR_OUT, TR_W = 0, 1, 2, 3, 4, 5
N_TRACKS = 6

# ---------------------------------------------------------------- P layout (scalars, then tables)
P_N_GEARS = 0
P_I_F = 1
P_R_W = 2
P_K_O = 3
P_B_O = 4
P_J_E = 5
P_J_T = 6
P_J_V = 7
P_W_C = 8
P_Z_C = 9
P_W_C2 = 10          # w_c ** 2 computed by Python (pow), not re-derived in the kernel
P_W_L = 11
P_E_CLIP = 12
P_W_BETA = 13
P_W_LOW = 14
P_W_LOW_LOOP = 15
P_FREEZE = 16
P_SLIP_LOCK = 17
P_BETA_MAX = 18
P_USE_ECU = 19
P_ECU_RATE = 20
P_KAPPA_LIM = 21
P_SR_MAX_ECU = 22
P_W_ECU = 23
P_W_ECU_C = 24
P_ECU_RATE_COAST = 25
P_KAPPA_LIM_C = 26
P_COAST_IW2 = 27
P_D_PT = 28
P_D_W = 29
P_ALPHA_PT = 30
P_ALPHA_W = 31
P_UIO_JT = 32
P_UIO_WN = 33
P_UIO_ZETA = 34
P_TC_OMEGA_MIN = 35
P_RPM = 36
P_WHEEL_A = 37       # measurement index of the driven axle's wheels
P_WHEEL_B = 38
P_OFF_RATIOS = 39    # offsets (as floats) of the tables; lengths: n_gears, n_gears, n_tc x3, n_c, 15
P_OFF_JO = 40
P_OFF_SR = 41
P_OFF_TR = 42
P_OFF_CAP = 43
P_N_TC = 44
P_OFF_SRC = 45
P_N_SRC = 46
P_OFF_CODES = 47
P_N_SCALARS = 48

# ---------------------------------------------------------------- S layout
S_T_UIO = 0
S_T_T = 1
S_T_A = 2
S_DTH = 3
S_A_O = 4
S_B_OO = 5
S_A_W = 6
S_B_WW = 7
S_BETA = 8
S_DRIFT = 9
S_TW_RATE = 10
S_TW_SLOPE = 11
S_T_BETA_LAST = 12
S_KAPPA = 13
S_KAPPA_ECU = 14
S_KAPPA_C = 15
S_KAPPA_ECU_C = 16
S_T_L = 17
S_MODE_IA = 18
S_MODE_IB = 19
S_J_O_NOW = 20
S_T_REF_LAST = 21
S_T_L_LAST = 22
S_UIO_W = 23         # LumpedClutchUIO.omega_t_hat
S_UIO_TC = 24        # LumpedClutchUIO.T_c_hat
S_TRACKS = 25        # 3 per tracker: ts, y, slope
S_KN = S_TRACKS + 3 * N_TRACKS   # kappa_ecu_cn[n_c]

# ---------------------------------------------------------------- I layout
I_INIT = 0
I_MODE_KIND = 1
I_MODE_OK = 2
I_SHIFTING = 3
I_LOW = 4
I_UIO_INIT = 5
I_TRACK_N = 6        # n of each tracker
N_I = I_TRACK_N + N_TRACKS

N_OUT = 9


# ================================================================ plain Python: parameters, state, meta
def improved_params(cal, dt) -> np.ndarray:
    """Every number the kernels need, from an ``ImprovedObserver(cal, dt)`` (so derived values are
    exactly the reference's), packed in one float64 array."""
    from estimator.observers.base import MEASUREMENT_NAMES
    from estimator.observers.improved import ImprovedObserver
    from estimator.observers.turbine import RPM_PER_RAD_S

    o = ImprovedObserver(cal, dt)
    uio, tc = o.uio, o.tc
    n_g, n_tc, n_c = o.n_gears, tc.n, len(o.sr_c)
    idx = {n: i for i, n in enumerate(MEASUREMENT_NAMES)}
    assert len(MEASUREMENT_NAMES) == N_MEAS and [idx[n] for n in (
        "omega_e", "omega_t", "omega_s1", "omega_s2", "omega_out", "T_e_ecu", "gear_actual", "gear_target")] \
        == [M_OMEGA_E, M_OMEGA_T, M_OMEGA_S1, M_OMEGA_S2, M_OMEGA_OUT, M_T_E_ECU, M_GEAR_ACTUAL, M_GEAR_TARGET]
    sc = [0.0] * P_N_SCALARS
    sc[P_N_GEARS] = n_g
    sc[P_I_F], sc[P_R_W], sc[P_K_O], sc[P_B_O] = o.i_f, o.r_w, o.k_o, o.b_o
    sc[P_J_E], sc[P_J_T], sc[P_J_V] = o.J_e, o.J_t, o.J_v
    sc[P_W_C], sc[P_Z_C], sc[P_W_C2] = o.w_c, o.z_c, o.w_c ** 2
    sc[P_W_L], sc[P_E_CLIP], sc[P_W_BETA] = o.w_L, o.e_clip, o.w_beta
    sc[P_W_LOW], sc[P_W_LOW_LOOP] = o.w_low, o.w_low_loop
    sc[P_FREEZE] = 1.0 if o.freeze_in_shift else 0.0
    sc[P_SLIP_LOCK], sc[P_BETA_MAX] = o.slip_lock, o.beta_max
    sc[P_USE_ECU] = 1.0 if o.use_ecu else 0.0
    sc[P_ECU_RATE], sc[P_KAPPA_LIM], sc[P_SR_MAX_ECU] = o.ecu_rate, o.kappa_lim, o.sr_max_ecu
    sc[P_W_ECU], sc[P_W_ECU_C] = o.w_ecu, o.w_ecu_c
    sc[P_ECU_RATE_COAST], sc[P_KAPPA_LIM_C], sc[P_COAST_IW2] = o.ecu_rate_coast, o.kappa_lim_c, o.coast_iw2
    sc[P_D_PT], sc[P_D_W] = o.d_pt, o.d_w
    sc[P_ALPHA_PT], sc[P_ALPHA_W] = o.slope_alpha_pt, o.slope_alpha_w
    sc[P_UIO_JT], sc[P_UIO_WN], sc[P_UIO_ZETA] = uio.J_t, uio.omega_n, uio.zeta
    sc[P_TC_OMEGA_MIN], sc[P_RPM] = tc.omega_min, RPM_PER_RAD_S
    sc[P_WHEEL_A], sc[P_WHEEL_B] = idx[o.wheels[0]], idx[o.wheels[1]]
    codes = [0.0] * N_MEAS
    for name, c in o._codes.items():
        codes[idx[name]] = c
    tables = []
    off = P_N_SCALARS
    for key, tab in ((P_OFF_RATIOS, o.ratios), (P_OFF_JO, o.J_o), (P_OFF_SR, tc.sr), (P_OFF_TR, tc.tr),
                     (P_OFF_CAP, tc.cap), (P_OFF_SRC, o.sr_c), (P_OFF_CODES, codes)):
        sc[key] = off
        tables.extend(tab)
        off += len(tab)
    sc[P_N_TC], sc[P_N_SRC] = n_tc, n_c
    assert len(o.J_o) == n_g and len(tc.tr) == len(tc.cap) == n_tc
    return np.array(sc + [float(x) for x in tables], dtype=np.float64)


def new_state(P):
    """(S, I) sized for P, already reset."""
    S = np.zeros(S_KN + int(P[P_N_SRC]), dtype=np.float64)
    I = np.zeros(N_I, dtype=np.int64)
    imp_reset(P, S, I)
    return S, I


def improved_meta(cal, dt):
    """(required measurement indices, settle_time) of ``ImprovedObserver(cal, dt)``."""
    from estimator.observers.base import MEASUREMENT_NAMES
    from estimator.observers.improved import ImprovedObserver

    o = ImprovedObserver(cal, dt)
    return tuple(MEASUREMENT_NAMES.index(n) for n in o.required), o.settle_time


# ================================================================ helpers (Python's semantics)
@njit
def _pmin(a, b):
    """Python's ``min(a, b)``: the first unless the second is smaller."""
    return b if b < a else a


@njit
def _pmax(a, b):
    """Python's ``max(a, b)``: the first unless the second is larger."""
    return b if b > a else a


@njit
def _bisect_right(P, off, n, x):
    """``bisect.bisect_right(P[off:off + n], x)`` (same comparisons, also for nan)."""
    lo = 0
    hi = n
    while lo < hi:
        mid = (lo + hi) // 2
        if x < P[off + mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit
def _gear(x, n):
    """``int(x) if x == x else 0`` where only 1..n matters (anything else -> 0, no int overflow)."""
    if x == x and x >= 1.0 and x < n + 1.0:
        return int(x)
    return 0


@njit
def _track_add(P, S, I, k, ts, y):
    """_Track.add of tracker k."""
    b = S_TRACKS + 3 * k
    n = I[I_TRACK_N + k]
    if n and ts > S[b]:
        s = (y - S[b + 1]) / (ts - S[b])
        if n > 1:
            alpha = P[P_ALPHA_W] if k == TR_W else P[P_ALPHA_PT]
            S[b + 2] += alpha * (s - S[b + 2])
        else:
            S[b + 2] += s           # (slope is 0.0 here: 0.0 + s, as the reference; -0.0 -> 0.0)
    S[b] = ts
    S[b + 1] = y
    I[I_TRACK_N + k] = n + 1


@njit
def _track_at(P, S, k, t):
    b = S_TRACKS + 3 * k
    delay = P[P_D_W] if k == TR_W else P[P_D_PT]
    return S[b + 1] + S[b + 2] * (t - S[b] + delay)


@njit
def _uio_gains(P, h):
    """LumpedClutchUIO.gains(h): discrete_gains for max(round(h * 1e5), 1) * 1e-5."""
    key = np.rint(h * 1e5)                  # round half to even, as Python's round()
    hh = _pmax(key, 1.0) * 1e-5
    J_t, omega_n, zeta = P[P_UIO_JT], P[P_UIO_WN], P[P_UIO_ZETA]
    if zeta < 1.0:
        wd = omega_n * math.sqrt(1.0 - zeta * zeta)
        s = math.exp(-zeta * omega_n * hh) * 2.0 * math.cos(wd * hh)
    else:
        r = omega_n * math.sqrt(zeta * zeta - 1.0)
        s = math.exp((-zeta * omega_n + r) * hh) + math.exp((-zeta * omega_n - r) * hh)
    p = math.exp(-2.0 * zeta * omega_n * hh)
    return 1.0 - p, (1.0 - s + p) * J_t / hh


@njit
def _set_twist_rate(P, S, I):
    w_low = P[P_W_LOW]
    low = abs(S[S_A_O]) < w_low or abs(S[S_A_W]) < w_low
    I[I_LOW] = 1 if low else 0
    if low:
        S[S_TW_RATE] = 0.0
        S[S_TW_SLOPE] = 0.0
    else:
        S[S_TW_RATE] = S[S_A_O] - S[S_A_W]
        S[S_TW_SLOPE] = S[S_B_OO] - S[S_B_WW]


@njit
def _twist_dth(S, t):
    tau = t - S[S_T_A]
    r0 = S[S_TW_RATE] + S[S_DRIFT]
    return S[S_DTH] + tau * (r0 + 0.5 * S[S_TW_SLOPE] * tau)


@njit
def _set_mode(P, S, I, value):
    """ImprovedObserver._mode(v) -> I[I_MODE_KIND], S[S_MODE_IA], S[S_MODE_IB], I[I_MODE_OK]."""
    n = int(P[P_N_GEARS])
    ga = _gear(value[M_GEAR_ACTUAL], n)
    gt = _gear(value[M_GEAR_TARGET], n)
    if not 1 <= ga <= n:
        if 1 <= gt <= n:
            ga = gt
        else:
            I[I_MODE_KIND] = 0
            S[S_MODE_IA] = 0.0
            S[S_MODE_IB] = 0.0
            I[I_MODE_OK] = 0
            return
    if not 1 <= gt <= n:
        gt = ga
    w_t = S[S_TRACKS + 3 * TR_T + 1]
    slip1 = w_t - S[S_TRACKS + 3 * TR_S1 + 1]
    slip2 = w_t - S[S_TRACKS + 3 * TR_S2 + 1]
    c_off = 1 if ga % 2 else 2
    o_r = int(P[P_OFF_RATIOS])
    I[I_MODE_OK] = 1
    if gt == ga or gt % 2 == ga % 2:
        I[I_MODE_KIND] = c_off
        S[S_MODE_IA] = P[o_r + ga - 1]
        S[S_MODE_IB] = 0.0
        return
    c_on = 3 - c_off
    lock = P[P_SLIP_LOCK]
    sgn_c = 1.0 if S[S_UIO_TC] >= 0.0 else -1.0
    s_off = slip1 if c_off == 1 else slip2
    s_on = slip1 if c_on == 1 else slip2
    off_can = abs(s_off) < lock or s_off * sgn_c > 0.0
    on_can = abs(s_on) < lock or s_on * sgn_c > 0.0
    if on_can and not off_can:
        I[I_MODE_KIND] = c_on
        S[S_MODE_IA] = P[o_r + gt - 1]
        S[S_MODE_IB] = 0.0
        return
    if off_can and not on_can:
        I[I_MODE_KIND] = c_off
        S[S_MODE_IA] = P[o_r + ga - 1]
        S[S_MODE_IB] = 0.0
        return
    if c_off == 1:
        g1, g2 = ga, gt
    else:
        g1, g2 = gt, ga
    I[I_MODE_KIND] = 3
    S[S_MODE_IA] = P[o_r + g1 - 1]
    S[S_MODE_IB] = P[o_r + g2 - 1]


@njit
def _J_o(P, value):
    n = int(P[P_N_GEARS])
    g = _gear(value[M_GEAR_ACTUAL], n)
    o_j = int(P[P_OFF_JO])
    return P[o_j + g - 1] if 1 <= g <= n else P[o_j]


@njit
def _turbine_torque(P, S, I, t, value, h):
    """ImprovedObserver._turbine_torque (with ConverterMap.point inlined)."""
    w_e = _track_at(P, S, TR_E, t)
    w_t = _track_at(P, S, TR_T, t)
    # ---- ConverterMap.point(w_e, w_t)
    o_sr, o_tr, o_cap, n_tc = int(P[P_OFF_SR]), int(P[P_OFF_TR]), int(P[P_OFF_CAP]), int(P[P_N_TC])
    if not w_e > P[P_TC_OMEGA_MIN]:
        T_p_map, TR, sr = 0.0, P[o_tr], 0.0
    else:
        s = w_t / w_e
        n_e = w_e * P[P_RPM]
        if s <= P[o_sr]:
            T_p_map, TR, sr = P[o_cap] * n_e * n_e, P[o_tr], s
        elif s >= P[o_sr + n_tc - 1]:
            T_p_map, TR, sr = P[o_cap + n_tc - 1] * n_e * n_e, P[o_tr + n_tc - 1], s
        else:
            i = _bisect_right(P, o_sr, n_tc, s) - 1
            w = (s - P[o_sr + i]) / (P[o_sr + i + 1] - P[o_sr + i])
            T_p_map = (P[o_cap + i] + w * (P[o_cap + i + 1] - P[o_cap + i])) * n_e * n_e
            TR = P[o_tr + i] + w * (P[o_tr + i + 1] - P[o_tr + i])
            sr = s
    coast = sr > 1.0
    o_c, n_c = int(P[P_OFF_SRC]), int(P[P_N_SRC])
    te_slope = S[S_TRACKS + 3 * TR_E + 2]
    kind = I[I_MODE_KIND]
    if P[P_USE_ECU] != 0.0 and abs(te_slope) < 400.0 and (kind == 1 or kind == 2):
        T_ecu = value[M_T_E_ECU]
        T_p_ecu = T_ecu - P[P_J_E] * te_slope
        lim = P[P_KAPPA_LIM]
        if coast:
            if T_ecu == T_ecu and T_p_map < -10.0 and T_p_ecu < -5.0 and sr > 1.02:
                lc = P[P_KAPPA_LIM_C]
                r = _pmax(1.0 - lc, _pmin(1.0 + lc, T_p_ecu / T_p_map))
                g = _pmin(1.0, h * P[P_ECU_RATE_COAST])
                iw2 = P[P_COAST_IW2]
                for j in range(n_c):
                    d = sr - P[o_c + j]
                    phi = math.exp(-d * d * iw2)
                    if phi > 1e-3:
                        S[S_KN + j] += g * phi * (r - S[S_KN + j])
        elif T_ecu == T_ecu and T_ecu > 30.0 and T_p_map > 30.0 and sr < P[P_SR_MAX_ECU]:
            r = _pmax(1.0 - lim, _pmin(1.0 + lim, T_p_ecu / T_p_map))
            S[S_KAPPA_ECU] += _pmin(1.0, h * P[P_ECU_RATE]) * (r - S[S_KAPPA_ECU])
            S[S_KAPPA] = 1.0 + P[P_W_ECU] * (S[S_KAPPA_ECU] - 1.0)
    if coast:
        # _coast_node(sr)
        if sr <= P[o_c]:
            i, w = 0, 0.0
        elif sr >= P[o_c + n_c - 1]:
            i, w = n_c - 2, 1.0
        else:
            i = _bisect_right(P, o_c, n_c, sr) - 1
            w = (sr - P[o_c + i]) / (P[o_c + i + 1] - P[o_c + i])
        S[S_KAPPA_ECU_C] = S[S_KN + i] + w * (S[S_KN + i + 1] - S[S_KN + i])
        S[S_KAPPA_C] = 1.0 + P[P_W_ECU_C] * (S[S_KAPPA_ECU_C] - 1.0)
        return S[S_KAPPA_C] * T_p_map * TR
    return S[S_KAPPA] * T_p_map * TR


@njit
def _initialise(P, S, I, value, t):
    """ImprovedObserver._initialise."""
    bt = S_TRACKS + 3 * TR_T
    S[S_T_UIO] = S[bt] - P[P_D_PT]
    I[I_MODE_KIND] = 1
    S[S_MODE_IA] = P[int(P[P_OFF_RATIOS])]
    S[S_MODE_IB] = 0.0
    I[I_MODE_OK] = 1
    S[S_T_T] = _turbine_torque(P, S, I, S[S_T_UIO], value, 0.0)
    S[S_UIO_W] = S[bt + 1]        # uio.init(tt.y, T_t)
    S[S_UIO_TC] = S[S_T_T]
    I[I_UIO_INIT] = 1
    _set_mode(P, S, I, value)
    S[S_T_A] = t
    i_f = P[P_I_F]
    bo, bw = S_TRACKS + 3 * TR_OUT, S_TRACKS + 3 * TR_W
    S[S_A_O] = _track_at(P, S, TR_OUT, t) / i_f
    S[S_B_OO] = S[bo + 2] / i_f
    bm = P[P_BETA_MAX]
    if S[S_A_O] > 5.0 and S[bo + 1] / i_f > 5.0:      # ImprovedObserver._initialise (issue 12.1)
        S[S_BETA] = _pmax(-bm, _pmin(bm, S[bw + 1] / (S[bo + 1] / i_f) - 1.0))
    S[S_A_W] = _track_at(P, S, TR_W, t) / (1.0 + S[S_BETA])
    S[S_B_WW] = S[bw + 2] / (1.0 + S[S_BETA])
    _set_twist_rate(P, S, I)
    kind = I[I_MODE_KIND]
    T_in = i_f * S[S_MODE_IA] * S[S_UIO_TC] if (kind == 1 or kind == 2) else 0.0
    S[S_DTH] = (T_in - P[P_B_O] * S[S_TW_RATE]) / P[P_K_O]
    S[S_T_L] = T_in
    S[S_T_REF_LAST] = S[bo]
    S[S_T_L_LAST] = S[bw]
    S[S_T_BETA_LAST] = S[bw]
    I[I_INIT] = 1


# ================================================================ the interface
@njit
def imp_reset(P, S, I):
    """ImprovedObserver.reset(): every state slot 0 (trackers, UIO, twist, bias, T_L, mode (0, 0, 0,
    False), init, shifting, low) except the converter scales (1) and J_o now (J_o of gear 1)."""
    for j in range(len(S)):
        S[j] = 0.0
    for j in range(len(I)):
        I[j] = 0
    S[S_KAPPA] = 1.0
    S[S_KAPPA_ECU] = 1.0
    S[S_KAPPA_C] = 1.0
    S[S_KAPPA_ECU_C] = 1.0
    for j in range(int(P[P_N_SRC])):
        S[S_KN + j] = 1.0
    S[S_J_O_NOW] = P[int(P[P_OFF_JO])]


@njit
def imp_events(P, S, I, value, stamp, new, n_new, t):
    """ImprovedObserver._events(meas) (meas.value/stamp = value/stamp by measurement index, meas.new =
    new[:n_new] in arrival order, meas.t = t)."""
    o_codes = int(P[P_OFF_CODES])
    mask = 0
    for j in range(n_new):
        m = new[j]
        c = int(P[o_codes + m])
        if c & _TRACK:
            _track_add(P, S, I, m, stamp[m], value[m])
        mask |= c
    w_new = mask & _WHEEL
    o_new = mask & _OUT
    t_new = mask & _TURB
    if I[I_INIT] and not mask & _RELEVANT:
        return
    wa, wb = int(P[P_WHEEL_A]), int(P[P_WHEEL_B])
    if w_new:
        _track_add(P, S, I, TR_W, _pmax(stamp[wa], stamp[wb]), 0.5 * (value[wa] + value[wb]) / P[P_R_W])
    if not I[I_INIT]:
        all_n = True
        for k in range(N_TRACKS):
            if I[I_TRACK_N + k] == 0:
                all_n = False
        if all_n and value[M_GEAR_ACTUAL] == value[M_GEAR_ACTUAL]:
            _initialise(P, S, I, value, t)
        return
    bo, bw = S_TRACKS + 3 * TR_OUT, S_TRACKS + 3 * TR_W
    inv_fd = 1.0 / P[P_I_F]
    if o_new or w_new:
        S[S_DTH] = _twist_dth(S, t)
        S[S_T_A] = t
        S[S_A_O] = _track_at(P, S, TR_OUT, t) * inv_fd
        S[S_B_OO] = S[bo + 2] * inv_fd
        scale = 1.0 / (1.0 + S[S_BETA])
        S[S_A_W] = _track_at(P, S, TR_W, t) * scale
        S[S_B_WW] = S[bw + 2] * scale
        _set_twist_rate(P, S, I)
    if t_new:
        bt = S_TRACKS + 3 * TR_T
        ts = S[bt] - P[P_D_PT]
        h = ts - S[S_T_UIO]
        if h > 0.0:
            # uio.predict(h, T_t); uio.correct(tt.y, h)
            S[S_UIO_W] += h * (S[S_T_T] - S[S_UIO_TC]) / P[P_UIO_JT]
            k1, k2 = _uio_gains(P, h)
            e = S[bt + 1] - S[S_UIO_W]
            S[S_UIO_W] += k1 * e
            S[S_UIO_TC] -= k2 * e
            S[S_T_UIO] = ts
            S[S_T_T] = _turbine_torque(P, S, I, ts, value, h)
    if mask & _MODE:
        _set_mode(P, S, I, value)
        S[S_J_O_NOW] = _J_o(P, value)
        I[I_SHIFTING] = 1 if value[M_GEAR_ACTUAL] != value[M_GEAR_TARGET] else 0
    kind = I[I_MODE_KIND]
    if w_new and S[S_A_O] > 5.0 and (kind == 1 or kind == 2) and not I[I_SHIFTING]:
        h = S[bw] - S[S_T_BETA_LAST]
        S[S_T_BETA_LAST] = S[bw]
        if 0.0 < h < 0.2:
            r = _track_at(P, S, TR_W, t) / (_track_at(P, S, TR_OUT, t) * inv_fd) - 1.0
            bm = P[P_BETA_MAX]
            r = -bm if r < -bm else (bm if r > bm else r)
            S[S_BETA] += _pmin(1.0, h * P[P_W_BETA]) * (r - S[S_BETA])
    else:
        S[S_T_BETA_LAST] = S[bw]
    if o_new and (kind == 1 or kind == 2) and not (I[I_SHIFTING] and P[P_FREEZE] != 0.0):
        k_o = P[P_K_O]
        T_in = P[P_I_F] * S[S_MODE_IA] * S[S_UIO_TC]
        T_ref = T_in - S[S_J_O_NOW] * S[S_B_OO]
        T_o = k_o * S[S_DTH] + P[P_B_O] * S[S_TW_RATE]
        e = T_ref - T_o
        lim = P[P_E_CLIP] + 0.2 * abs(T_ref)
        e = -lim if e < -lim else (lim if e > lim else e)
        h = _pmax(1e-4, _pmin(0.05, S[bo] - S[S_T_REF_LAST]))
        S[S_T_REF_LAST] = S[bo]
        if I[I_LOW]:
            S[S_DTH] += _pmin(1.0, h * P[P_W_LOW_LOOP]) * e / k_o
            S[S_DRIFT] = 0.0
        else:
            S[S_DTH] += h * 2.0 * P[P_Z_C] * P[P_W_C] * e / k_o
            S[S_DRIFT] += h * P[P_W_C2] * e / k_o
    if w_new:
        T_o = P[P_K_O] * S[S_DTH] + P[P_B_O] * S[S_TW_RATE]
        h = S[bw] - S[S_T_L_LAST]
        S[S_T_L_LAST] = S[bw]
        if 0.0 < h < 0.2:
            target = T_o - P[P_J_V] * S[S_B_WW]
            S[S_T_L] += _pmin(1.0, h * P[P_W_L]) * (target - S[S_T_L])


@njit
def imp_output(P, S, I, t, out):
    """out[:9] = (T_c, T_c1, T_c2, T_o, T_L, omega_t_hat, omega_o_hat, omega_w_hat, ok) at step time t
    (ImprovedObserver._output / _coast_fast; all zeros before initialisation)."""
    if not I[I_INIT]:
        for j in range(N_OUT):
            out[j] = 0.0
        return
    T_c = S[S_UIO_TC]
    g_t = (S[S_T_T] - T_c) / P[P_J_T]
    w_t_hat = S[S_UIO_W] + (t - S[S_T_UIO]) * g_t
    tau = t - S[S_T_A]
    dw0, db = S[S_TW_RATE], S[S_TW_SLOPE]
    r0 = dw0 + S[S_DRIFT]
    dth = S[S_DTH] + tau * (r0 + 0.5 * db * tau)
    dw = dw0 + db * tau
    T_o = P[P_K_O] * dth + P[P_B_O] * dw
    kind = I[I_MODE_KIND]
    if kind == 1:
        T_c1, T_c2 = T_c, 0.0
    elif kind == 2:
        T_c1, T_c2 = 0.0, T_c
    elif kind == 3:
        ia, ib = S[S_MODE_IA], S[S_MODE_IB]
        # split_pair(T_c, T_o, ia, ib, i_f, J_o, b_oo)[0]
        T_in = (T_o + S[S_J_O_NOW] * S[S_B_OO]) / P[P_I_F]
        T_c1 = (T_in - ib * T_c) / (ia - ib)
        if T_c >= 0.0:
            lo, hi = 0.0, T_c
        else:
            lo, hi = T_c, 0.0
        T_c1 = lo if T_c1 < lo else (hi if T_c1 > hi else T_c1)
        T_c2 = T_c - T_c1
    else:
        T_c1 = 0.0
        T_c2 = 0.0
    out[0] = T_c
    out[1] = T_c1
    out[2] = T_c2
    out[3] = T_o
    out[4] = S[S_T_L]
    out[5] = w_t_hat
    out[6] = S[S_A_O] + S[S_B_OO] * tau
    out[7] = S[S_A_W] + S[S_B_WW] * tau
    out[8] = 1.0 if I[I_MODE_OK] else 0.0
