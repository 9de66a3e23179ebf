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

State lives in numpy arrays (see `KernelState`), so a replay can be fed in chunks and resumed: every
entry point returns early, before a frame, when the event or sample buffer could overflow, and the
shell flushes / grows the buffers and calls again.
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .improved_kernel import imp_events, imp_output, imp_reset

N_MEAS = 15

# ---- PS (int64 state) indices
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
# ---- PF (float64 state) indices
T0, T_LAST, T_DONE, SETTLE_START, TF = range(5)
N_PF = 8
# ---- CI (int64 config) indices
C_PERIOD_US, C_STATUS_EVERY, C_SILENCE_US, C_EVERY_INPUT, C_N_MSG, C_REQUIRED_MASK, C_STUCK_AFTER, \
    C_VARIANT, C_DBC_HASH, C_CAL_HASH = range(10)
N_CI = 12
# ---- CF (float64 config)
CF_DT, CF_TIMEOUT, CF_SETTLE = range(3)
N_CF = 4
# ---- per message: MI columns (int64) and RL columns (int64 state)
MI_CHECK_E2E, MI_HAS_COUNTER, MI_MOD, MI_MAX_DELTA, MI_BIT, MI_NMEAS, MI_NORDER, MI_HAS_TIMEOUT = range(8)
N_MI = 8
RL_LAST_COUNTER, RL_SAME, RL_TIMED_OUT, RL_OK, RL_HAS_T, RL_STAGE_TIMED_OUT = range(6)
N_RL = 6
# ---- receive-check kinds (RxChecker counts; columns of RC)
KIND_NAMES = ("dlc", "crc", "counter_repeated", "counter_skipped", "counter_stuck", "counter_sequence",
              "frames_lost", "range", "timeout")
R_DLC, R_CRC, R_REPEATED, R_SKIPPED, R_STUCK, R_SEQUENCE, R_LOST, R_RANGE, R_TIMEOUT = range(9)
N_RC = 9
# rx verdicts of _alive
A_OK, A_SKIPPED = -1, R_SKIPPED
# ---- events (EV columns): kind, t, counter, 6 values
EV_KIND, EV_T, EV_COUNTER, EV_V0 = 0, 1, 2, 3
N_EVCOL = 9
EV_CLUTCH, EV_OUTPUT, EV_STATUS = 0, 1, 2
STATE_INIT, STATE_OK, STATE_DEGRADED, STATE_FAULT, STATE_SILENT = range(5)
# ---- last estimate (EST)
E_HAS, E_STEP, E_T, E_TC, E_TC1, E_TC2, E_TO, E_TL, E_VALID = range(9)
N_EST = 10


class Kernel:
    """All arrays of one compiled pipeline: config (CI, CF, MI, MT, MM, MO, REQ), state, buffers."""

    def __init__(self, CI, CF, MI, MT, MM, MO, REQ, P, q_cap: int = 4096, ev_cap: int = 1 << 16):
        self.CI, self.CF, self.MI, self.MT, self.MM, self.MO, self.REQ, self.P = CI, CF, MI, MT, MM, MO, REQ, P
        from .improved_kernel import new_state

        n_msg = int(CI[C_N_MSG])
        self.PS = np.zeros(N_PS, np.int64)
        self.PF = np.zeros(N_PF, np.float64)
        self.EST = np.zeros(N_EST, np.float64)
        self.MV = np.full(N_MEAS, np.nan)
        self.MS = np.full(N_MEAS, -np.inf)
        self.MVAL = np.zeros(N_MEAS, np.int64)
        self.QT = np.zeros(q_cap, np.float64)
        self.QI = np.zeros(q_cap, np.int64)
        self.QV = np.zeros(q_cap, np.float64)
        self.RL = np.zeros((n_msg, N_RL), np.int64)
        self.RT = np.zeros(n_msg, np.float64)
        self.RC = np.zeros((n_msg, N_RC), np.int64)
        self.EV = np.zeros((ev_cap, N_EVCOL), np.float64)
        self.S, self.I = new_state(P)
        self.NEW = np.zeros(max(q_cap, 64), np.int64)
        self.OUT = np.zeros(9, np.float64)
        init_state(self.PS, self.PF, self.RL, self.RT)
        core_reset(self.PS, self.PF, self.MV, self.MS, self.MVAL, self.P, self.S, self.I)

    def arrays(self):
        return (self.CI, self.CF, self.MI, self.MT, self.MM, self.MO, self.REQ, self.P, self.PS, self.PF,
                self.EST, self.MV, self.MS, self.MVAL, self.QT, self.QI, self.QV, self.RL, self.RT, self.RC,
                self.EV, self.S, self.I, self.NEW, self.OUT)

    def grow_queue(self) -> None:
        n = self.QT.shape[0] * 2
        for name in ("QT", "QI", "QV"):
            a = getattr(self, name)
            b = np.zeros(n, a.dtype)
            b[:a.shape[0]] = a
            setattr(self, name, b)
        self.NEW = np.zeros(n, np.int64)

    def take_events(self) -> np.ndarray:
        n = int(self.PS[N_EV])
        ev = self.EV[:n].copy()
        self.PS[N_EV] = 0
        return ev

    def grow_events(self) -> None:
        b = np.zeros((self.EV.shape[0] * 2, N_EVCOL), np.float64)
        b[:self.EV.shape[0]] = self.EV
        self.EV = b

    def stats(self) -> dict:
        return {k: int(self.PS[ST_RX + i]) for i, k in enumerate(STAT_NAMES)}


@njit
def init_state(PS, PF, RL, RT):
    PS[:] = 0
    PF[:] = 0.0
    for m in range(RL.shape[0]):
        RL[m, RL_LAST_COUNTER] = -1
        RL[m, RL_SAME] = 0
        RL[m, RL_TIMED_OUT] = 1              # _State.timed_out = True (never received)
        RL[m, RL_OK] = 0
        RL[m, RL_HAS_T] = 0
        RL[m, RL_STAGE_TIMED_OUT] = 1        # InputStage._timed_out = set(msgs)
        RT[m] = 0.0


# ============================================================================== EstimatorCore
@njit
def core_reset(PS, PF, MV, MS, MVAL, P, S, I):
    """EstimatorCore() / reset(): a fresh core (the Pipeline makes a new one; counters start at 0)."""
    imp_reset(P, S, I)
    for j in range(MV.shape[0]):
        MV[j] = np.nan
        MS[j] = -np.inf
        MVAL[j] = 0
    PS[QPOS] = 0
    PS[QLEN] = 0
    PS[UNSORTED] = 0
    PF[T_LAST] = -np.inf
    PF[T_DONE] = -np.inf
    PS[HAS_T0] = 0
    PF[T0] = 0.0
    PS[K] = 0
    PS[HAS_SETTLE] = 0
    PF[SETTLE_START] = 0.0
    PS[FRESH] = 0
    PS[TF_VALID] = 0
    PS[C_SAMPLES] = 0
    PS[C_LATE] = 0
    PS[C_NONFINITE] = 0
    PS[C_STEPS] = 0


@njit(inline=True)
def core_update(PS, PF, QT, QI, QV, idx, t, value):
    """EstimatorCore.update (the caller made room in the queue)."""
    if t - t != 0.0 or value - value != 0.0:
        PS[C_NONFINITE] += 1
        return
    if t < PF[T_LAST]:
        PS[UNSORTED] = 1
    else:
        PF[T_LAST] = t
    if t <= PF[T_DONE]:
        PS[C_LATE] += 1
    n = PS[QLEN]
    QT[n] = t
    QI[n] = idx
    QV[n] = value
    PS[QLEN] = n + 1


@njit(inline=True)
def core_mark_invalid(PS, MVAL, idx):
    MVAL[idx] = 0
    PS[TF_VALID] = 0


@njit(inline=True)
def _fresh_until(CF, REQ, MS, MVAL):
    for j in range(REQ.shape[0]):
        if MVAL[REQ[j]] == 0:
            return -np.inf
    m = np.inf
    for j in range(REQ.shape[0]):
        s = MS[REQ[j]]
        if s < m:
            m = s
    return m + CF[CF_TIMEOUT]


@njit
def _sort_pending(PS, QT, QI, QV):
    """Stable insertion sort of the unprocessed samples by time (the reference's sorted(key=t))."""
    lo, hi = PS[QPOS], PS[QLEN]
    for a in range(lo + 1, hi):
        t, i, v = QT[a], QI[a], QV[a]
        b = a - 1
        while b >= lo and QT[b] > t:
            QT[b + 1], QI[b + 1], QV[b + 1] = QT[b], QI[b], QV[b]
            b -= 1
        QT[b + 1], QI[b + 1], QV[b + 1] = t, i, v
    PS[UNSORTED] = 0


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
def core_advance(CF, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, S, I, NEW, OUT, now):
    """EstimatorCore.advance(now) + Pipeline._advance: returns the number of steps computed; the last
    one's estimate goes to EST (and PS[EVER_VALID]) like `last_estimate`."""
    dt = CF[CF_DT]
    if PS[HAS_T0] == 0:
        if PS[QLEN] == PS[QPOS]:
            return 0
        if PS[UNSORTED]:
            _sort_pending(PS, QT, QI, QV)
        t = QT[PS[QPOS]]
        PF[T0] = t
        PS[HAS_T0] = 1
        PS[K] = 0
    if now != now:
        return 0
    t0 = PF[T0]
    if now < t0 + PS[K] * dt:
        return 0
    if PS[UNSORTED]:
        _sort_pending(PS, QT, QI, QV)
    settle = CF[CF_SETTLE]
    k_now = _k_last_at_or_before(t0, dt, now)
    n_pend = PS[QLEN]
    n_steps = 0
    last_zero = False           # the last step's estimate is the invalid zero one (_one, not fresh)
    last_k = 0
    last_t = 0.0
    while True:
        k = PS[K]
        t_k = t0 + k * dt
        if t_k > now:
            break
        pos = PS[QPOS]
        if pos < n_pend and QT[pos] <= t_k:
            # ---- a step with new samples
            n_new = 0
            while pos < n_pend and QT[pos] <= t_k:
                idx = QI[pos]
                MV[idx] = QV[pos]
                MS[idx] = QT[pos]
                MVAL[idx] = 1
                NEW[n_new] = idx
                n_new += 1
                pos += 1
            PS[C_SAMPLES] += pos - PS[QPOS]
            PS[QPOS] = pos
            t_fresh = _fresh_until(CF, REQ, MS, MVAL)
            PF[TF] = t_fresh
            PS[TF_VALID] = 1
            if PS[FRESH] == 1 and t_k <= t_fresh:
                imp_events(P, S, I, MV, MS, NEW, n_new, t_k)
                last_zero = False
            else:
                last_zero = _one(PS, PF, P, S, I, MV, MS, NEW, n_new, t_k, t_k <= t_fresh)
            last_k = k
            last_t = t_k
            n_steps += 1
            PS[K] = k + 1
            continue
        # ---- a stretch without samples: steps k .. k+n-1
        n = k_now - k + 1
        if pos < n_pend and t0 + (k + n - 1) * dt >= QT[pos]:
            n_s = _k_first_at_or_after(t0, dt, QT[pos]) - k
            if n_s < n:
                n = max(n_s, 1)
        if PS[TF_VALID] == 0:
            PF[TF] = _fresh_until(CF, REQ, MS, MVAL)
            PS[TF_VALID] = 1
        t_fresh = PF[TF]
        if t_k > t_fresh or PS[FRESH] == 0:
            last_zero = _one(PS, PF, P, S, I, MV, MS, NEW, 0, t_k, t_k <= t_fresh)
            last_k = k
            last_t = t_k
            n_steps += 1
            PS[K] = k + 1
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
        PS[K] = k + n
    PS[C_STEPS] = PS[K]
    PF[T_DONE] = t0 + (PS[K] - 1) * dt
    if n_steps == 0:
        return 0
    # ---- Pipeline._advance: the last estimate
    EST[E_HAS] = 1.0
    EST[E_STEP] = last_k
    EST[E_T] = last_t
    if last_zero:
        EST[E_TC] = EST[E_TC1] = EST[E_TC2] = EST[E_TO] = EST[E_TL] = 0.0
        EST[E_VALID] = 0.0
    else:
        imp_output(P, S, I, last_t, OUT)
        EST[E_TC] = OUT[0]
        EST[E_TC1] = OUT[1]
        EST[E_TC2] = OUT[2]
        EST[E_TO] = OUT[3]
        EST[E_TL] = OUT[4]
        ok = OUT[8] != 0.0 and last_t - PF[SETTLE_START] >= settle
        EST[E_VALID] = 1.0 if ok else 0.0
    PS[ST_STEPS] += n_steps
    if EST[E_VALID] != 0.0:
        PS[EVER_VALID] = 1
    return n_steps


@njit(inline=True)
def _one(PS, PF, P, S, I, MV, MS, NEW, n_new, t_k, fresh):
    """EstimatorCore._one; True when its estimate is the invalid zero one."""
    if not fresh:
        if PS[FRESH] == 1:
            imp_reset(P, S, I)
        PS[FRESH] = 0
        PS[HAS_SETTLE] = 0
        return True
    if PS[FRESH] == 0:
        PS[FRESH] = 1
        PS[HAS_SETTLE] = 1
        PF[SETTLE_START] = t_k
    if n_new > 0:
        imp_events(P, S, I, MV, MS, NEW, n_new, t_k)
    return False


# ============================================================================== RxChecker / InputStage
@njit(inline=True)
def _count(RC, m, kind, n):
    RC[m, kind] += n


@njit(inline=True)
def _silent_before(MI, MT, RL, RT, RC, m, t):
    """RxChecker._silent_before."""
    if RL[m, RL_TIMED_OUT] == 1:
        return True
    if MI[m, MI_HAS_TIMEOUT] == 1 and RL[m, RL_HAS_T] == 1 and t - RT[m] > MT[m]:
        RL[m, RL_TIMED_OUT] = 1
        _count(RC, m, R_TIMEOUT, 1)
        return True
    return False


@njit(inline=True)
def _alive(CI, MI, MT, RL, RT, RC, m, c, t):
    """RxChecker._alive: A_OK, A_SKIPPED (accepted) or the kind to reject with."""
    last = RL[m, RL_LAST_COUNTER]
    silent = RL[m, RL_TIMED_OUT] == 1 or (MI[m, MI_HAS_TIMEOUT] == 1 and t - RT[m] > MT[m]
                                           and _silent_before(MI, MT, RL, RT, RC, m, t))
    kind = A_OK
    if last >= 0:
        mod = MI[m, MI_MOD]
        delta = (c - last) % mod
        if delta == 0:
            RL[m, RL_SAME] += 1
            return R_STUCK if RL[m, RL_SAME] >= CI[C_STUCK_AFTER] else R_REPEATED
        if delta != 1 and not silent:
            if delta > MI[m, MI_MAX_DELTA]:
                RL[m, RL_LAST_COUNTER] = c
                RL[m, RL_SAME] = 1
                return R_SEQUENCE
            kind = A_SKIPPED
            _count(RC, m, R_SKIPPED, 1)
            _count(RC, m, R_LOST, delta - 1)
    RL[m, RL_LAST_COUNTER] = c
    RL[m, RL_SAME] = 1
    return kind


@njit(inline=True)
def rx_check(CI, MI, MT, RL, RT, RC, PS, m, t, dlc_ok, crc_ok, counter, n_range):
    """RxChecker.check_raw for a frame of checked message m: True = accepted."""
    PS[RX_FRAMES] += 1
    if not dlc_ok:
        _count(RC, m, R_DLC, 1)
        return False
    if MI[m, MI_CHECK_E2E] == 1:
        if not crc_ok:
            _count(RC, m, R_CRC, 1)
            return False
        kind = _alive(CI, MI, MT, RL, RT, RC, m, counter, t)
        if kind != A_OK and kind != A_SKIPPED:
            _count(RC, m, kind, 1)
            return False
    elif MI[m, MI_HAS_COUNTER] == 1:
        if counter < 0:
            if MI[m, MI_HAS_TIMEOUT] == 1 and RL[m, RL_HAS_T] == 1 and t - RT[m] > MT[m]:
                _silent_before(MI, MT, RL, RT, RC, m, t)
        else:
            kind = _alive(CI, MI, MT, RL, RT, RC, m, counter % MI[m, MI_MOD], t)
            if kind != A_OK and kind != A_SKIPPED:
                _count(RC, m, kind, 1)
                return False
    else:
        if MI[m, MI_HAS_TIMEOUT] == 1 and RL[m, RL_HAS_T] == 1 and t - RT[m] > MT[m]:
            _silent_before(MI, MT, RL, RT, RC, m, t)
    if n_range > 0:
        _count(RC, m, R_RANGE, n_range)
    RT[m] = t
    RL[m, RL_HAS_T] = 1
    RL[m, RL_TIMED_OUT] = 0
    PS[RX_OK] += 1
    RL[m, RL_OK] += 1
    RL[m, RL_STAGE_TIMED_OUT] = 0          # InputStage: _timed_out.discard(message)
    return True


@njit(inline=True)
def e2e_errors(RC):
    s = 0
    for m in range(RC.shape[0]):
        s += RC[m, R_DLC] + RC[m, R_CRC] + RC[m, R_REPEATED] + RC[m, R_SKIPPED] + RC[m, R_STUCK] \
            + RC[m, R_SEQUENCE]
    return s


# ============================================================================== Pipeline
@njit(inline=True)
def _emit(PS, EV, kind, t, v0, v1, v2, v3, v4, v5):
    """Pipeline._frame: the frame as an event (encoded afterwards), its alive counter."""
    n = PS[N_EV]
    c = PS[CNT0 + kind]
    PS[CNT0 + kind] = (c + 1) & 0x0F
    EV[n, EV_KIND] = kind
    EV[n, EV_T] = t
    EV[n, EV_COUNTER] = c
    EV[n, EV_V0] = v0
    EV[n, EV_V0 + 1] = v1
    EV[n, EV_V0 + 2] = v2
    EV[n, EV_V0 + 3] = v3
    EV[n, EV_V0 + 4] = v4
    EV[n, EV_V0 + 5] = v5
    PS[N_EV] = n + 1
    PS[ST_TX] += 1


@njit(inline=True)
def _est_valid(CI, PS, EST):
    return EST[E_VALID] != 0.0 and (PS[TMASK] & CI[C_REQUIRED_MASK]) == 0


@njit(inline=True)
def _fin(x):
    return x - x == 0.0


@njit(inline=True)
def estimate_frames(CI, PS, EST, EV, t, force):
    """Pipeline._estimate_frames."""
    if EST[E_HAS] == 0.0:
        return
    step = int(EST[E_STEP])
    if CI[C_EVERY_INPUT] == 1 and not force and PS[HAS_SENT] == 1 and step == PS[SENT_STEP]:
        return
    PS[HAS_SENT] = 1
    PS[SENT_STEP] = step
    PS[ST_ESTIMATES] += 1
    a, b, c, d, e = EST[E_TC], EST[E_TC1], EST[E_TC2], EST[E_TO], EST[E_TL]
    finite = _fin(a) and _fin(b) and _fin(c) and _fin(d) and _fin(e)
    valid = 1.0 if finite and _est_valid(CI, PS, EST) else 0.0
    if not finite:
        a = a if _fin(a) else 0.0
        b = b if _fin(b) else 0.0
        c = c if _fin(c) else 0.0
        d = d if _fin(d) else 0.0
        e = e if _fin(e) else 0.0
    s = float(step & 0xFF)
    _emit(PS, EV, EV_CLUTCH, t, valid, s, a, b, c, 0.0)
    _emit(PS, EV, EV_OUTPUT, t, valid, s, d, e, 0.0, 0.0)


@njit(inline=True)
def status_frame(CI, PS, RC, EV, t):
    """Pipeline._status_frame."""
    e2e = e2e_errors(RC)
    PS[E2E_AT_STATUS] = e2e
    _emit(PS, EV, EV_STATUS, t, float(PS[STATE]), float(CI[C_VARIANT]), float(PS[TMASK] & 0xFF),
          float(min(e2e, 65535)), float(CI[C_DBC_HASH]), float(CI[C_CAL_HASH]))


@njit(inline=True)
def update_state(CI, PS, RC, EST):
    """Pipeline._update_state."""
    if EST[E_HAS] == 0.0 or (PS[EVER_VALID] == 0 and PS[TMASK] == 0):
        PS[STATE] = STATE_INIT
    elif not _est_valid(CI, PS, EST):
        PS[STATE] = STATE_FAULT
    elif PS[TMASK] != 0 or e2e_errors(RC) != PS[E2E_AT_STATUS]:
        PS[STATE] = STATE_DEGRADED
    else:
        PS[STATE] = STATE_OK


@njit
def reset_observers(PS, PF, EST, MV, MS, MVAL, P, S, I):
    """Pipeline.reset_observers: a new core."""
    core_reset(PS, PF, MV, MS, MVAL, P, S, I)
    EST[:] = 0.0
    PS[EVER_VALID] = 0
    PS[HAS_SENT] = 0
    PS[ST_RESETS] += 1


@njit(inline=True)
def tick(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I, NEW,
         OUT, k):
    """Pipeline._tick(k)."""
    g_us = k * CI[C_PERIOD_US]
    g = g_us / 1e6
    if PS[SILENT] == 1:
        return
    # InputStage.timeouts + RxChecker.timed_out: the mask, and the messages that newly timed out
    # (bit 0 of RL_STAGE_TIMED_OUT: InputStage._timed_out before this call, bit 1: timed out now)
    mask = 0
    any_invalid = False
    for m in range(RL.shape[0]):
        timed = 0
        if RL[m, RL_HAS_T] == 0:
            timed = 1
        elif MI[m, MI_HAS_TIMEOUT] == 1 and g - RT[m] > MT[m]:
            if RL[m, RL_TIMED_OUT] == 0:
                RL[m, RL_TIMED_OUT] = 1
                _count(RC, m, R_TIMEOUT, 1)
            timed = 1
        if timed == 1:
            mask |= 1 << MI[m, MI_BIT]
            if RL[m, RL_STAGE_TIMED_OUT] == 0 and MI[m, MI_NMEAS] > 0:
                any_invalid = True
        RL[m, RL_STAGE_TIMED_OUT] |= timed << 1
    PS[TMASK] = mask
    if any_invalid:     # steps up to the last event see the samples as valid, then invalidate
        core_advance(CF, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, S, I, NEW, OUT, PS[LAST_US] / 1e6)
    for m in range(RL.shape[0]):
        st = RL[m, RL_STAGE_TIMED_OUT]
        timed = st >> 1
        if timed == 1 and st & 1 == 0:
            for j in range(MI[m, MI_NMEAS]):
                core_mark_invalid(PS, MVAL, MM[m, j])
        RL[m, RL_STAGE_TIMED_OUT] = timed
    if PS[HAS_LAST_INPUT] == 0 or g_us - PS[LAST_INPUT_US] >= CI[C_SILENCE_US]:
        PS[SILENT] = 1
        PS[STATE] = STATE_SILENT
        status_frame(CI, PS, RC, EV, g)
        return
    core_advance(CF, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, S, I, NEW, OUT, g)
    update_state(CI, PS, RC, EST)
    if CI[C_EVERY_INPUT] == 0:
        estimate_frames(CI, PS, EST, EV, g, False)
    elif mask != 0 and EST[E_HAS] != 0.0 and PS[HAS_SENT] == 1:
        estimate_frames(CI, PS, EST, EV, g, True)
    if k % CI[C_STATUS_EVERY] == 0:
        status_frame(CI, PS, RC, EV, g)


@njit(inline=True)
def _room(CI, PS, EV, QT, until_us):
    """Would the ticks up to until_us + one frame fit the event buffer and the sample queue?"""
    per = CI[C_PERIOD_US]
    n_ticks = 0
    if PS[HAS_LAST] == 1 and PS[SILENT] == 0:
        n_ticks = until_us // per - PS[NEXT_K] + 1
        cap = CI[C_SILENCE_US] // per + 2
        if n_ticks > cap:
            n_ticks = cap
        if n_ticks < 0:
            n_ticks = 0
    need = 3 * n_ticks + 3
    if PS[N_EV] + need > EV.shape[0]:
        return 1
    if PS[QLEN] + N_MEAS + 1 > QT.shape[0]:
        return 2
    return 0


@njit(inline=True)
def _compact_queue(PS, QT, QI, QV):
    pos, n = PS[QPOS], PS[QLEN]
    if pos == 0:
        return
    for j in range(pos, n):
        QT[j - pos] = QT[j]
        QI[j - pos] = QI[j]
        QV[j - pos] = QV[j]
    PS[QLEN] = n - pos
    PS[QPOS] = 0


@njit(inline=True)
def run_grid(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I, NEW,
             OUT, until_us):
    """Pipeline._run_grid."""
    per = CI[C_PERIOD_US]
    while PS[NEXT_K] * per <= until_us:
        k = PS[NEXT_K]
        PS[NEXT_K] = k + 1
        tick(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I, NEW,
             OUT, k)
        PS[LAST_US] = k * per


@njit
def run_frames(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I,
               NEW, OUT, f_kind, f_msg, f_tus, f_dlc_ok, f_crc_ok, f_counter, f_present, f_value, f_invalid,
               f_nrange, f_accepted, start):
    """Pipeline.on_frame for frames start.. ; returns the index of the first frame not processed
    (== len when done; less when a buffer needs flushing / growing: PS[N_EV] full or queue full)."""
    n = f_kind.shape[0]
    per = CI[C_PERIOD_US]
    for i in range(start, n):
        # buffers: flush events / grow the queue before a frame that could overflow them
        tu = f_tus[i]
        if PS[QPOS] > 0 and PS[QLEN] + N_MEAS + 1 > QT.shape[0]:
            _compact_queue(PS, QT, QI, QV)
        if _room(CI, PS, EV, QT, tu) != 0:
            return i
        PS[ST_RX] += 1
        kind = f_kind[i]
        if kind == 1:
            PS[ST_OWN] += 1
            continue
        t_us = tu
        if PS[HAS_LAST] == 1:
            last = PS[LAST_US]
            if t_us < last:
                PS[ST_LATE] += 1
                t_us = last
            if PS[NEXT_K] * per <= t_us:
                run_grid(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV,
                         S, I, NEW, OUT, t_us)
            PS[LAST_US] = t_us
        t = t_us / 1e6
        if kind == 0:
            PS[ST_IGNORED] += 1
            continue
        m = f_msg[i]
        if not rx_check(CI, MI, MT, RL, RT, RC, PS, m, t, f_dlc_ok[i], f_crc_ok[i], f_counter[i], f_nrange[i]):
            PS[ST_REJECTED] += 1
            continue
        f_accepted[i] = 1
        PS[ST_INPUT] += 1
        if PS[HAS_LAST] == 0:
            PS[HAS_LAST] = 1
            PS[LAST_US] = t_us
            PS[NEXT_K] = t_us // per + 1
        PS[HAS_LAST_INPUT] = 1
        PS[LAST_INPUT_US] = t_us
        if PS[SILENT] == 1:
            PS[SILENT] = 0
            PS[ST_RESUMES] += 1
            reset_observers(PS, PF, EST, MV, MS, MVAL, P, S, I)
        pres = f_present[i]
        for j in range(MI[m, MI_NORDER]):
            idx = MO[m, j]
            if (pres >> idx) & 1:
                core_update(PS, PF, QT, QI, QV, idx, t, f_value[i, idx])
        inv = f_invalid[i]
        if inv != 0:
            for idx in range(N_MEAS):
                if (inv >> idx) & 1:
                    core_advance(CF, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, S, I, NEW, OUT, t)
                    core_mark_invalid(PS, MVAL, idx)
        if CI[C_EVERY_INPUT] == 1:
            if core_advance(CF, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, S, I, NEW, OUT, t) > 0:
                update_state(CI, PS, RC, EST)
                estimate_frames(CI, PS, EST, EV, t, False)
    return n


@njit
def run_tick(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I, NEW,
             OUT, now_us):
    """Pipeline.on_tick(now) (now_us = round(now * 1e6)); returns False when the event buffer must be
    flushed first (nothing done then)."""
    if PS[HAS_LAST] == 0:
        return True
    if _room(CI, PS, EV, QT, now_us) == 1:
        return False
    run_grid(CI, CF, MI, MT, MM, MO, REQ, P, PS, PF, EST, MV, MS, MVAL, QT, QI, QV, RL, RT, RC, EV, S, I, NEW,
             OUT, now_us)
    return True
