"""Online adaptation of the car's uncertain parameters (issue 13 items 1 and 3; docs/observers.md
"Adaptation").

Pure and deterministic, stepped by the ``improved`` observer on its own events (sample timestamps only).
Three estimators, each a small linear Kalman filter whose parameters follow a bounded random walk (so a
parameter that is not excited keeps its value and its variance grows back at most to its prior; nothing
winds up), each run only in the driving condition in which its parameter is observable and frozen
outside it:

* `ConverterScales` — the converter capacity scale kappa(SR) per speed-ratio node (drive and coast), from
  the output side. With the carrier clutch locked outside a shift, eq. (2) and eq. (21) give
      T_c = T_t - J_t domega_t,   i T_c = T_o + J_o domega_o,   T_t = kappa(SR) TR(SR) C(SR) n_e^2 (eq. 8)
  and T_o = k_o dtheta + b_o domega (eq. 23) with dtheta = theta_ol + theta_0: theta_ol is the twist
  integrated open loop on the measured speeds (no eq. 21 feedback: the reference is not the estimate),
  theta_0 unknown. So  y = k_o theta_ol + b_o (omega_o - omega_w) + J_o domega_o + i J_t domega_t
  = sum_j phi_j(SR) kappa_j (i TR C n_e^2) + c,  c = -k_o theta_0: linear in (kappa_1..kappa_n, c) with
  phi_j the hat functions of the nodes (kappa is interpolated linearly between them); with the wheel-speed
  scale error beta (- k_o beta Omega) and the output-shaft speed's timing skew delta against the wheel
  speeds (+ k_o delta omega_w: an open-loop integral of a speed read delta late is off by delta omega).
* `EngineTorqueBias` — gain g and bias b of the ECU's engine torque, eq. (1) against the driveline:
  T_e,ecu - J_e domega_e = g T_p + b with T_p = kappa(SR) C(SR) n_e^2 the learnt converter's pump torque,
  when the engine is steady (the ECU signal lags) and the node of the operating point has been learnt.
* `ParameterEstimates` — what the ParameterEst message carries (issue 13 item 3), each with its validity:
  a claim that its error is within CLAIM_* (2 sigma of the whole error, the filter's own and what it
  cannot see, after its persistence-of-excitation counter).
* `ClutchFriction` — the friction scale c_k of each clutch, real torque / the TCU's commanded torque
  (optional: the bus carries the TCU's ClutchCommand). A slipping clutch transmits
  T_ck = sgn(omega_slip,k) mu_true(slip) R N F_n,k (eq. 12), F_n,k the TCU's command through its friction
  model and the actuator lag; so with both clutches slipping (neither locked: a locked clutch carries an
  unknown torque) the lumped torque of eq. (14) is
      T_c = c_1 sgn(slip_1) L(T_cmd,1) + c_2 sgn(slip_2) L(T_cmd,2)
  (L the actuator's first-order lag): linear in (c_1, c_2), T_c the UIO's estimate. Observed on each
  turbine sample in that condition (the inertia phase of a shift, the torque phase once the off-going
  clutch slips), at least `settle` s after it was entered, with the command large enough; frozen outside.
* `RoadLoad` — mass m and effective grade s = sin(theta) + f_r cos(theta) from the longitudinal dynamics
  (eq. 22 with eq. 7): T_o - J_w domega_w - r_w F_aero(v) = m r_w (r_w domega_w + g s); with the
  accelerometer (LongitudinalAccel a_x = dv/dt + g sin(theta)) the grade is a_x - dv/dt and f_r separable.
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: libc (adaptation.pxd)
    from math import exp, log, sqrt

#: a parameter is reported valid once its 1-sigma is below this share of its prior 1-sigma
LEARNT_SHARE = 0.5
#: ParameterEst: a parameter is sent valid once its 1-sigma is below this share of its prior 1-sigma
REPORT_SHARE = 0.25
#: prior variance of the twist offset c (N m)^2: unknown (it is set from the first sample of each restart)
OFFSET_PRIOR = 1e12
#: the road-load filter's start transient has decayed to 5 % after this many of its time constants
FILTER_SETTLE = 3.0
#: |timing skew| bound (s) of the output-shaft speed against the wheel speeds (ConverterScales)
SKEW_LIMIT = 0.05
#: its prior 1-sigma (s): the two ECUs' latencies each within 0-15 ms of what the signal map compensates
SKEW_SIGMA = 0.01
#: what a set ParameterEst valid bit claims, |learnt - true| within (ParameterEstimates): mass (share), grade
#: (sin theta), converter level (share), ECU gain (share), ECU bias (N m), wheel-speed scale
CLAIM_MASS, CLAIM_GRADE, CLAIM_KAPPA, CLAIM_GAIN, CLAIM_BIAS, CLAIM_WHEEL = 0.15, 0.015, 0.15, 0.10, 5.0, 0.005
#: ... a clutch friction scale (share)
CLAIM_FRICTION = 0.05
#: ... claimed at this many sigma of the whole error (the filter's own and the references' it cannot see)
CLAIM_Z = 2.0
#: ... the spread of its last SPREAD_N reports (exponentially weighted) counted in its error, and learnt
#: (excited) for SPREAD_N reports in a row (the converter level and the ECU gain, which learn against each
#: other through the level rho: twice that)
SPREAD_N = 10
N_PARAMS = 8
#: what the filters cannot see (1-sigma): the output torque's level (T_o's least-squares scale on the fleet
#: with adaptation off, -5 .. +9 %: benchmarks/fleet_adapt.py), the tyre's rolling radius against the
#: calibration's (wear, pressure, make: +-3 %), the accelerometer's grade (its offset 0.05 m/s^2 and the scatter
#: of its 2 s low-pass: pitch, the wheels' acceleration), the rolling resistance coefficient against K_rr
TO_LEVEL_SIGMA, RADIUS_SIGMA, ACCEL_GRADE_SIGMA, ROLLING_SIGMA = 0.05, 0.02, 0.01, 0.002
#: the converter's node values scatter this much about the car's curve (the fleet's cars: shape +-4 % per node)
KAPPA_SHAPE_SIGMA = 0.05


def claims() -> tuple:
    """(mass share, grade, converter share, ECU gain share, ECU bias N m, wheel-speed scale, clutch friction
    share): what a set ParameterEst / ClutchFrictionEst valid bit claims (the CLAIM_* constants, readable
    from Python when compiled)."""
    return CLAIM_MASS, CLAIM_GRADE, CLAIM_KAPPA, CLAIM_GAIN, CLAIM_BIAS, CLAIM_WHEEL, CLAIM_FRICTION


class ScalarKF:
    """A linear Kalman filter over ``m`` parameters with a bounded random walk (the shared machinery).

    ``x`` the estimate, ``P`` its covariance (row-major m x m), ``p0`` the prior variances (the walk never
    grows a variance beyond its prior), ``q`` the walk's variance per second, ``lo``/``hi`` bounds."""

    def __init__(self, x0: list, p0: list, q: list, lo: list, hi: list):
        self.m = len(x0)
        self.x0, self.p0, self.q, self.lo, self.hi = list(x0), list(p0), list(q), list(lo), list(hi)
        self.x = list(x0)
        self.P = [0.0] * (self.m * self.m)
        self.ph = [0.0] * self.m
        self.n_upd = 0
        self.reset()

    def reset(self) -> None:
        m = self.m
        for i in range(m):
            self.x[i] = self.x0[i]
            for j in range(m):
                self.P[i * m + j] = self.p0[i] if i == j else 0.0
        self.n_upd = 0

    def restart(self, i: int, value: float, var: float) -> None:
        """Parameter i forgotten: set to value with variance var, uncorrelated with the others."""
        m = self.m
        for j in range(m):
            self.P[i * m + j] = 0.0
            self.P[j * m + i] = 0.0
        self.P[i * m + i] = var
        self.x[i] = value

    def walk(self, h: float) -> None:
        """Time update over h seconds: each variance grows by q h, at most to its prior."""
        m = self.m
        for i in range(m):
            p = self.P[i * m + i] + self.q[i] * h
            self.P[i * m + i] = p if p < self.p0[i] else self.p0[i]

    def sigma(self, i: int) -> float:
        return sqrt(self.P[i * self.m + i])

    def update5(self, i0: int, h0: float, i1: int, h1: float, i2: int, h2: float, i3: int, h3: float,
                i4: int, h4: float, y: float, r: float) -> float:
        """Measurement y = h0 x[i0] + ... + h4 x[i4] + noise (variance r; the indices distinct or their h 0):
        the sparse row of every filter here. Returns the innovation."""
        m = self.m
        P, x, ph = self.P, self.x, self.ph
        for j in range(m):
            ph[j] = (P[j * m + i0] * h0 + P[j * m + i1] * h1 + P[j * m + i2] * h2 + P[j * m + i3] * h3
                     + P[j * m + i4] * h4)
        s = h0 * ph[i0] + h1 * ph[i1] + h2 * ph[i2] + h3 * ph[i3] + h4 * ph[i4] + r
        e = y - (h0 * x[i0] + h1 * x[i1] + h2 * x[i2] + h3 * x[i3] + h4 * x[i4])
        if not s > 0.0:
            return e
        for j in range(m):
            x[j] += ph[j] * e / s
            v = x[j]
            x[j] = self.lo[j] if v < self.lo[j] else (self.hi[j] if v > self.hi[j] else v)
        for j in range(m):
            for k in range(m):
                P[j * m + k] -= ph[j] * ph[k] / s
        self.n_upd += 1
        return e


class ConverterScales:
    """kappa(SR) per node, the twist offset c, the wheel-speed scale error beta and the timing skew delta of
    the output-shaft against the wheel speeds (module docstring); one filter over both branches:
    x = (kappa_1 .. kappa_n, c, beta, delta)."""

    def __init__(self, nodes: list, sigma0: float, q_kappa: float, q_offset: float, limit: float,
                 sigma_beta: float, beta_limit: float, sigma_skew: float):
        self.nodes = list(nodes)
        self.n = len(self.nodes)
        n = self.n
        self.sigma0 = sigma0
        self.sigma_beta = sigma_beta
        self.kf = ScalarKF([1.0] * n + [0.0, 0.0, 0.0],
                           [sigma0 * sigma0] * n + [OFFSET_PRIOR, sigma_beta * sigma_beta, sigma_skew * sigma_skew],
                           [q_kappa] * n + [q_offset, 0.0, 0.0], [1.0 - limit] * n + [-1e9, -beta_limit, -SKEW_LIMIT],
                           [1.0 + limit] * n + [1e9, beta_limit, SKEW_LIMIT])
        self.i = 0
        self.w = 0.0
        self.th_ol = 0.0              # the twist integrated open loop on the raw wheel speed (rad) ...
        self.omega_int = 0.0          # ... and the raw wheel speed's integral (rad), from the last restart
        self.offset_known = False     # c set since the last restart of th_ol
        self.t_last = 0.0
        self.rho = 1.0                # the level: k_o,cal / k_o,car (`level`); kappa = x / rho
        self.var_rho = 0.0            # ... the variance of log rho, and the same without the ECU reference
        self.var_rho_ref = 0.0
        self.drive_level = 1.0        # kappa over the drive nodes (information-weighted geometric mean) ...
        self.drive_info = 0.0         # ... and the information behind it (1/variance)

    def reset(self) -> None:
        """Forget everything learnt (a new car)."""
        self.kf.reset()
        self.restart()

    def restart(self) -> None:
        """The open-loop twist restarts (observer reset, standstill, re-seeded twist): c is unknown again;
        the node scales are kept (they are properties of the car)."""
        self.th_ol = 0.0
        self.omega_int = 0.0
        self.offset_known = False

    def beta(self) -> float:
        """The learnt wheel-speed scale error (omega_w,meas = (1 + beta) omega_w)."""
        return self.kf.x[self.n + 1]

    def skew(self) -> float:
        """The learnt timing skew (s): the output-shaft speed's residual latency less the wheel speeds'."""
        return self.kf.x[self.n + 2]

    def segment(self, sr: float) -> None:
        """self.i, self.w: sr between nodes i and i + 1 (clamped at the ends)."""
        nd = self.nodes
        n = self.n
        if sr <= nd[0]:
            self.i, self.w = 0, 0.0
            return
        if sr >= nd[n - 1]:
            self.i, self.w = n - 2, 1.0
            return
        i = 0
        while i + 1 < n and nd[i + 1] <= sr:
            i += 1
        self.i, self.w = i, (sr - nd[i]) / (nd[i + 1] - nd[i])

    def scale(self, sr: float) -> float:
        """kappa at sr (linear between the nodes)."""
        self.segment(sr)
        x = self.kf.x
        return x[self.i] + self.w * (x[self.i + 1] - x[self.i])

    def kappa(self, sr: float) -> float:
        """The capacity scale at sr: the twist-referenced node value over the level rho."""
        return self.scale(sr) / self.rho

    def level(self, gamma: float, var_gamma: float, s_gain: float, s_map: float, s_stiff: float) -> None:
        """rho = k_o,cal / k_o,car, the one scale the output side cannot see (it reads torque through the
        shaft stiffness): the node values x_j are rho kappa_j, the ECU filter's gain gamma = g / rho.
        Inverse-variance fusion in logs of three references: the ECU (log rho = log g - log gamma, g = 1 +-
        s_gain), the map's level (log rho = information-weighted mean of log x_j, kappa = 1 +- s_map) and
        the shaft's calibration (log rho = 0 +- s_stiff)."""
        kf = self.kf
        num = 0.0
        den = 1.0 / (s_stiff * s_stiff)
        p0 = self.sigma0 * self.sigma0
        sw = swx = sd = sdx = 0.0
        for j in range(self.n):
            p = kf.P[j * kf.m + j]
            w = 1.0 / p - 1.0 / p0 if p > 0.0 else 0.0       # the information the data gave node j
            if w > 0.0:
                sw += w
                swx += w * log(kf.x[j])
                if self.nodes[j] < 1.0:
                    sd += w
                    sdx += w * log(kf.x[j])
        if sw > 0.0:
            v = s_map * s_map + 1.0 / sw
            num += swx / sw / v
            den += 1.0 / v
        self.var_rho_ref = 1.0 / den
        if var_gamma > 0.0 and gamma > 0.0:
            v = s_gain * s_gain + var_gamma / (gamma * gamma)
            num -= log(gamma) / v
            den += 1.0 / v
        self.rho = exp(num / den)
        self.var_rho = 1.0 / den
        self.drive_info = sd
        self.drive_level = exp(sdx / sd) / self.rho if sd > 0.0 else 1.0

    def sigma_at(self, sr: float) -> float:
        """1-sigma of kappa at sr (the nearer node's)."""
        self.segment(sr)
        return self.kf.sigma(self.i if self.w < 0.5 else self.i + 1)

    def update(self, t: float, sr: float, u: float, y: float, r: float, k_o: float, omega_w: float) -> None:
        """One observation y = kappa(sr) u + c - k_o beta omega_int + k_o delta omega_w (module docstring),
        noise variance r."""
        kf = self.kf
        n = self.n
        x = kf.x
        if not self.offset_known:           # c from this sample and the current kappa, as uncertain
            k = self.scale(sr)              # as the sample and kappa's share of it
            s = self.sigma_at(sr)
            kf.restart(n, y - k * u + k_o * x[n + 1] * self.omega_int - k_o * x[n + 2] * omega_w,
                       r + u * u * s * s)
            self.offset_known = True
            self.t_last = t
            return
        h = t - self.t_last
        self.t_last = t
        kf.walk(h if h > 0.0 else 0.0)
        self.segment(sr)
        kf.update5(self.i, (1.0 - self.w) * u, self.i + 1, self.w * u, n, 1.0, n + 1, -k_o * self.omega_int,
                   n + 2, k_o * omega_w, y, r)


class EngineTorqueBias:
    """g, b of T_e,ecu - J_e domega_e = g T_p + b (module docstring)."""

    def __init__(self, sigma_gain: float, sigma_bias: float, q_gain: float, q_bias: float):
        self.sigma_gain, self.sigma_bias = sigma_gain, sigma_bias
        self.kf = ScalarKF([1.0, 0.0], [sigma_gain * sigma_gain, sigma_bias * sigma_bias], [q_gain, q_bias],
                           [0.5, -200.0], [1.5, 200.0])
        self.t_last = 0.0
        self.T_p_mean = 0.0         # mean |T_p| of the observations (the bias's share of a node's error)

    def reset(self) -> None:
        self.kf.reset()
        self.t_last = 0.0
        self.T_p_mean = 0.0

    def update(self, t: float, T_p: float, y: float, r: float) -> None:
        kf = self.kf
        h = t - self.t_last if kf.n_upd else 0.0
        self.t_last = t
        self.T_p_mean += ((T_p if T_p > 0.0 else -T_p) - self.T_p_mean) / (kf.n_upd + 1.0)
        kf.walk(h if h > 0.0 else 0.0)
        kf.update5(0, T_p, 1, 1.0, 1, 0.0, 1, 0.0, 1, 0.0, y, r)

    def corrected(self, T_ecu: float) -> float:
        """The ECU torque corrected by the learnt gain and bias."""
        return (T_ecu - self.kf.x[1]) / self.kf.x[0]


class ClutchFriction:
    """The friction scales x = (c_1, c_2) of the two clutches against the TCU's commanded torque (module
    docstring): a bounded random walk (q per second, within 1 +- limit), the commands through the actuator's
    first-order lag `tau` (s), observed in the condition only (`observe`), frozen outside it (`restart`)."""

    def __init__(self, sigma0: float, q: float, limit: float, tau: float, r_abs: float, r_rel: float,
                 min_torque: float, settle: float):
        self.sigma0, self.tau = sigma0, tau
        self.r_abs, self.r_rel, self.min_torque, self.settle = r_abs, r_rel, min_torque, settle
        self.kf = ScalarKF([1.0, 1.0], [sigma0 * sigma0, sigma0 * sigma0], [q, q], [1.0 - limit, 1.0 - limit],
                           [1.0 + limit, 1.0 + limit])
        self.u1 = self.u2 = 0.0        # the commands through the actuator lag (N m) ...
        self.t_u = -1.0                # ... at this time (< 0: not started)
        self.t_in = -1.0               # the condition holds since (< 0: it does not)
        self.t_last = 0.0              # the last observation
        self.info = [0.0, 0.0]         # observation information per clutch (h^2 / r summed) ...
        self.sys = [0.0, 0.0]          # ... and the information-weighted mean of the converter map's relative
        #                                variance in them (an error of T_t the filter cannot average out)

    def reset(self) -> None:
        """Forget everything learnt (a new car)."""
        self.kf.reset()
        self.info[0] = self.info[1] = self.sys[0] = self.sys[1] = 0.0
        self.t_u = -1.0
        self.restart()

    def restart(self) -> None:
        """The condition was left: the next observation waits for `settle` again."""
        self.t_in = -1.0

    def command(self, t: float, c1: float, c2: float) -> None:
        """The actuator lag advanced to t with the commands held since its last call."""
        if self.t_u < 0.0 or t - self.t_u > 10.0 * self.tau:
            self.u1, self.u2 = c1, c2
        elif t > self.t_u:
            k = 1.0 - exp(-(t - self.t_u) / self.tau) if self.tau > 0.0 else 1.0
            self.u1 += k * (c1 - self.u1)
            self.u2 += k * (c2 - self.u2)
        self.t_u = t

    def observe(self, t: float, T_c: float, s1: float, s2: float, rel_var: float) -> bool:
        """One sample with both clutches slipping (s1, s2 the signs of their slips): T_c = c_1 s1 u_1 +
        c_2 s2 u_2; rel_var the converter map's relative variance of T_t at the point. True if taken."""
        if self.t_in < 0.0:
            self.t_in = t
        h1, h2 = s1 * self.u1, s2 * self.u2
        if t - self.t_in < self.settle or abs(h1) + abs(h2) < self.min_torque:
            return False
        kf = self.kf
        h = t - self.t_last if kf.n_upd else 0.0
        self.t_last = t
        kf.walk(h if h > 0.0 else 0.0)
        r = self.r_abs + self.r_rel * abs(T_c)
        r = r * r
        kf.update5(0, h1, 1, h2, 0, 0.0, 0, 0.0, 0, 0.0, T_c, r)
        i1, i2 = h1 * h1 / r, h2 * h2 / r
        if i1 > 0.0:
            self.info[0] += i1
            self.sys[0] += i1 / self.info[0] * (rel_var - self.sys[0])
        if i2 > 0.0:
            self.info[1] += i2
            self.sys[1] += i2 / self.info[1] * (rel_var - self.sys[1])
        return True

    def scale(self, k: int) -> float:
        return self.kf.x[k]

    def sigma(self, k: int) -> float:
        """1-sigma of c_k: the filter's and the converter map's share it cannot average out."""
        P = self.kf.P[k * 3]
        c = self.kf.x[k]
        return sqrt(P + c * c * self.sys[k])


class RoadLoad:
    """Mass m and effective grade s = sin(theta) + f_r cos(theta) (module docstring): x = (m, p = m s),
    y = T_o - J_w domega_w - r_w F_aero = m (r_w^2 domega_w) + p (r_w g); with the accelerometer, the grade
    sin(theta) = (a_x - r_w domega_w)/g low-passed on its own (then f_r = s - sin(theta) is separable)."""

    def __init__(self, m0: float, sigma_m: float, f_r: float, sigma_s: float, q_s: float, w_grade: float,
                 w_filter: float, interval: float):
        self.m0, self.f_r, self.w_grade = m0, f_r, w_grade
        self.w_filter, self.interval = w_filter, interval
        self.y_f = self.v_f = 0.0       # y and v low-passed alike (the relation is linear: it holds for both)
        self.t_f = -1.0                 # time of the last filtered sample (< 0: the filter restarts)
        self.t_start = 0.0              # time the filter (re)started
        self.sigma_m, self.sigma_s = sigma_m, sigma_s
        self.kf = ScalarKF([m0, m0 * f_r], [sigma_m * sigma_m, (m0 * sigma_s) ** 2], [0.0, q_s * m0 * m0],
                           [0.2 * m0, -0.5 * m0], [5.0 * m0, 0.5 * m0])
        self.t_last = 0.0
        self.grade_ax = 0.0          # sin(theta) from the accelerometer, low-passed
        self.t_ax = 0.0              # time it has been averaging (s)
        self.var_grade = 0.0         # the variance of grade_fused's last value

    def reset(self) -> None:
        self.kf.reset()
        self.t_last = self.grade_ax = self.t_ax = 0.0
        self.restart()

    def restart(self) -> None:
        """The condition was left (braking, a shift, T_o not converged): the low-pass starts again."""
        self.t_f = -1.0

    def observe(self, t: float, y: float, v: float, r_w: float, g: float, r: float) -> None:
        """One sample of y = m r_w dv/dt + p r_w g (v = r_w omega_w): both sides through the same low-pass
        F(s) = w/(s + w), w = w_filter; F(s) dv/dt = w (v - F(s) v) is the wheel acceleration without a
        difference quotient (the slope of a quantised wheel speed is noise, and noise in a regressor
        biases the mass low); one filter update per interval."""
        if self.t_f < 0.0:
            self.y_f, self.v_f, self.t_f, self.t_start = y, v, t, t
            return
        k = (t - self.t_f) * self.w_filter
        k = k if k < 1.0 else 1.0
        self.t_f = t
        self.y_f += k * (y - self.y_f)
        self.v_f += k * (v - self.v_f)
        a_f = self.w_filter * (v - self.v_f)
        kf = self.kf
        if t - self.t_start < FILTER_SETTLE / self.w_filter or (kf.n_upd and t - self.t_last < self.interval):
            return              # (the filter's start: y_f and F dv/dt start from different steady states)
        h = t - self.t_last if kf.n_upd else 0.0
        self.t_last = t
        kf.walk(h if h > 0.0 else 0.0)
        kf.update5(0, r_w * a_f, 1, r_w * g, 1, 0.0, 1, 0.0, 1, 0.0, self.y_f, r)

    def update_accel(self, h: float, a_x: float, a_w: float, g: float) -> None:
        """The accelerometer's specific force a_x = dv/dt + g sin(theta) against the wheels' a_w = dv/dt."""
        self.t_ax += h
        k = h / self.t_ax
        k2 = h * self.w_grade
        k = k if k > k2 else k2
        self.grade_ax += (k if k < 1.0 else 1.0) * ((a_x - a_w) / g - self.grade_ax)

    def mass(self) -> float:
        return self.kf.x[0]

    def slope(self) -> float:
        """s = sin(theta) + f_r cos(theta) (the road's total resistance share of m g)."""
        return self.kf.x[1] / self.kf.x[0]

    def grade(self, have_accel: bool) -> float:
        """sin(theta): from the accelerometer when the bus has it, else s less the nominal f_r."""
        return self.grade_ax if have_accel else self.slope() - self.f_r

    def grade_fused(self, have_accel: bool) -> float:
        """sin(theta) from the road law (s less the nominal f_r) and, when the bus has it, the accelerometer,
        each weighted by the inverse of its variance (the road law's: its filter's and f_r's; the
        accelerometer's: its offset); the variance in var_grade."""
        s_s = self.sigma_slope() if self.kf.n_upd else self.sigma_s
        v_r = s_s * s_s + ROLLING_SIGMA * ROLLING_SIGMA
        g_r = self.slope() - self.f_r
        if not have_accel:
            self.var_grade = v_r
            return g_r
        v_a = ACCEL_GRADE_SIGMA * ACCEL_GRADE_SIGMA
        self.var_grade = v_r * v_a / (v_r + v_a)
        return g_r + v_r / (v_r + v_a) * (self.grade_ax - g_r)

    def var_grade_claim(self, have_accel: bool, c: float) -> float:
        """The variance of grade_fused with the road law's filter variance scaled by c (its samples per
        independent one)."""
        s_s = self.sigma_slope() if self.kf.n_upd else self.sigma_s
        v_r = c * s_s * s_s + ROLLING_SIGMA * ROLLING_SIGMA
        if not have_accel:
            return v_r
        v_a = ACCEL_GRADE_SIGMA * ACCEL_GRADE_SIGMA
        return v_r * v_a / (v_r + v_a)

    def sigma_mass(self) -> float:
        return self.kf.sigma(0)

    def sigma_slope(self) -> float:
        """1-sigma of s = p/m (first order)."""
        m, p = self.kf.x[0], self.kf.x[1]
        P = self.kf.P
        v = (P[3] - 2.0 * p / m * P[1] + (p / m) ** 2 * P[0]) / (m * m)
        return sqrt(v) if v > 0.0 else 0.0


class ParameterEstimates:
    """The learnt parameters as ParameterEst carries them (docs/conventions.md "Parameter estimates"), each
    with its validity. A valid bit is a claim about the error: |learnt - true| within the parameter's CLAIM_*,
    sent only when (a) the parameter has been excited (its filter's 1-sigma below REPORT_SHARE of its prior)
    for SPREAD_N reports in a row (its persistence-of-excitation counter),
    (b) CLAIM_Z times the 1-sigma of its whole error is within the claim (the ECU's gain and bias each
    their own), — the filter's own variance, the
    references the filter cannot see (the output torque's level and the tyre radius for the mass, the
    accelerometer's offset and the rolling resistance for the grade, the shaft's stiffness and the map's
    level for the converter and the ECU gain) and the spread of its recent reports (a value that still
    moves). Anything else (another variant, the adaptation off, nothing
    learnt yet) is sent invalid with the calibration's nominal value. docs/observers.md "Adaptation" item 4."""

    def __init__(self, cal):
        self.m_nominal, self.f_r = cal.vehicle.m_v, cal.vehicle.K_rr
        self.spread = [0.0] * N_PARAMS
        self.mean = [0.0] * N_PARAMS
        self.n_pe = [0] * N_PARAMS       # consecutive reports with the parameter excited (learnt)
        self.n_rep = 0
        self.clear()

    def clear(self) -> None:
        self.mass, self.grade, self.kappa, self.gain, self.bias, self.wheel_scale = \
            self.m_nominal, 0.0, 1.0, 1.0, 0.0, 0.0
        self.mass_ok = self.grade_ok = self.kappa_ok = self.gain_ok = self.bias_ok = self.wheel_ok = False
        self.sigma_mass = self.sigma_grade = self.sigma_kappa = self.sigma_gain = self.sigma_bias = \
            self.sigma_wheel = 0.0
        self.friction1 = self.friction2 = 1.0      # the clutch friction scales (ClutchFrictionEst)
        self.sigma_f1 = self.sigma_f2 = 0.0
        self.f1_ok = self.f2_ok = False

    def _spread(self, k: int, v: float) -> float:
        """The variance of parameter k's recent reports (exponentially weighted over SPREAD_N reports; a
        parameter that still moves is that much less certain), tracked with this report v."""
        a = 1.0 / SPREAD_N
        d = v - self.mean[k] if self.n_rep > 1 else 0.0
        if self.n_rep <= 1:
            self.mean[k] = v
        self.mean[k] += a * d
        self.spread[k] = (1.0 - a) * (self.spread[k] + a * d * d)
        return self.spread[k]

    def _excited(self, k: int, learnt: bool, n: int) -> bool:
        """Parameter k's persistence-of-excitation counter: True once it has been learnt (its filter's 1-sigma
        below REPORT_SHARE of its prior) for n reports in a row."""
        self.n_pe[k] = self.n_pe[k] + 1 if learnt else 0
        return self.n_pe[k] >= n

    def update_from(self, observer) -> None:
        """Read the adaptation state of `observer` (any variant)."""
        self.clear()
        if not getattr(observer, "adapt_on", False):
            self.n_rep = 0
            return
        self.n_rep += 1
        conv, ecu, road = observer.conv, observer.ecu_ad, observer.road
        rs = REPORT_SHARE
        z = CLAIM_Z
        # converter capacity, drive branch: its learnt nodes' level over rho (the level's own variance)
        self.kappa = conv.drive_level
        v = conv.var_rho + (1.0 / conv.drive_info if conv.drive_info > 0.0 else 1.0)
        self.sigma_kappa = sqrt(self.kappa * self.kappa * v + self._spread(0, self.kappa))
        self.kappa_ok = (self._excited(0, conv.drive_info * (rs * conv.sigma0) ** 2 > 1.0, 2 * SPREAD_N)
                         and z * self.sigma_kappa <= CLAIM_KAPPA)
        # ECU gain g = gamma rho: gamma against the output side, rho from the shaft and the map (its references
        # other than the ECU), fused with the gain's prior
        ekf = ecu.kf
        gam = ekf.x[0]
        self.gain, self.bias = gam * conv.rho, ekf.x[1]
        v = conv.var_rho_ref + ekf.P[0] / (gam * gam)
        s0 = ecu.sigma_gain
        self.sigma_gain = sqrt(self.gain * self.gain / (1.0 / (s0 * s0) + 1.0 / v) + self._spread(1, self.gain))
        sb = ekf.sigma(1)           # (a learnt node off by KAPPA_SHAPE_SIGMA moves T_p by that share: b takes it)
        self.sigma_bias = sqrt(sb * sb + (KAPPA_SHAPE_SIGMA * ecu.T_p_mean) ** 2 + self._spread(2, self.bias))
        # each with its own claim (EngineTorqueGainValid, EngineTorqueBiasValid)
        self.gain_ok = (self._excited(1, ekf.n_upd > 0 and ekf.sigma(0) < rs * s0, 2 * SPREAD_N)
                        and z * self.sigma_gain <= CLAIM_GAIN * self.gain)
        self.bias_ok = (self._excited(2, ekf.n_upd > 0 and sb < rs * ecu.sigma_bias, 2 * SPREAD_N)
                        and z * self.sigma_bias <= CLAIM_BIAS)
        # wheel-speed scale: the filter's beta, agreeing with the speed ratio's (two estimates)
        ckf = conv.kf
        self.wheel_scale = conv.beta()
        sw = ckf.sigma(conv.n + 1)
        self.sigma_wheel = sqrt(sw * sw + self._spread(3, self.wheel_scale))
        d = self.wheel_scale - observer.beta
        self.wheel_ok = (self._excited(3, sw < rs * conv.sigma_beta, SPREAD_N) and z * self.sigma_wheel <= CLAIM_WHEEL
                         and abs(d) <= 0.5 * CLAIM_WHEEL)
        # mass: the filter's variance, T_o's level (eq. 22 reads the mass through it) and the tyre radius (twice:
        # in the wheel torque's lever and in the acceleration); the filter's variance scaled by its samples per
        # independent one (both sides are low-passed at w: the noise is correlated over 1/w, observed every
        # interval)
        m = road.mass()
        self.mass = m
        c = 1.0 / (road.w_filter * road.interval) if road.w_filter * road.interval < 1.0 else 1.0
        sm = road.sigma_mass()
        self.sigma_mass = sqrt(c * sm * sm + m * m * (TO_LEVEL_SIGMA ** 2 + (2.0 * RADIUS_SIGMA) ** 2)
                               + self._spread(4, m))
        self.mass_ok = self._excited(4, sm < rs * road.sigma_m, SPREAD_N) and z * self.sigma_mass <= CLAIM_MASS * m
        # grade: the road law's (s less the nominal rolling resistance) fused with the accelerometer's; its
        # variance with the road law's share scaled as the mass's
        have_ax = road.t_ax >= FILTER_SETTLE / road.w_grade
        self.grade = road.grade_fused(have_ax)
        v = road.var_grade_claim(have_ax, c)
        self.sigma_grade = sqrt(v + self._spread(5, self.grade))
        self.grade_ok = (self._excited(5, road.kf.n_upd > 0 and road.sigma_slope() < rs * road.sigma_s, SPREAD_N)
                         and z * self.sigma_grade <= CLAIM_GRADE)
        # clutch friction scales (the bus carries the TCU's command): the filter's 1-sigma with the converter
        # map's share it cannot average out, and the spread of the recent reports
        fr = observer.fric
        fkf = fr.kf
        self.friction1, self.friction2 = fkf.x[0], fkf.x[1]
        sf = fr.sigma(0)
        self.sigma_f1 = sqrt(sf * sf + self._spread(6, self.friction1))
        self.f1_ok = (self._excited(6, fkf.n_upd > 0 and fkf.sigma(0) < rs * fr.sigma0, SPREAD_N)
                      and z * self.sigma_f1 <= CLAIM_FRICTION)
        sf = fr.sigma(1)
        self.sigma_f2 = sqrt(sf * sf + self._spread(7, self.friction2))
        self.f2_ok = (self._excited(7, fkf.n_upd > 0 and fkf.sigma(1) < rs * fr.sigma0, SPREAD_N)
                      and z * self.sigma_f2 <= CLAIM_FRICTION)
