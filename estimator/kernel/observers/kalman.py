"""Kalman baseline (variant ``kalman``): an extended Kalman filter with random-walk torque states.

What a driveline engineer would pick instead of the paper's UIO + SMO: one filter over the *same*
measurements and structural inputs the ``improved`` variant gets (gear state, ECU engine torque,
converter map, road-load model, "a released clutch carries nothing"), with its noise covariances
fitted on training scenarios by ``tools/tune_kalman.py`` (``estimator/data/kalman_tuning.toml``, read with
the calibration: ``estimator.calibration.load_kalman_tuning``; the observer gets the numbers).

State (11), SI, signs of docs/conventions.md::

    x = [omega_e, omega_t, omega_o, omega_w, theta, T_c1, T_c2, d_L, d_p, b_w, g_a]

Process model (continuous time, linear for a frozen gear state; discretised exactly per step by the
matrix exponential, process noise by Van Loan's method):

- eq. (1)  ``J_e dω_e/dt = T_e,ecu − (T_p,map + d_p)``, with the converter map pump torque
  ``T_p,map = C(SR)·n_e²`` (eq. 8, capacity form) and ``d_p`` a random-walk correction of it. The
  ECU torque is biased and lagged, so ``d_p`` mixes that bias with the map error; its noise is tuned.
- eq. (2)  ``J_t dω_t/dt = TR(SR)·(T_p,map + d_p) − T_c1 − T_c2`` (eq. 8: ``T_t = TR·T_p``).
- eq. (5)  ``J_o(g) dω_o/dt = i_f·(i_1·T_c1 + i_2·T_c2) − T_o`` with ``i_k`` the ratio of the gear
  engaged on input shaft k (bus ``GearActual``/``GearTarget``) and the gear-dependent ``J_o``.
  Eq. (5) as printed drops the input shafts of eqs. (3)–(4); with rigid gear paths (the compliance of
  eqs. 9–10, which also mix angle and speed, is left to the process noise) they reflect into
  ``J_o(g) = J_o + J_s1·(i_1·i_f)² + J_s2·(i_2·i_f)²``, the consistent form used here.
- eq. (6)  ``J_v dω_w/dt = T_o − T_L``, ``J_v = J_w + m_v r_w²``, ``T_L = T_L,model(v) + d_L`` with
  eq. (7) on a flat road (linearised around the current estimate) and ``d_L`` a random walk (grade,
  brakes: its noise is raised while ``p_brake`` > 0).
- eq. (11) ``T_o = k_o·θ + b_o·(ω_o − ω_w)``, ``dθ/dt = ω_o − ω_w`` (θ = θ_o − θ_w, the shaft twist;
  the paper's eq. (23) is the time derivative of this, which the state form keeps consistent).
- ``T_c1, T_c2`` random walks, noise ``q_Tc`` in steady driving and ``q_Tc_shift`` while the bus
  says a shift is on (``GearTarget ≠ GearActual``).
- ``b_w`` the wheel-speed scale bias (ABS tyre radius vs ``r_w``), a slow random walk.
- ``g_a`` the accelerometer offset (g·sin(grade) + sensor bias), a slow random walk.

Measurements (sequential scalar updates at the step a sample arrives):
``omega_e``, ``omega_t``, ``omega_o = omega_out / i_f``, ``omega_s1/2 = i_k·i_f·ω_o`` of a shaft
whose gear is engaged, ``omega_w,meas = ω_w·(1 + b_w)`` (mean of the
driven axle's ``v_w_*`` / r_w; the only nonlinear row, linearised = the "extended" part),
``a_x = r_w·dω_w/dt + g_a`` (dω_w/dt from eq. 6, linear in the state) and, outside
shifts, the pseudo-measurement ``T_ck = 0`` of the released clutch.

Input gaps (issue 11.2: held, not reset; valid again <= 100 ms after the return): a Kalman filter with
intermittent measurements. Every step predicts, x̂⁻ = Φ x̂ + Γ u and P⁻ = Φ P Φᵀ + Q_d, whether a sample came
or not, so over a gap P grows by the model's own process noise and nothing else has to be added. Two
things make the coasting honest: the converter map is evaluated at the filter's own speed estimate once
a speed's samples stop (the held value froze the speed ratio and drove the turbine estimate off), and
the first innovations of the returned input, ν²/s against the grown P⁻, are the test of it (Consistency):
each within the entry threshold and the consistency from before the gap is resumed; one outside and the
estimate has to show consistency afresh. Φ leaves out the converter's ∂T_t/∂ω_t (the map's torque
falls as the turbine catches up: a stabilising feedback), so P grows somewhat faster over a gap than
the linearised model would: the gate errs towards "not consistent".
"""
from __future__ import annotations

import math
from dataclasses import fields
from typing import TYPE_CHECKING

import numpy as np

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import (A_X, GEAR_ACTUAL, GEAR_TARGET, OMEGA_E, OMEGA_OUT, OMEGA_S1,
                                           OMEGA_S2, OMEGA_T, P_BRAKE, T_E_ECU, V_W_FL, V_W_FR, V_W_RL, V_W_RR)
from estimator.kalman_tuning import KalmanTuning, tuning_from_dict   # plain data: no numpy to read it
from estimator.kernel.observers.base import Measurements, Observer
from estimator.kernel.observers.turbine import ConverterMap

if TYPE_CHECKING:  # pragma: no cover
    from estimator.calibration import Calibration

__all__ = ["KalmanTuning", "KalmanObserver", "Consistency", "tuning_from_dict", "expm", "discretize",
           "kf_update", "STATE_NAMES"]

G = 9.81
STATE_NAMES = ("omega_e", "omega_t", "omega_o", "omega_w", "theta", "T_c1", "T_c2", "d_L", "d_p", "b_w",
               "g_a")
IE, IT, IO, IW, ITH, IC1, IC2, IL, IP, IB, IG = range(11)
#: validity from the filter's own consistency, not its covariance (which stays at a few N m through a
#: 300 ms turbine gap while T_c is 80 % off: the model's own noise assumptions cannot see that): the
#: normalised innovation squares nu^2/s of the engine/turbine speeds (T_c and the split) and of the
#: output/wheel speeds (T_o), low-passed with NIS_GAIN per sample, starting at NIS_START (consistency not
#: shown yet); valid below NIS_ON_*, invalid again above NIS_OFF_* (a consistent filter gives ~1)
NIS_GAIN = 0.1
NIS_START = 100.0
NIS_ON_C, NIS_OFF_C = 30.0, 300.0
NIS_ON_O, NIS_OFF_O = 10.0, 20.0
#: after an input gap, this many samples of each input that was overdue are checked one by one against
#: the entry threshold (Consistency.hold)
N_BACK = 2
NX = 11
#: the states of the output side (shaft, wheels, load, wheel-scale bias, accelerometer offset)
OUT_SIDE = [IO, IW, ITH, IL, IB, IG]


# --------------------------------------------------------------------------------------------------
# linear-algebra helpers (pure numpy)
def expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-12 Taylor series (double precision
    for ||A|| <= 0.5 after scaling; the filter's A·dt is far smaller)."""
    A = np.asarray(A, dtype=float)
    nrm = np.linalg.norm(A, np.inf)
    s = max(0, int(math.ceil(math.log2(nrm / 0.5)))) if nrm > 0.5 else 0
    As = A / (2.0 ** s)
    E = np.eye(A.shape[0])
    term = np.eye(A.shape[0])
    for k in range(1, 13):
        term = term @ As / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def discretize(A: np.ndarray, B: np.ndarray, Qc: np.ndarray, dt: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: Φ = e^{A dt}, Γ = ∫ e^{Aτ} dτ B, Q_d = ∫ e^{Aτ} Q_c e^{Aᵀτ} dτ
    (Van Loan 1978)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    EM = expm(M * dt)
    Phi = EM[:n, :n]
    Gam = EM[:n, n:]
    V = np.zeros((2 * n, 2 * n))
    V[:n, :n] = -A
    V[:n, n:] = Qc
    V[n:, n:] = A.T
    EV = expm(V * dt)
    Phi_T = EV[n:, n:]
    Qd = Phi_T.T @ EV[:n, n:]
    Qd = 0.5 * (Qd + Qd.T)
    return Phi, Gam, Qd


def kf_update(x: np.ndarray, P: np.ndarray, z: float, h: np.ndarray | int, r: float,
              z_hat: float | None = None) -> tuple[float, float]:
    """Scalar measurement update of (x, P) in place. ``h`` is a row vector or, for a measurement of
    one state, its index. Returns (innovation, innovation variance).

    Covariance form P ← P − k (P h)ᵀ, which is symmetric by construction (k = P h / s); the filter
    re-symmetrises after each prediction.
    """
    if isinstance(h, (int, np.integer)):
        Ph = P[:, h].copy()
        s = float(Ph[h]) + r
        nu = z - (float(x[h]) if z_hat is None else z_hat)
    else:
        Ph = P @ h
        s = float(h @ Ph) + r
        nu = z - (float(h @ x) if z_hat is None else z_hat)
    k = Ph / s
    x += k * nu
    P -= np.outer(k, Ph)
    return nu, s


# --------------------------------------------------------------------------------------------------
class Consistency:
    """Validity from the filter's own consistency, held through an input gap (one per output side).

    ``nis``: the normalised innovation squares ν²/s of the side's measurements, low-passed with NIS_GAIN
    per sample; ``cons``: inside the band (valid below ``on``, invalid again above ``off``).

    An input gap (``hold`` with an input overdue) is a Kalman filter with intermittent measurements: no
    correction, the prediction goes on and P grows by the model's process noise over the gap (the prediction
    step runs every step), so the first innovation of a returned input, ν = z − h x̂⁻, with s = h P⁻ hᵀ + r
    of that grown P⁻, is itself the test of the coasting: if the state drifted further than P claims, ν²/s is
    large. The gap's own statistic is no evidence either way (the missing input gave none), so:

    - while an input is overdue: not claimed (``cons`` False); the hysteresis state from before the gap
      is kept aside;
    - after its return, the first N_BACK samples of each overdue input are checked one by one: each ν²/s
      must be below ``on`` (a 5.5 σ gate for the clutch side) against the grown P;
    - all passed: the state from before the gap is resumed (the filter coasted within its claimed
      uncertainty: its statistic is as it would have been without the gap); one failed: the statistic is
      raised to at least that sample's ν²/s, the hysteresis is off, and it has to come below ``on`` again,
      as at the start (a gap that threw the estimate off is never resumed as valid).
    """

    def __init__(self, on: float, off: float):
        self.on, self.off = on, off
        self.reset()

    def reset(self) -> None:
        self.nis = NIS_START
        self.cons = self.cons_pre = self.gap = self.failed = False
        self.left0 = self.left1 = 0

    def add(self, p: float, which: int) -> None:
        """One normalised innovation square ``p`` of input ``which`` (0/1) of this side."""
        self.nis += NIS_GAIN * (p - self.nis)
        if self.seen(which) and p >= self.on:
            self.failed = True
            self.nis = max(self.nis, p)

    def seen(self, which: int) -> bool:
        """A sample of input ``which`` arrived (counted or not): True if it is one to check after a gap."""
        if which == 0 and self.left0 > 0:
            self.left0 -= 1
            return True
        if which == 1 and self.left1 > 0:
            self.left1 -= 1
            return True
        return False

    def hold(self, late0: bool, late1: bool) -> bool:
        """After this step's updates: inputs 0/1 overdue or not. Returns the side's consistency (valid)."""
        if late0 or late1:
            if not self.gap:
                self.gap = True
                self.cons_pre = self.cons
                self.failed = False
            if late0:
                self.left0 = N_BACK
            if late1:
                self.left1 = N_BACK
            return False
        if self.gap:
            if self.left0 > 0 or self.left1 > 0:
                return False            # back, not checked yet
            self.gap = False
            if self.failed:
                self.cons = False
                self.nis = max(self.nis, self.on)
            else:
                self.cons = self.cons_pre
        self.cons = self.nis < (self.off if self.cons else self.on)
        return self.cons


# --------------------------------------------------------------------------------------------------
class KalmanObserver(Observer):
    """The tuned EKF baseline behind the observer interface (estimator/kernel/observers/base.py)."""

    variant = "kalman"

    def __init__(self, cal: "Calibration", dt: float, tuning: KalmanTuning | None = None):
        Observer.__init__(self)
        self.required = (OMEGA_E, OMEGA_T, OMEGA_OUT, GEAR_ACTUAL, GEAR_TARGET)
        self.settle_time = 0.5      # its designed start-up (states beyond the speeds converge); then the innovations
        self.cal = cal
        self.dt = float(dt)
        if tuning is None:
            # plain numbers: the packaged tuning file as the calibration loading read it
            # (estimator.calibration: Calibration.kalman_tuning), the calibration's own [kalman] over it
            packaged = getattr(cal, "kalman_tuning", None)
            tuning = tuning_from_dict(packaged, where="packaged") if packaged else KalmanTuning()
            table = getattr(cal, "extra", {}).get("kalman")
            if table:  # a calibration file may carry its own [kalman] table over the packaged tuning
                from estimator.calibration import CalibrationError

                if not isinstance(table, dict):
                    raise CalibrationError("calibration [kalman]: must be a table")
                try:
                    tuning = tuning_from_dict(table, where="calibration [kalman]", base=tuning)
                except ValueError as exc:
                    raise CalibrationError(str(exc).replace("kalman tuning ", "", 1)) from None
        self.tuning = tuning
        self._nz = {f.name[4:]: 10.0 ** getattr(self.tuning, f.name) for f in fields(KalmanTuning)}
        d = cal.driveline
        ve = cal.vehicle
        self.ratios = [float(r) for r in d.gear_ratios]
        self.i_f = float(d.i_f)
        self.J_e, self.J_t = float(d.J_e), float(d.J_t)
        self.J_v = float(cal.J_v)
        self.k_o, self.b_o, self.r_w = float(d.k_o), float(d.b_o), float(d.r_w)
        self.m_v = float(ve.m_v)
        self.c_roll = float(ve.K_rr) * self.m_v * G * self.r_w          # N m
        self.c_aero = 0.5 * float(ve.rho_air) * float(ve.C_d) * float(ve.A_f) * self.r_w ** 3  # N m/(rad/s)²
        self.wheels = (V_W_FL, V_W_FR) if ve.driven_axle == "front" else (V_W_RL, V_W_RR)
        self.conv = ConverterMap(cal)
        self.pin_dp = False         # configure()
        self._cache: dict[tuple, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.reset()

    @classmethod
    def from_calibration(cls, cal: "Calibration", dt: float, tuning: KalmanTuning | None = None
                         ) -> "KalmanObserver":
        return cls(cal, dt, tuning)

    def configure(self, bus, has_out: bool, has_gears: bool) -> None:
        """What the bus carries; without the output side and without ECU torque, d_p is held at 0."""
        Observer.configure(self, bus, has_out, has_gears)
        self.pin_dp = not has_out and T_E_ECU not in bus.available

    # ---- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        self.x = np.zeros(NX)
        self.P = np.eye(NX)
        self.P_out = None           # the output side's prior covariance (held there without that side)
        self.initialised = False
        self.innovations: dict[str, list[float]] = {}   # normalised innovations (diagnostics/tests)
        self.con_c = Consistency(NIS_ON_C, NIS_OFF_C)    # engine/turbine speeds: T_c and the split
        self.con_o = Consistency(NIS_ON_O, NIS_OFF_O)    # output/wheel speeds: T_o
        self.record_innovations = False
        self.clear_output()

    # ---- model pieces ----------------------------------------------------------------------------
    def converter(self, omega_e: float, omega_t: float) -> tuple[float, float, float]:
        """(T_p,map, TR, SR) from the calibrated curves (eq. 8, estimator.observers.turbine)."""
        cm = self.conv
        sr = cm.speed_ratio(omega_e, omega_t)
        return cm.pump_torque(omega_e, omega_t), cm.torque_ratio(sr), sr

    def gear_state(self, meas: Measurements) -> tuple[float, float, int, bool]:
        """(i_1, i_2, active clutch 0/1/2, shifting) from GearActual/GearTarget."""
        n = len(self.ratios)
        v_a = meas.value[GEAR_ACTUAL]
        v_t = meas.value[GEAR_TARGET]
        ga = int(v_a) if math.isfinite(v_a) else 0
        gt = int(v_t) if math.isfinite(v_t) else ga
        ok_a = 1 <= ga <= n
        ok_t = 1 <= gt <= n
        i = [0.0, 0.0]
        if ok_a:
            i[(ga + 1) % 2] = self.ratios[ga - 1]          # odd -> shaft 1 (index 0)
        if ok_t and gt != ga:
            i[(gt + 1) % 2] = self.ratios[gt - 1]
        shifting = ok_a and ok_t and gt != ga
        active = (1 if ga % 2 else 2) if ok_a else 0
        return i[0], i[1], active, shifting

    def _J_o(self, i1: float, i2: float) -> float:
        d = self.cal.driveline
        return float(d.J_o) + float(d.J_s1) * (i1 * self.i_f) ** 2 + float(d.J_s2) * (i2 * self.i_f) ** 2

    def _system(self, i1: float, i2: float, tr: float, shifting: bool, braking: bool, dl_dw: float):
        # quantised so the cache holds exactly what a fresh computation gives (determinism across reset)
        tr = round(float(tr), 3)
        dl_dw = round(float(dl_dw), 1)
        key = (i1, i2, tr, shifting, braking, dl_dw)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        J_o = self._J_o(i1, i2)
        A = np.zeros((NX, NX))
        B = np.zeros((NX, 3))      # inputs u = [T_e_ecu - T_p,map, TR*T_p,map, T_L,model offset]
        ko, bo = self.k_o, self.b_o
        # eq. (1)
        A[IE, IP] = -1.0 / self.J_e
        B[IE, 0] = 1.0 / self.J_e
        # eq. (2) with eq. (8)
        A[IT, IC1] = A[IT, IC2] = -1.0 / self.J_t
        A[IT, IP] = tr / self.J_t
        B[IT, 1] = 1.0 / self.J_t
        # eq. (5), T_o from eq. (11)
        A[IO, IC1] = self.i_f * i1 / J_o
        A[IO, IC2] = self.i_f * i2 / J_o
        A[IO, ITH] = -ko / J_o
        A[IO, IO] = -bo / J_o
        A[IO, IW] = bo / J_o
        # eq. (6): T_L = T_L,model(ω_w) + d_L, linearised: T_L ≈ u2 + dl_dw·ω_w
        A[IW, ITH] = ko / self.J_v
        A[IW, IO] = bo / self.J_v
        A[IW, IW] = -(bo + dl_dw) / self.J_v
        A[IW, IL] = -1.0 / self.J_v
        B[IW, 2] = -1.0 / self.J_v
        # twist
        A[ITH, IO] = 1.0
        A[ITH, IW] = -1.0
        tu = self.tuning
        Qc = np.zeros((NX, NX))
        qw = tu.q("q_w")
        Qc[IE, IE] = qw / self.J_e ** 2
        Qc[IT, IT] = qw / self.J_t ** 2
        Qc[IO, IO] = qw / J_o ** 2
        Qc[IW, IW] = qw / self.J_v ** 2
        qc = tu.q("q_Tc_shift") if shifting else tu.q("q_Tc")
        Qc[IC1, IC1] = Qc[IC2, IC2] = qc
        Qc[IL, IL] = tu.q("q_L_brake") if braking else tu.q("q_L")
        Qc[IP, IP] = tu.q("q_p")
        Qc[IB, IB] = tu.q("q_b")
        Qc[IG, IG] = tu.q("q_g")
        out = discretize(A, B, Qc, self.dt)
        if len(self._cache) > 4096:
            self._cache.clear()
        self._cache[key] = out
        return out

    def _wheel_speed(self, meas: Measurements) -> float | None:
        vals = [meas.value[n] for n in self.wheels if meas.valid[n]]
        vals = [v for v in vals if math.isfinite(v)]
        if not vals:
            return None
        return sum(vals) / len(vals) / self.r_w

    # ---- init ------------------------------------------------------------------------------------
    def _init(self, meas: Measurements) -> bool:
        v = meas.value
        for n in (OMEGA_E, OMEGA_T, OMEGA_OUT):
            if (n != OMEGA_OUT or self.has_out) and not (meas.valid[n] and math.isfinite(v[n])):
                return False
        ww = self._wheel_speed(meas) if self.has_out else 0.0
        w_o = v[OMEGA_OUT] / self.i_f if self.has_out else 0.0
        ww = w_o if ww is None else ww
        i1, i2, active, shifting = self.gear_state(meas)
        T_p, tr, _ = self.converter(v[OMEGA_E], v[OMEGA_T])
        T_c = tr * T_p
        T_L = self.c_roll + self.c_aero * ww * ww
        ia = i1 if active == 1 else (i2 if active == 2 else 0.0)
        T_o = T_c * ia * self.i_f if ia and self.has_out else 0.0
        x = self.x
        x[:] = 0.0
        x[IE], x[IT], x[IO], x[IW] = v[OMEGA_E], v[OMEGA_T], w_o, ww
        x[ITH] = T_o / self.k_o
        if active == 1:
            x[IC1] = T_c
        elif active == 2:
            x[IC2] = T_c
        # d_L from eq. (6): T_L = T_o - J_v·dω_w/dt with the accelerometer's dv/dt when there is one
        # (its offset unknown yet), else equilibrium
        a_x = v[A_X]
        acc = a_x if (meas.valid[A_X] and math.isfinite(a_x) and self.has_out) else 0.0
        x[IL] = T_o - self.J_v * acc / self.r_w - T_L if self.has_out else 0.0
        sd = np.array([1.0, 1.0, 0.5, 0.5, 0.2 * max(abs(T_o), 200.0) / self.k_o,
                       150.0, 150.0, 500.0, 30.0, 0.02, 0.5])
        self.P = np.diag(sd * sd)
        self.P_out = self.P[np.ix_(OUT_SIDE, OUT_SIDE)].copy()
        self.initialised = True
        return True

    # ---- one step --------------------------------------------------------------------------------
    def step(self, meas: Measurements, dt: float) -> None:
        if not self.initialised and not self._init(meas):
            self.T_c = self.T_c1 = self.T_c2 = self.T_o = self.T_L = math.nan
            self.omega_t_hat = self.omega_o_hat = self.omega_w_hat = math.nan
            self.ok = False
            return
        v = meas.value
        x, P = self.x, self.P
        nz = self._nz
        i1, i2, active, shifting = self.gear_state(meas)
        out = self.has_out
        # without the output side the clutches are decoupled from the (unmeasured) output states: the
        # model's A, Phi and P are block-diagonal, so those states cannot move T_c; held at their prior
        i1_m, i2_m = (i1, i2) if out else (0.0, 0.0)
        # the converter map (eq. 8) at the measured speeds; a speed that is overdue (Measurements.late, the
        # gap test of the validity below) at the filter's own estimate instead, so that through a gap the
        # prediction is the model's, f(x̂) (the EKF's propagation), not that of a held value: with the held
        # turbine speed the speed ratio froze while the engine sped up, the map's pump torque ran off, and
        # the estimate of omega_t drifted 250 rad/s in 100 ms (T_c 38 % off after the return). (At 1.5
        # usual intervals instead of 3 the recovery is the same, but jittered stamps (fleet, sigma ~10 ms)
        # then switch the map's input back and forth: 2 more confidently-wrong intervals on the reduced fleet)
        late_e = meas.late(OMEGA_E)     # (this step's: the validity below uses the same two)
        late_t = meas.late(OMEGA_T)
        we = v[OMEGA_E] if math.isfinite(v[OMEGA_E]) and not late_e else x[IE]
        wt = v[OMEGA_T] if math.isfinite(v[OMEGA_T]) and not late_t else x[IT]
        T_p, tr, _ = self.converter(we, wt)
        T_e = v[T_E_ECU]
        has_te = meas.valid[T_E_ECU] and math.isfinite(T_e)
        if not has_te:
            T_e = T_p + x[IP]           # no ECU torque: the engine equation carries no information
        braking = meas.valid[P_BRAKE] and math.isfinite(v[P_BRAKE]) and v[P_BRAKE] > 1e4
        # eq. (7) linearised at the current wheel-speed estimate: T_L ≈ c_roll + c_aero ω² ≈ u2 + 2c ω̂ ω
        ww0 = max(float(x[IW]), 0.0)
        dl_dw = 2.0 * self.c_aero * ww0
        u = np.array([T_e - T_p, tr * T_p, self.c_roll - self.c_aero * ww0 * ww0])
        Phi, Gam, Qd = self._system(i1_m, i2_m, tr, shifting, braking, dl_dw)
        if Gam.shape[1] != u.size:  # pragma: no cover - programming error guard
            raise RuntimeError("kalman: input size mismatch")
        x[:] = Phi @ x + Gam @ u
        P[:] = Phi @ P @ Phi.T + Qd
        P[:] = 0.5 * (P + P.T)
        if not out:
            x[OUT_SIDE] = 0.0
            P[np.ix_(OUT_SIDE, OUT_SIDE)] = self.P_out
        if self.pin_dp:
            # no ECU torque and no output side: the map correction d_p and T_c enter eq. (2) only as
            # TR d_p - T_c (not separable): d_p held at 0, the converter map taken as it is (as the UIO does)
            x[IP] = 0.0
            P[IP, :] = 0.0
            P[:, IP] = 0.0

        rec = self.record_innovations
        for name, mi, idx, r in (("omega_e", OMEGA_E, IE, nz["r_e"]), ("omega_t", OMEGA_T, IT, nz["r_t"])):
            if meas.is_new[mi] and math.isfinite(v[mi]):
                nu, s = kf_update(x, P, v[mi], idx, r)
                # the engine speed's innovation is evidence about T_c only through eq. (1) with the ECU
                # torque; without it (a bus that has none, a step where it is invalid) eq. (1) predicts
                # a constant speed and its innovation is the engine's whole acceleration (15-45 sigma on
                # the Hyundai C-CAN), which says nothing about T_c: not counted
                if mi == OMEGA_T or has_te:
                    self.con_c.add(float(nu * nu / s), 0 if mi == OMEGA_E else 1)
                else:
                    self.con_c.seen(0)
                if rec:
                    self.innovations.setdefault(name, []).append(nu / math.sqrt(s))
        if out and meas.is_new[OMEGA_OUT] and math.isfinite(v[OMEGA_OUT]):
            nu, s = kf_update(x, P, v[OMEGA_OUT] / self.i_f, IO, nz["r_o"])
            self.con_o.add(float(nu * nu / s), 0)
            if rec:
                self.innovations.setdefault("omega_o", []).append(nu / math.sqrt(s))
        # input-shaft speeds: a shaft whose gear is engaged turns at i_k·i_f·ω_o (rigid path; the path
        # compliance of eqs. 9-10 is left to the noise). Its gear is GearActual's or, in a shift,
        # GearTarget's; a shaft without a known engaged gear is not used.
        for name, mi, ik in (("omega_s1", OMEGA_S1, i1), ("omega_s2", OMEGA_S2, i2)):
            if out and ik > 0.0 and meas.is_new[mi] and math.isfinite(v[mi]):
                h = np.zeros(NX)
                h[IO] = ik * self.i_f
                nu, s = kf_update(x, P, v[mi], h, nz["r_s"])
                if rec:
                    self.innovations.setdefault(name, []).append(nu / math.sqrt(s))
        if out and (meas.is_new[self.wheels[0]] or meas.is_new[self.wheels[1]]):
            z = self._wheel_speed(meas)
            if z is not None:
                h = np.zeros(NX)
                h[IW] = 1.0 + x[IB]
                h[IB] = x[IW]
                nu, s = kf_update(x, P, z, h, nz["r_w"], z_hat=x[IW] * (1.0 + x[IB]))
                self.con_o.add(float(nu * nu / s), 1)
                if rec:
                    self.innovations.setdefault("omega_w", []).append(nu / math.sqrt(s))
        if out and meas.is_new[A_X] and meas.valid[A_X] and math.isfinite(v[A_X]):
            # accelerometer: a_x = r_w·dω_w/dt + g_a with dω_w/dt from eq. (6) (linear in the state);
            # g_a takes grade and sensor offset, so neither leaks into T_L
            k = self.r_w / self.J_v
            h = np.zeros(NX)
            h[ITH] = k * self.k_o
            h[IO] = k * self.b_o
            h[IW] = -k * (self.b_o + dl_dw)
            h[IL] = -k
            h[IG] = 1.0
            nu, s = kf_update(x, P, v[A_X], h, nz["r_a"], z_hat=float(h @ x) - k * u[2])
            if rec:
                self.innovations.setdefault("a_x", []).append(nu / math.sqrt(s))
        if not shifting and active in (1, 2):
            # structural knowledge: outside a shift the clutch of the other shaft is released
            kf_update(x, P, 0.0, IC2 if active == 1 else IC1, nz["r_open"])
        elif active == 0 and self.has_gears:
            for idx in (IC1, IC2):
                kf_update(x, P, 0.0, idx, nz["r_open"])

        T_o = self.k_o * x[ITH] + self.b_o * (x[IO] - x[IW])
        T_L = self.c_roll + self.c_aero * x[IW] * x[IW] + x[IL]
        self.ok = math.isfinite(float(x.sum())) and (active != 0 or not self.has_gears)
        # an input overdue (Measurements.late: as the pipeline's input timeouts) is a gap: the estimate is
        # not claimed, and once the input is back its first innovations, against the covariance grown over
        # the gap, decide whether the state before the gap is resumed (Consistency). The hysteresis must not
        # simply carry over: on the Hyundai C-CAN the first turbine sample after a 150 ms gap threw T_c
        # 350 N m off, and was flagged valid with the hysteresis still on from before the gap
        late_c = late_t or late_e
        late_o = out and meas.late(OMEGA_OUT)
        cons_c = self.con_c.hold(late_e, late_t)
        cons_o = self.con_o.hold(late_o, False)
        # without the output side T_o is not estimated and T_c does not lean on it
        self.ok_o = out and cons_o and not late_o
        self.ok_c = cons_c and not late_c and (self.ok_o or not out)     # T_c1, T_c2: coupled to T_o
        self.T_c, self.T_c1, self.T_c2 = float(x[IC1] + x[IC2]), float(x[IC1]), float(x[IC2])
        self.T_o, self.T_L = float(T_o), float(T_L)
        self.omega_t_hat, self.omega_o_hat, self.omega_w_hat = float(x[IT]), float(x[IO]), float(x[IW])
