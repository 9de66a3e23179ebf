"""The ``paper`` variant: Han, Choi & Oh as printed where self-consistent.

Measurements: engine, turbine, output-shaft and driven-wheel speeds plus the gear state (to pick the
active pair of an N-speed DCT); no input-shaft speeds, no engine-torque signal, no accelerometer.
Every signal is held (zero-order hold) between bus samples and every observer corrects at each 1 ms step,
as a 1 ms Simulink observer fed by the bus would.

* T_t: converter map, eq. (8)                              -> turbine.ConverterMap
* T_c: UIO, eq. (14), poles by eq. (20) (consistent form)   -> uio.LumpedClutchUIO
* T_o: SMO, eq. (25) (deviations in smo.py)                 -> smo.OutputShaftSMO, T_in unknown
* T_L: eq. (7) with theta_road = 0 (the paper's flat road), v = r_w omega_w_hat
* T_c1, T_c2: eqs. (16)-(17) without J_o, over the active pair, at every step (also outside shifts,
  as the paper's 2-speed case does).

Validity (ok_c, ok_o): an observer whose inputs are overdue (Measurements.late) does not correct against
the held sample but coasts on its model (the UIO predicts with eq. 2, the SMO holds), and after such a gap
claims its output again only after its designed 2 % settling time 4/(zeta omega_n) of eqs. (20), (25):
74 ms for the UIO, 222 ms for the SMO at the packaged gains.
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members of the same values (_contract.pxd)
    from estimator.kernel.contract import GEAR_ACTUAL, GEAR_TARGET, OMEGA_E, OMEGA_OUT, OMEGA_T
from .base import Measurements, Observer
from .common import RoadLoad, wheel_indices
from .smo import OutputShaftSMO, design
if not cython.compiled:                # compiled: cimported C functions (paper.pxd)
    from .split import active_pair, split_pair
from .turbine import ConverterMap
from .uio import LumpedClutchUIO


class PaperObserver(Observer):
    variant = "paper"

    def __init__(self, cal, dt: float):
        Observer.__init__(self)
        d = cal.driveline
        self.i_f, self.r_w = d.i_f, d.r_w
        self.J_v = cal.J_v
        self.wheel_a, self.wheel_b = wheel_indices(cal)
        self.required = (OMEGA_E, OMEGA_T, OMEGA_OUT, self.wheel_a, self.wheel_b, GEAR_ACTUAL, GEAR_TARGET)
        self.settle_time = cal.validity.settle_time
        self.tc = ConverterMap(cal)
        self.uio = LumpedClutchUIO(d.J_t, cal.uio.omega_n, cal.uio.zeta)
        s = cal.smo
        self.smo = OutputShaftSMO(design(self.J_v, d.k_o, d.b_o, s.omega_n, s.zeta, s.delta_T, s.l1),
                                  self.J_v, d.k_o, d.b_o)
        self.load = RoadLoad(cal)
        self.ratios = [float(r) for r in d.gear_ratios]
        self.n_gears = len(self.ratios)
        self.settle_c = 4.0 / (cal.uio.zeta * cal.uio.omega_n)
        self.settle_o = 4.0 / (s.zeta * s.omega_n)
        self.reset()

    @classmethod
    def from_calibration(cls, cal, dt: float) -> "PaperObserver":
        return cls(cal, dt)

    def reset(self) -> None:
        self.uio.reset()
        self.smo.reset()
        self.t_ok_c = self.t_ok_o = 0.0     # time from which T_c / T_o are claimed (after a gap)
        self.late_c = self.late_o = False

    def step(self, meas: Measurements, dt: float) -> None:
        v = meas.value
        w_e, w_t = v[OMEGA_E], v[OMEGA_T]
        w_o = v[OMEGA_OUT] / self.i_f
        w_w = 0.5 * (v[self.wheel_a] + v[self.wheel_b]) / self.r_w
        out = self.has_out          # the bus carries the output side (else T_o, T_L, the split stay 0)
        if w_e != w_e or w_t != w_t or (out and (w_o != w_o or w_w != w_w)):   # nan: not all seen yet
            self.clear_output()
            return
        self.tc.turbine(w_e, w_t)
        T_t = self.tc.T_t
        uio, smo = self.uio, self.smo
        if not uio.initialised:
            uio.init(w_t, T_t)
        t = meas.t
        late_c = meas.late(OMEGA_T) or meas.late(OMEGA_E)
        late_o = out and (meas.late(OMEGA_OUT) or meas.late(self.wheel_a) or meas.late(self.wheel_b))
        if self.late_c and not late_c:          # back after a gap: the UIO re-converges first
            self.t_ok_c = t + self.settle_c
        if self.late_o and not late_o:
            self.t_ok_o = t + self.settle_o
        self.late_c, self.late_o = late_c, late_o
        if not late_c:
            uio.correct(w_t, dt)                  # eq. (14), held sample, every step
        T_c = uio.T_c_hat
        T_L = T_o = out_w_o = out_w_w = 0.0
        if out:
            if not smo.initialised:
                smo.init(w_o, w_w, self.load.at(self.r_w * w_w))
            T_L = self.load.at(self.r_w * smo.omega_w_hat)   # eq. (7), theta = 0
            T_o = smo.T_o_hat
            out_w_o, out_w_w = smo.omega_o_hat, smo.omega_w_hat
            if not late_o:
                smo.step(w_o, w_w, T_L, dt)       # eq. (25); overdue inputs: held
        T_c1 = T_c2 = 0.0
        pair = active_pair(v[GEAR_ACTUAL], v[GEAR_TARGET], self.n_gears) if self.has_gears else None
        ok = pair is not None or not self.has_gears
        if pair is not None and out:
            g1, g2 = pair
            T_c1, T_c2 = split_pair(T_c, T_o, self.ratios[g1 - 1], self.ratios[g2 - 1], self.i_f)  # (16)-(17)
        self.T_c, self.T_c1, self.T_c2, self.T_o, self.T_L = T_c, T_c1, T_c2, T_o, T_L
        self.omega_t_hat, self.omega_o_hat, self.omega_w_hat = uio.omega_t_hat, out_w_o, out_w_w
        self.ok = ok
        self.ok_o = out and not late_o and t >= self.t_ok_o
        self.ok_c = not late_c and t >= self.t_ok_c and (self.ok_o or not out)   # the split (eqs. 16-17) uses T_o
        uio.predict(dt, T_t)
