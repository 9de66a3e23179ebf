"""The sequential part of the Pipeline, compiled: alive counters, timeouts, the estimate grid, the core.

A line-by-line port of the reference Python path, for the `improved` observer:

    estimator/service/pipeline.py   Pipeline.on_frame / on_tick / _tick / _advance / _update_state /
                                    _estimate_frames / _status_frame / reset_observers
    estimator/service/inputs.py     InputStage.on_frame (sequential part) / timeouts
    estimator/service/rxcheck.py    RxChecker.check_raw (sequential part) / _alive / _silent_before /
                                    timed_out
    estimator/core.py               EstimatorCore.update / mark_invalid / advance / _one

The order-independent work per frame (decode, DLC, CRC, range, signal map) is done beforehand, vectorised
(estimator/compiled/inputs_batch.py); the encoding of the emitted frames afterwards
(estimator/compiled/outputs_batch.py). The result is bit for bit the reference's
(tests/test_compiled_replay.py); every function here names the reference method it mirrors.

One deliberate difference, with no effect on any output: the reference core builds an Estimate for
every observer step of an ``advance`` call, the pipeline only reads the last one; here only the last
step's observer output is computed (the `improved` observer's output is a pure function of its state,
which no later step of the same call changes).

State lives in numpy arrays (see `Kernel`), so a replay can be fed in chunks and resumed: every entry
point returns early, before a frame, when the event or sample buffer could overflow, and the shell
flushes / grows the buffers and calls again.

Layout: almost everything is packed into two arrays, Z (int64: pipeline/core/receive-check state and
the integer configuration) and F (float64: times, the last estimate, timeouts, the sample queue), at the
offsets below. This is for speed, not style: numba increfs and decrefs every array argument of every
(inlined) helper call — atomic operations — and with the state spread over 25 arrays that bookkeeping
cost more than the arithmetic (314 increfs / 888 decrefs in `run_frames`' IR).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .improved_kernel import imp_events, imp_output, imp_reset

N_MEAS = 15

# ================================================================= layout of Z (int64) and F (float64)
# Z[0:48]: pipeline + core state
HAS_LAST, LAST_US, NEXT_K, HAS_LAST_INPUT, LAST_INPUT_US, SILENT, STATE, TMASK = range(8)
EVER_VALID, HAS_SENT, SENT_STEP, E2E_AT_STATUS, CNT0, CNT1, CNT2 = range(8, 15)
ST_RX, ST_INPUT, ST_REJECTED, ST_IGNORED, ST_OWN, ST_LATE, ST_TX, ST_ESTIMATES, ST_STEPS, ST_RESUMES, \
    ST_RESETS = range(15, 26)
RX_FRAMES, RX_OK = 26, 27
HAS_T0, K, FRESH, HAS_SETTLE, TF_VALID, QPOS, QLEN, C_SAMPLES, C_LATE, C_NONFINITE, C_STEPS, N_EV, \
    UNSORTED = range(30, 43)
N_PS = 48
STAT_NAMES = ("frames_rx", "frames_input", "frames_rejected", "frames_ignored", "frames_own",
              "late_frames", "frames_tx", "estimates", "steps", "resumes", "resets")
# Z[48:60]: integer configuration
C_PERIOD_US, C_STATUS_EVERY, C_SILENCE_US, C_EVERY_INPUT, C_N_MSG, C_REQUIRED_MASK, C_STUCK_AFTER, \
    C_VARIANT, C_DBC_HASH, C_CAL_HASH = range(48, 58)
# Z[60:80]: offsets of the variable-size regions
ZO_MI, ZO_MM, ZO_MO, ZO_REQ, ZN_REQ, ZO_RL, ZO_RC, ZO_QI, ZQ_CAP, ZO_MT, ZO_RT, ZO_Q = range(60, 72)
ZO_MVAL = 80                # Z[80:95]: measurement valid flags (Measurements.valid)
Z_FIXED = 96                # then MI, MM, MO (per message), REQ, RL, RC (per message), QI (queue)
# F[0:8]: core times; F[8:12]: float configuration; F[12:22]: the last estimate; then MT, RT, queue
T0, T_LAST, T_DONE, SETTLE_START, TF = range(5)
CF_DT, CF_TIMEOUT, CF_SETTLE = range(8, 11)
E_HAS, E_STEP, E_T, E_TC, E_TC1, E_TC2, E_TO, E_TL, E_VALID = range(12, 21)
F_FIXED = 24
N_MEAS = 15
# per message: MI columns (configuration) and RL columns (state)
MI_CHECK_E2E, MI_HAS_COUNTER, MI_MOD, MI_MAX_DELTA, MI_BIT, MI_NMEAS, MI_NORDER, MI_HAS_TIMEOUT = range(8)
N_MI = 8
RL_LAST_COUNTER, RL_SAME, RL_TIMED_OUT, RL_OK, RL_HAS_T, RL_STAGE_TIMED_OUT = range(6)
N_RL = 6
# receive-check kinds (RxChecker counts; columns of RC)
KIND_NAMES = ("dlc", "crc", "counter_repeated", "counter_skipped", "counter_stuck", "counter_sequence",
              "frames_lost", "range", "timeout")
R_DLC, R_CRC, R_REPEATED, R_SKIPPED, R_STUCK, R_SEQUENCE, R_LOST, R_RANGE, R_TIMEOUT = range(9)
N_RC = 9
A_OK, A_SKIPPED = -1, R_SKIPPED      # verdicts of _alive besides the reject kinds
# events (EV columns): kind, t, counter, 6 values
EV_KIND, EV_T, EV_COUNTER, EV_V0 = 0, 1, 2, 3
N_EVCOL = 9
EV_CLUTCH, EV_OUTPUT, EV_STATUS = 0, 1, 2
STATE_INIT, STATE_OK, STATE_DEGRADED, STATE_FAULT, STATE_SILENT = range(5)


class Kernel:
    """The arrays of one compiled pipeline. Built from the configuration tables (CI, CF: int/float
    scalars at the C_* / CF_* positions minus their base; MI, MT, MM, MO per message; REQ) and the
    observer's parameters P. `PS`, `RL`, `RC`, `RT` are views for the shell (stats, write-back)."""

    def __init__(self, CI, CF, MI, MT, MM, MO, REQ, P, q_cap: int = 4096, ev_cap: int = 1 << 16):
        from .improved_kernel import new_state

        n_msg = int(CI[C_N_MSG - 48])
        n_req = len(REQ)
        o_mi = Z_FIXED
        o_mm = o_mi + n_msg * N_MI
        o_mo = o_mm + n_msg * N_MEAS
        o_req = o_mo + n_msg * N_MEAS
        o_rl = o_req + n_req
        o_rc = o_rl + n_msg * N_RL
        o_qi = o_rc + n_msg * N_RC
        Z = np.zeros(o_qi + q_cap, np.int64)
        Z[48:48 + len(CI)] = CI
        Z[ZO_MI], Z[ZO_MM], Z[ZO_MO], Z[ZO_REQ], Z[ZN_REQ] = o_mi, o_mm, o_mo, o_req, n_req
        Z[ZO_RL], Z[ZO_RC], Z[ZO_QI], Z[ZQ_CAP] = o_rl, o_rc, o_qi, q_cap
        Z[o_mi:o_mm] = np.asarray(MI, np.int64)[:n_msg].reshape(-1)
        Z[o_mm:o_mo] = np.asarray(MM, np.int64)[:n_msg].reshape(-1)
        Z[o_mo:o_req] = np.asarray(MO, np.int64)[:n_msg].reshape(-1)
        Z[o_req:o_rl] = REQ
        o_mt = F_FIXED
        o_rt = o_mt + n_msg
        o_q = o_rt + n_msg
        F = np.zeros(o_q + 2 * q_cap, np.float64)
        F[8:8 + len(CF)] = CF
        F[o_mt:o_rt] = np.asarray(MT, np.float64)[:n_msg]
        Z[ZO_MT], Z[ZO_RT], Z[ZO_Q] = o_mt, o_rt, o_q
        self.n_msg = n_msg
        self.Z, self.F, self.P = Z, F, P
        self.EV = np.zeros((ev_cap, N_EVCOL), np.float64)
        self.MV = np.full(N_MEAS, np.nan)
        self.MS = np.full(N_MEAS, -np.inf)
        self.NEW = np.zeros(q_cap, np.int64)
        self.OUT = np.zeros(9, np.float64)
        self.S, self.I = new_state(P)
        self._views()
        init_state(self.Z, self.F)
        core_reset(self.Z, self.F, self.MV, self.MS, self.P, self.S, self.I)

    def _views(self) -> None:
        Z, F, n = self.Z, self.F, self.n_msg
        self.PS = Z[:N_PS]
        self.RL = Z[Z[ZO_RL]:Z[ZO_RL] + n * N_RL].reshape(n, N_RL)
        self.RC = Z[Z[ZO_RC]:Z[ZO_RC] + n * N_RC].reshape(n, N_RC)
        self.RT = F[Z[ZO_RT]:Z[ZO_RT] + n]

    def arrays(self):
        return (self.Z, self.F, self.EV, self.P, self.S, self.I, self.MV, self.MS, self.NEW, self.OUT)

    def grow_queue(self) -> None:
        cap = int(self.Z[ZQ_CAP])
        self.Z = np.concatenate([self.Z, np.zeros(cap, np.int64)])
        self.F = np.concatenate([self.F, np.zeros(2 * cap, np.float64)])
        self.Z[ZQ_CAP] = 2 * cap
        self.NEW = np.zeros(2 * cap, np.int64)
        self._views()

    def take_events(self) -> np.ndarray:
        n = int(self.Z[N_EV])
        ev = self.EV[:n].copy()
        self.Z[N_EV] = 0
        return ev

    def grow_events(self) -> None:
        b = np.zeros((self.EV.shape[0] * 2, N_EVCOL), np.float64)
        b[:self.EV.shape[0]] = self.EV
        self.EV = b

    def room(self, until_us: int) -> int:
        return _room(self.Z, self.EV, until_us)

    def stats(self) -> dict:
        return {k: int(self.Z[ST_RX + i]) for i, k in enumerate(STAT_NAMES)}


@njit
def init_state(Z, F):
    Z[:N_PS] = 0
    F[:8] = 0.0
    o = Z[ZO_RL]
    for m in range(Z[C_N_MSG]):
        b = o + m * N_RL
        Z[b + RL_LAST_COUNTER] = -1
        Z[b + RL_SAME] = 0
        Z[b + RL_TIMED_OUT] = 1              # _State.timed_out = True (never received)
        Z[b + RL_OK] = 0
        Z[b + RL_HAS_T] = 0
        Z[b + RL_STAGE_TIMED_OUT] = 1        # InputStage._timed_out = set(msgs)
        F[Z[ZO_RT] + m] = 0.0


# ============================================================================== EstimatorCore
@njit
def core_reset(Z, F, MV, MS, P, S, I):
    """EstimatorCore() / reset(): a fresh core (the Pipeline makes a new one; counters start at 0)."""
    imp_reset(P, S, I)
    for j in range(N_MEAS):
        MV[j] = np.nan
        MS[j] = -np.inf
        Z[ZO_MVAL + j] = 0
    Z[QPOS] = 0
    Z[QLEN] = 0
    Z[UNSORTED] = 0
    F[T_LAST] = -np.inf
    F[T_DONE] = -np.inf
    Z[HAS_T0] = 0
    F[T0] = 0.0
    Z[K] = 0
    Z[HAS_SETTLE] = 0
    F[SETTLE_START] = 0.0
    Z[FRESH] = 0
    Z[TF_VALID] = 0
    Z[C_SAMPLES] = 0
    Z[C_LATE] = 0
    Z[C_NONFINITE] = 0
    Z[C_STEPS] = 0


@njit(inline=True)
def core_update(Z, F, idx, t, value):
    """EstimatorCore.update (the caller made room in the queue)."""
    if t - t != 0.0 or value - value != 0.0:
        Z[C_NONFINITE] += 1
        return
    if t < F[T_LAST]:
        Z[UNSORTED] = 1
    else:
        F[T_LAST] = t
    if t <= F[T_DONE]:
        Z[C_LATE] += 1
    n = Z[QLEN]
    q = Z[ZO_Q] + 2 * n
    F[q] = t
    F[q + 1] = value
    Z[Z[ZO_QI] + n] = idx
    Z[QLEN] = n + 1


@njit(inline=True)
def core_mark_invalid(Z, idx):
    Z[ZO_MVAL + idx] = 0
    Z[TF_VALID] = 0


@njit(inline=True)
def _fresh_until(Z, F, MS):
    o, n = Z[ZO_REQ], Z[ZN_REQ]
    for j in range(n):
        if Z[ZO_MVAL + Z[o + j]] == 0:
            return -np.inf
    m = np.inf
    for j in range(n):
        s = MS[Z[o + j]]
        if s < m:
            m = s
    return m + F[CF_TIMEOUT]


@njit
def _sort_pending(Z, F):
    """Stable insertion sort of the unprocessed samples by time (the reference's sorted(key=t))."""
    lo, hi = Z[QPOS], Z[QLEN]
    oq, oi = Z[ZO_Q], Z[ZO_QI]
    for a in range(lo + 1, hi):
        t, v, i = F[oq + 2 * a], F[oq + 2 * a + 1], Z[oi + a]
        b = a - 1
        while b >= lo and F[oq + 2 * b] > t:
            F[oq + 2 * (b + 1)] = F[oq + 2 * b]
            F[oq + 2 * (b + 1) + 1] = F[oq + 2 * b + 1]
            Z[oi + b + 1] = Z[oi + b]
            b -= 1
        F[oq + 2 * (b + 1)] = t
        F[oq + 2 * (b + 1) + 1] = v
        Z[oi + b + 1] = i
    Z[UNSORTED] = 0


@njit(inline=True)
def _k_last_at_or_before(t0, dt, x):
    if x == np.inf:
        return 1 << 62
    k = int(math.floor((x - t0) / dt))
    while t0 + (k + 1) * dt <= x:
        k += 1
    while t0 + k * dt > x:
        k -= 1
    return k


@njit(inline=True)
def _k_first_at_or_after(t0, dt, x):
    k = int(math.ceil((x - t0) / dt))
    while t0 + (k - 1) * dt >= x:
        k -= 1
    while t0 + k * dt < x:
        k += 1
    return k


@njit(inline=True)
def core_advance(Z, F, P, S, I, MV, MS, NEW, OUT, now):
    """EstimatorCore.advance(now) + Pipeline._advance: returns the number of steps computed; the last
    one's estimate goes to F[E_*] (and Z[EVER_VALID]) like `last_estimate`."""
    dt = F[CF_DT]
    oq, oi = Z[ZO_Q], Z[ZO_QI]
    if Z[HAS_T0] == 0:
        if Z[QLEN] == Z[QPOS]:
            return 0
        if Z[UNSORTED]:
            _sort_pending(Z, F)
        F[T0] = F[oq + 2 * Z[QPOS]]
        Z[HAS_T0] = 1
        Z[K] = 0
    if now != now:
        return 0
    t0 = F[T0]
    if now < t0 + Z[K] * dt:
        return 0
    if Z[UNSORTED]:
        _sort_pending(Z, F)
    settle = F[CF_SETTLE]
    k_now = _k_last_at_or_before(t0, dt, now)
    n_pend = Z[QLEN]
    n_steps = 0
    last_zero = False           # the last step's estimate is the invalid zero one (_one, not fresh)
    last_k = 0
    last_t = 0.0
    while True:
        k = Z[K]
        t_k = t0 + k * dt
        if t_k > now:
            break
        pos = Z[QPOS]
        if pos < n_pend and F[oq + 2 * pos] <= t_k:
            # ---- a step with new samples
            n_new = 0
            while pos < n_pend and F[oq + 2 * pos] <= t_k:
                idx = Z[oi + pos]
                MV[idx] = F[oq + 2 * pos + 1]
                MS[idx] = F[oq + 2 * pos]
                Z[ZO_MVAL + idx] = 1
                NEW[n_new] = idx
                n_new += 1
                pos += 1
            Z[C_SAMPLES] += pos - Z[QPOS]
            Z[QPOS] = pos
            t_fresh = _fresh_until(Z, F, MS)
            F[TF] = t_fresh
            Z[TF_VALID] = 1
            if Z[FRESH] == 1 and t_k <= t_fresh:
                imp_events(P, S, I, MV, MS, NEW, n_new, t_k)
                last_zero = False
            else:
                last_zero = _one(Z, F, P, S, I, MV, MS, NEW, n_new, t_k, t_k <= t_fresh)
            last_k = k
            last_t = t_k
            n_steps += 1
            Z[K] = k + 1
            continue
        # ---- a stretch without samples: steps k .. k+n-1
        n = k_now - k + 1
        if pos < n_pend and t0 + (k + n - 1) * dt >= F[oq + 2 * pos]:
            n_s = _k_first_at_or_after(t0, dt, F[oq + 2 * pos]) - k
            if n_s < n:
                n = max(n_s, 1)
        if Z[TF_VALID] == 0:
            F[TF] = _fresh_until(Z, F, MS)
            Z[TF_VALID] = 1
        t_fresh = F[TF]
        if t_k > t_fresh or Z[FRESH] == 0:
            last_zero = _one(Z, F, P, S, I, MV, MS, NEW, 0, t_k, t_k <= t_fresh)
            last_k = k
            last_t = t_k
            n_steps += 1
            Z[K] = k + 1
            continue
        if t0 + (k + n - 1) * dt > t_fresh:
            n_f = _k_last_at_or_before(t0, dt, t_fresh) - k + 1
            if n_f < n:
                n = n_f
        # coast n steps (observer.coast: outputs only; the last one is computed below)
        last_zero = False
        last_k = k + n - 1
        last_t = t0 + (k + n - 1) * dt
        n_steps += n
        Z[K] = k + n
    Z[C_STEPS] = Z[K]
    F[T_DONE] = t0 + (Z[K] - 1) * dt
    if n_steps == 0:
        return 0
    # ---- Pipeline._advance: the last estimate
    F[E_HAS] = 1.0
    F[E_STEP] = last_k
    F[E_T] = last_t
    if last_zero:
        F[E_TC] = F[E_TC1] = F[E_TC2] = F[E_TO] = F[E_TL] = 0.0
        F[E_VALID] = 0.0
    else:
        imp_output(P, S, I, last_t, OUT)
        F[E_TC] = OUT[0]
        F[E_TC1] = OUT[1]
        F[E_TC2] = OUT[2]
        F[E_TO] = OUT[3]
        F[E_TL] = OUT[4]
        ok = OUT[8] != 0.0 and last_t - F[SETTLE_START] >= settle
        F[E_VALID] = 1.0 if ok else 0.0
    Z[ST_STEPS] += n_steps
    if F[E_VALID] != 0.0:
        Z[EVER_VALID] = 1
    return n_steps


@njit(inline=True)
def _one(Z, F, P, S, I, MV, MS, NEW, n_new, t_k, fresh):
    """EstimatorCore._one; True when its estimate is the invalid zero one."""
    if not fresh:
        if Z[FRESH] == 1:
            imp_reset(P, S, I)
        Z[FRESH] = 0
        Z[HAS_SETTLE] = 0
        return True
    if Z[FRESH] == 0:
        Z[FRESH] = 1
        Z[HAS_SETTLE] = 1
        F[SETTLE_START] = t_k
    if n_new > 0:
        imp_events(P, S, I, MV, MS, NEW, n_new, t_k)
    return False


# ============================================================================== RxChecker / InputStage
@njit(inline=True)
def _count(Z, m, kind, n):
    Z[Z[ZO_RC] + m * N_RC + kind] += n


@njit(inline=True)
def _silent_before(Z, F, m, t):
    """RxChecker._silent_before."""
    b = Z[ZO_RL] + m * N_RL
    if Z[b + RL_TIMED_OUT] == 1:
        return True
    if Z[Z[ZO_MI] + m * N_MI + MI_HAS_TIMEOUT] == 1 and Z[b + RL_HAS_T] == 1 \
            and t - F[Z[ZO_RT] + m] > F[Z[ZO_MT] + m]:
        Z[b + RL_TIMED_OUT] = 1
        _count(Z, m, R_TIMEOUT, 1)
        return True
    return False


@njit(inline=True)
def _alive(Z, F, m, c, t):
    """RxChecker._alive: A_OK, A_SKIPPED (accepted) or the kind to reject with."""
    b = Z[ZO_RL] + m * N_RL
    mi = Z[ZO_MI] + m * N_MI
    last = Z[b + RL_LAST_COUNTER]
    silent = Z[b + RL_TIMED_OUT] == 1 or (Z[mi + MI_HAS_TIMEOUT] == 1
                                          and t - F[Z[ZO_RT] + m] > F[Z[ZO_MT] + m]
                                          and _silent_before(Z, F, m, t))
    kind = A_OK
    if last >= 0:
        delta = (c - last) % Z[mi + MI_MOD]
        if delta == 0:
            Z[b + RL_SAME] += 1
            return R_STUCK if Z[b + RL_SAME] >= Z[C_STUCK_AFTER] else R_REPEATED
        if delta != 1 and not silent:
            if delta > Z[mi + MI_MAX_DELTA]:
                Z[b + RL_LAST_COUNTER] = c
                Z[b + RL_SAME] = 1
                return R_SEQUENCE
            kind = A_SKIPPED
            _count(Z, m, R_SKIPPED, 1)
            _count(Z, m, R_LOST, delta - 1)
    Z[b + RL_LAST_COUNTER] = c
    Z[b + RL_SAME] = 1
    return kind


@njit(inline=True)
def rx_check(Z, F, m, t, dlc_ok, crc_ok, counter, n_range):
    """RxChecker.check_raw for a frame of checked message m: True = accepted."""
    Z[RX_FRAMES] += 1
    if not dlc_ok:
        _count(Z, m, R_DLC, 1)
        return False
    mi = Z[ZO_MI] + m * N_MI
    b = Z[ZO_RL] + m * N_RL
    if Z[mi + MI_CHECK_E2E] == 1:
        if not crc_ok:
            _count(Z, m, R_CRC, 1)
            return False
        kind = _alive(Z, F, m, counter, t)
        if kind != A_OK and kind != A_SKIPPED:
            _count(Z, m, kind, 1)
            return False
    elif Z[mi + MI_HAS_COUNTER] == 1:
        if counter < 0:
            if Z[mi + MI_HAS_TIMEOUT] == 1 and Z[b + RL_HAS_T] == 1 and t - F[Z[ZO_RT] + m] > F[Z[ZO_MT] + m]:
                _silent_before(Z, F, m, t)
        else:
            kind = _alive(Z, F, m, counter % Z[mi + MI_MOD], t)
            if kind != A_OK and kind != A_SKIPPED:
                _count(Z, m, kind, 1)
                return False
    else:
        if Z[mi + MI_HAS_TIMEOUT] == 1 and Z[b + RL_HAS_T] == 1 and t - F[Z[ZO_RT] + m] > F[Z[ZO_MT] + m]:
            _silent_before(Z, F, m, t)
    if n_range > 0:
        _count(Z, m, R_RANGE, n_range)
    F[Z[ZO_RT] + m] = t
    Z[b + RL_HAS_T] = 1
    Z[b + RL_TIMED_OUT] = 0
    Z[RX_OK] += 1
    Z[b + RL_OK] += 1
    Z[b + RL_STAGE_TIMED_OUT] = 0          # InputStage: _timed_out.discard(message)
    return True


@njit(inline=True)
def e2e_errors(Z):
    s = 0
    o = Z[ZO_RC]
    for m in range(Z[C_N_MSG]):
        b = o + m * N_RC
        s += Z[b + R_DLC] + Z[b + R_CRC] + Z[b + R_REPEATED] + Z[b + R_SKIPPED] + Z[b + R_STUCK] \
            + Z[b + R_SEQUENCE]
    return s


# ============================================================================== Pipeline
@njit(inline=True)
def _emit(Z, EV, kind, t, v0, v1, v2, v3, v4, v5):
    """Pipeline._frame: the frame as an event (encoded afterwards), its alive counter."""
    n = Z[N_EV]
    c = Z[CNT0 + kind]
    Z[CNT0 + kind] = (c + 1) & 0x0F
    EV[n, EV_KIND] = kind
    EV[n, EV_T] = t
    EV[n, EV_COUNTER] = c
    EV[n, EV_V0] = v0
    EV[n, EV_V0 + 1] = v1
    EV[n, EV_V0 + 2] = v2
    EV[n, EV_V0 + 3] = v3
    EV[n, EV_V0 + 4] = v4
    EV[n, EV_V0 + 5] = v5
    Z[N_EV] = n + 1
    Z[ST_TX] += 1


@njit(inline=True)
def _est_valid(Z, F):
    return F[E_VALID] != 0.0 and (Z[TMASK] & Z[C_REQUIRED_MASK]) == 0


@njit(inline=True)
def _fin(x):
    return x - x == 0.0


@njit(inline=True)
def estimate_frames(Z, F, EV, t, force):
    """Pipeline._estimate_frames."""
    if F[E_HAS] == 0.0:
        return
    step = int(F[E_STEP])
    if Z[C_EVERY_INPUT] == 1 and not force and Z[HAS_SENT] == 1 and step == Z[SENT_STEP]:
        return
    Z[HAS_SENT] = 1
    Z[SENT_STEP] = step
    Z[ST_ESTIMATES] += 1
    a, b, c, d, e = F[E_TC], F[E_TC1], F[E_TC2], F[E_TO], F[E_TL]
    finite = _fin(a) and _fin(b) and _fin(c) and _fin(d) and _fin(e)
    valid = 1.0 if finite and _est_valid(Z, F) else 0.0
    if not finite:
        a = a if _fin(a) else 0.0
        b = b if _fin(b) else 0.0
        c = c if _fin(c) else 0.0
        d = d if _fin(d) else 0.0
        e = e if _fin(e) else 0.0
    s = float(step & 0xFF)
    _emit(Z, EV, EV_CLUTCH, t, valid, s, a, b, c, 0.0)
    _emit(Z, EV, EV_OUTPUT, t, valid, s, d, e, 0.0, 0.0)


@njit(inline=True)
def status_frame(Z, EV, t):
    """Pipeline._status_frame."""
    e2e = e2e_errors(Z)
    Z[E2E_AT_STATUS] = e2e
    _emit(Z, EV, EV_STATUS, t, float(Z[STATE]), float(Z[C_VARIANT]), float(Z[TMASK] & 0xFF),
          float(min(e2e, 65535)), float(Z[C_DBC_HASH]), float(Z[C_CAL_HASH]))


@njit(inline=True)
def update_state(Z, F):
    """Pipeline._update_state."""
    if F[E_HAS] == 0.0 or (Z[EVER_VALID] == 0 and Z[TMASK] == 0):
        Z[STATE] = STATE_INIT
    elif not _est_valid(Z, F):
        Z[STATE] = STATE_FAULT
    elif Z[TMASK] != 0 or e2e_errors(Z) != Z[E2E_AT_STATUS]:
        Z[STATE] = STATE_DEGRADED
    else:
        Z[STATE] = STATE_OK


@njit
def reset_observers(Z, F, MV, MS, P, S, I):
    """Pipeline.reset_observers: a new core."""
    core_reset(Z, F, MV, MS, P, S, I)
    for j in range(E_HAS, E_VALID + 1):
        F[j] = 0.0
    Z[EVER_VALID] = 0
    Z[HAS_SENT] = 0
    Z[ST_RESETS] += 1


@njit
def tick(Z, F, EV, P, S, I, MV, MS, NEW, OUT, k):
    """Pipeline._tick(k)."""
    g_us = k * Z[C_PERIOD_US]
    g = g_us / 1e6
    if Z[SILENT] == 1:
        return
    # InputStage.timeouts + RxChecker.timed_out: the mask, and the messages that newly timed out
    # (bit 0 of RL_STAGE_TIMED_OUT: InputStage._timed_out before this call, bit 1: timed out now)
    mask = 0
    any_invalid = False
    o_rl, o_mi, o_rt, o_mt = Z[ZO_RL], Z[ZO_MI], Z[ZO_RT], Z[ZO_MT]
    n_msg = Z[C_N_MSG]
    for m in range(n_msg):
        b = o_rl + m * N_RL
        mi = o_mi + m * N_MI
        timed = 0
        if Z[b + RL_HAS_T] == 0:
            timed = 1
        elif Z[mi + MI_HAS_TIMEOUT] == 1 and g - F[o_rt + m] > F[o_mt + m]:
            if Z[b + RL_TIMED_OUT] == 0:
                Z[b + RL_TIMED_OUT] = 1
                _count(Z, m, R_TIMEOUT, 1)
            timed = 1
        if timed == 1:
            mask |= 1 << Z[mi + MI_BIT]
            if Z[b + RL_STAGE_TIMED_OUT] == 0 and Z[mi + MI_NMEAS] > 0:
                any_invalid = True
        Z[b + RL_STAGE_TIMED_OUT] |= timed << 1
    Z[TMASK] = mask
    if any_invalid:     # steps up to the last event see the samples as valid, then invalidate
        core_advance_call(Z, F, P, S, I, MV, MS, NEW, OUT, Z[LAST_US] / 1e6)
    o_mm = Z[ZO_MM]
    for m in range(n_msg):
        b = o_rl + m * N_RL
        st = Z[b + RL_STAGE_TIMED_OUT]
        timed = st >> 1
        if timed == 1 and st & 1 == 0:
            for j in range(Z[o_mi + m * N_MI + MI_NMEAS]):
                core_mark_invalid(Z, Z[o_mm + m * N_MEAS + j])
        Z[b + RL_STAGE_TIMED_OUT] = timed
    if Z[HAS_LAST_INPUT] == 0 or g_us - Z[LAST_INPUT_US] >= Z[C_SILENCE_US]:
        Z[SILENT] = 1
        Z[STATE] = STATE_SILENT
        status_frame(Z, EV, g)
        return
    core_advance(Z, F, P, S, I, MV, MS, NEW, OUT, g)
    update_state(Z, F)
    if Z[C_EVERY_INPUT] == 0:
        estimate_frames(Z, F, EV, g, False)
    elif mask != 0 and F[E_HAS] != 0.0 and Z[HAS_SENT] == 1:
        estimate_frames(Z, F, EV, g, True)
    if k % Z[C_STATUS_EVERY] == 0:
        status_frame(Z, EV, g)


@njit
def core_advance_call(Z, F, P, S, I, MV, MS, NEW, OUT, now):
    """core_advance as a real call, for the rare call sites (keeps the inlined copies few)."""
    return core_advance(Z, F, P, S, I, MV, MS, NEW, OUT, now)


@njit(inline=True)
def _room(Z, EV, until_us):
    """Would the ticks up to until_us + one frame fit the event buffer and the sample queue?"""
    per = Z[C_PERIOD_US]
    n_ticks = 0
    if Z[HAS_LAST] == 1 and Z[SILENT] == 0:
        n_ticks = until_us // per - Z[NEXT_K] + 1
        cap = Z[C_SILENCE_US] // per + 2
        if n_ticks > cap:
            n_ticks = cap
        if n_ticks < 0:
            n_ticks = 0
    need = 3 * n_ticks + 3
    if Z[N_EV] + need > EV.shape[0]:
        return 1
    if Z[QLEN] + N_MEAS + 1 > Z[ZQ_CAP]:
        return 2
    return 0


@njit(inline=True)
def _compact_queue(Z, F):
    pos, n = Z[QPOS], Z[QLEN]
    if pos == 0:
        return
    oq, oi = Z[ZO_Q], Z[ZO_QI]
    for j in range(pos, n):
        F[oq + 2 * (j - pos)] = F[oq + 2 * j]
        F[oq + 2 * (j - pos) + 1] = F[oq + 2 * j + 1]
        Z[oi + j - pos] = Z[oi + j]
    Z[QLEN] = n - pos
    Z[QPOS] = 0


@njit(inline=True)
def run_grid(Z, F, EV, P, S, I, MV, MS, NEW, OUT, until_us):
    """Pipeline._run_grid."""
    per = Z[C_PERIOD_US]
    while Z[NEXT_K] * per <= until_us:
        k = Z[NEXT_K]
        Z[NEXT_K] = k + 1
        tick(Z, F, EV, P, S, I, MV, MS, NEW, OUT, k)
        Z[LAST_US] = k * per


@njit
def run_frames(Z, F, EV, P, S, I, MV, MS, NEW, OUT, f_kind, f_msg, f_tus, f_dlc_ok, f_crc_ok, f_counter,
               f_present, f_value, f_invalid, f_nrange, f_accepted, start):
    """Pipeline.on_frame for frames start.. ; returns the index of the first frame not processed
    (== len when done; less when a buffer needs flushing / growing: Z[N_EV] full or queue full)."""
    n = f_kind.shape[0]
    per = Z[C_PERIOD_US]
    o_mi, o_mo = Z[ZO_MI], Z[ZO_MO]
    for i in range(start, n):
        # buffers: flush events / grow the queue before a frame that could overflow them
        tu = f_tus[i]
        if Z[QPOS] > 0 and Z[QLEN] + N_MEAS + 1 > Z[ZQ_CAP]:
            _compact_queue(Z, F)
        if _room(Z, EV, tu) != 0:
            return i
        Z[ST_RX] += 1
        kind = f_kind[i]
        if kind == 1:
            Z[ST_OWN] += 1
            continue
        t_us = tu
        if Z[HAS_LAST] == 1:
            last = Z[LAST_US]
            if t_us < last:
                Z[ST_LATE] += 1
                t_us = last
            if Z[NEXT_K] * per <= t_us:
                run_grid(Z, F, EV, P, S, I, MV, MS, NEW, OUT, t_us)
            Z[LAST_US] = t_us
        t = t_us / 1e6
        if kind == 0:
            Z[ST_IGNORED] += 1
            continue
        m = f_msg[i]
        if not rx_check(Z, F, m, t, f_dlc_ok[i], f_crc_ok[i], f_counter[i], f_nrange[i]):
            Z[ST_REJECTED] += 1
            continue
        f_accepted[i] = 1
        Z[ST_INPUT] += 1
        if Z[HAS_LAST] == 0:
            Z[HAS_LAST] = 1
            Z[LAST_US] = t_us
            Z[NEXT_K] = t_us // per + 1
        Z[HAS_LAST_INPUT] = 1
        Z[LAST_INPUT_US] = t_us
        if Z[SILENT] == 1:
            Z[SILENT] = 0
            Z[ST_RESUMES] += 1
            reset_observers(Z, F, MV, MS, P, S, I)
        pres = f_present[i]
        mo = o_mo + m * N_MEAS
        for j in range(Z[o_mi + m * N_MI + MI_NORDER]):
            idx = Z[mo + j]
            if (pres >> idx) & 1:
                core_update(Z, F, idx, t, f_value[i, idx])
        inv = f_invalid[i]
        if inv != 0:
            for idx in range(N_MEAS):
                if (inv >> idx) & 1:
                    core_advance_call(Z, F, P, S, I, MV, MS, NEW, OUT, t)
                    core_mark_invalid(Z, idx)
        if Z[C_EVERY_INPUT] == 1:
            if core_advance(Z, F, P, S, I, MV, MS, NEW, OUT, t) > 0:
                update_state(Z, F)
                estimate_frames(Z, F, EV, t, False)
    return n


@njit
def run_tick(Z, F, EV, P, S, I, MV, MS, NEW, OUT, now_us):
    """Pipeline.on_tick(now) (now_us = round(now * 1e6)); returns False when the event buffer must be
    flushed first (nothing done then)."""
    if Z[HAS_LAST] == 0:
        return True
    if _room(Z, EV, now_us) == 1:
        return False
    run_grid(Z, F, EV, P, S, I, MV, MS, NEW, OUT, now_us)
    return True
