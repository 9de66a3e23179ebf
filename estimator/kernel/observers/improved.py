"""The ``improved`` variant (default): the paper's model, used the way production buses allow.

What it changes against ``paper`` (docs/observers.md has the equations and the measured effect):

1. **Own timestamps, event-driven corrections.** Every speed channel keeps its last sample and slope;
   values at the step time are predicted from them (plus the configured sensor delay). The UIO (eq. 14)
   corrects only when a turbine-speed sample arrives, with gains placed for the actual interval h since
   its previous correction (uio.discrete_gains(h)); between samples it predicts in closed form. No
   zero-order-hold corrections against stale samples.
2. **T_o from the shaft twist, eq. (23) integrated on measured speeds.** With omega_o = omega_out/i_f
   and the driven wheels' omega_w both measured, eq. (23) gives T_o = k_o (theta_o - theta_w) + b_o
   (omega_o - omega_w) directly, without lag; the twist is the integral of the time-aligned speed
   difference (closed form between samples). Its integration constant and a residual twist-rate drift
   are learnt by a second-order PI loop on T_ref - T_o_hat, where T_ref is eq. (21)'s steady form
   T_in - J_o(n) domega_o, T_in = i_f i_n T_c_hat, available whenever one clutch carries all the torque
   (Huber-clipped: T_c_hat lags in fast transients). In the torque phase (T_in unknown) the twist is
   integrated open loop (0.2-0.5 s). Near standstill (ABS speeds unreliable) the twist is held and
   follows T_ref only.
3. **Wheel-speed scale bias** (ABS tyre radius vs r_w: 1 % is ~0.3 rad/s of twist rate, thousands of
   N m/s of drift) from the low-passed, time-aligned ratio omega_w,meas / omega_o - 1 outside shifts.
4. **J_o d(omega_o)/dt in the split** (eq. 5/15), J_o gear dependent (input shaft through its gear).
5. **Structural knowledge.** Input-shaft speeds give each clutch's slip. A clutch can carry T_c if it is
   locked (|slip| < slip_lock) or slips in the direction of T_c (a slipping clutch's torque has the sign
   of its slip); a released one carries nothing. Outside a shift the current gear's clutch carries all
   of T_c; in a shift, if only one of the pair can carry it carries all (inertia phase), if both can
   (torque phase of an up- or downshift) eqs. (16)-(17) with J_o, both constrained to [0, T_c].
   The split is claimed (SplitEstValid) only while its own propagated 1-sigma (_split_sigma) is within the claim.
6. **Pump torque fused from the map and the engine balance** (eq. 8 with eq. 1): T_p,map = C(SR) n_e^2
   and the ECU's view of its error, r = T_e,ecu - lag(T_p,map + J_e domega_e) (low-passed), combined as
   T_p = T_p,map + w r with w = var_map / (var_map + var_ecu) at each operating point (_fused_pump): the
   ECU leads where the engine is steady and the map uncertain (near coupling, coast), the map where the
   engine accelerates (J_e's error) or the torque moves (the ECU's lag). On the whole map opt-in
   (``ecu_fusion``; the packaged false: a capacity scale learnt slowly from the ECU on the drive branch); on the
   coast branch alone opt-in too (``ecu_fusion_coast``), the map there being the per-node coast scale learnt
   from the ECU's drag at a steady engine, its gain/bias error common with the live balance's (_fused_pump).
7. **T_L** = T_o_hat - J_v domega_w (eq. 22), low-passed.
"""
from __future__ import annotations

try:
    import cython
except ModuleNotFoundError:            # plain Python without Cython installed
    from dbc import _cython_shim as cython

if not cython.compiled:                # compiled: C enum members / libc (_contract.pxd, improved.pxd)
    from math import exp, sqrt

    from estimator.kernel.contract import (A_X, CLUTCH_CMD1, CLUTCH_CMD2, GEAR_ACTUAL, GEAR_TARGET, N_MEAS, OMEGA_E,
                                           OMEGA_OUT, OMEGA_S1, OMEGA_S2, OMEGA_T, P_BRAKE, T_E_ECU)
from estimator.kernel.adaptation import ClutchFriction, ConverterScales, EngineTorqueBias, RoadLoad
from .base import Measurements, Observer
from .common import wheel_indices
if not cython.compiled:                # compiled: cimported C functions / constants (improved.pxd)
    from estimator.kernel.adaptation import LEARNT_SHARE, SKEW_SIGMA
    from .split import split_pair, split_sigma
from .turbine import ConverterMap
from .uio import LumpedClutchUIO

# what a new sample of a measurement touches (bit mask)
TOUCH_TRACK, TOUCH_WHEEL, TOUCH_OUT, TOUCH_TURB, TOUCH_MODE = 1, 2, 4, 8, 16
#: m/s^2 (estimator.calibration.G: the road-load adaptation's gravity)
G = 9.81
RELEVANT = TOUCH_WHEEL | TOUCH_OUT | TOUCH_TURB | TOUCH_MODE
# width (1 sigma, in speed ratio) of the Gaussian kernel with which one ECU drag sample updates the coast
# scale's SR nodes: learnt values carry over to nearby SRs, not across the whole coast branch
COAST_SR_WIDTH = 0.1
#: speed channels with a tracker: the powertrain speeds (their measurement indices 0..4) and the wheels
TR_WHEEL = 5
N_TRACKS = 6
#: slopes of the speed samples are extrapolated at most this far (s) past the last twist anchor: a stale
#: output or wheel speed holds its last rate instead of integrating a slope into a quadratic twist drift
TWIST_HORIZON = 0.05
#: an input of T_o (twist speeds, the eq. 21 reference) missing for more than this many of its usual
#: intervals: T_o is claimed again only once the closed loop has confirmed it (a gap, not jitter)
GAP_FACTOR = 5.0
#: weight of the wheel-speed bias's prior (beta = 0) in seconds of samples (ImprovedObserver._initialise)
BETA_PRIOR_TIME = 0.3
#: twist-loop residual (in validity bands) beyond which the twist is re-seeded from eq. (21)
RESEED_FACTOR = 8.0
#: an interval longer than this many sender periods restarts a track's stamp filter at the stamp (a gap)
GAP_PERIODS = 20.0
#: which clutch carries T_c (ImprovedObserver.mode_kind)
MODE_UNKNOWN, MODE_CLUTCH1, MODE_CLUTCH2, MODE_SPLIT = 0, 1, 2, 3
#: s; time constant of the low-pass on dT_c_hat/dt (the split's timing term, _split_sigma): the UIO's T_c_hat
#: moves by its innovation noise from sample to sample, its rate over ~2 turbine samples is the transient's
SPLIT_RATE_TAU = 0.02


class Track:
    """Last sample and slope of one speed channel; value(t) = y + slope (t - ts + delay).

    The slope is a difference quotient over at least ``h_min`` (issue 11 cause 5: two frames 10 us apart
    made a slope of 0.026 rad/s / 10 us and T_o jump to 14.5 kN m): a sample closer than that to the last
    one takes the one before it as the base, or the last sample a slope was taken at if that is h_min old
    (samples faster than h_min / 2, e.g. 1 ms: otherwise no slope would ever be taken), or leaves the slope as
    it is. A sample stamped before the
    last one (a late frame) is older news and is not taken (the track never moves back in time).

    Receive-stamp jitter (``g_stamp`` > 0): a frame is stamped when it is received, late by a buffering
    delay that varies from frame to frame (up to several periods in bursts), while its sender samples on a
    clock. The sample time ``ts`` is then the stamp through a phase-locked loop on the sender's period
    (the mean interval since the loop's start; phase gain g): it follows the stamps' mean offset (a fixed
    latency, compensated as before by ``delay``) but not their scatter, which a difference quotient over
    10 ms would turn into slopes off by the jitter's share of the interval. It is never later than the
    stamp (the sample was taken before it was received); an interval over 2.5 periods counts the periods it
    spans (a lost frame), one over GAP_PERIODS restarts the loop at the stamp.
    """

    def __init__(self, alpha: float, delay: float, h_min: float, g_stamp: float = 0.0):
        self.alpha, self.delay, self.h_min = alpha, delay, h_min
        self.g1 = g_stamp
        self.ts = self.y = self.slope = 0.0
        self.ts0 = self.y0 = 0.0        # the sample before the last
        self.tb = self.yb = 0.0         # the last sample a slope was taken at (the base of samples < h_min apart)
        self.raw = self.raw0 = 0.0      # the last stamp and the first one
        self.period = 0.0               # the sender's period (stamp filter): mean interval since raw0 ...
        self.k_tot = 0.0                # ... over this many periods
        self.scatter = 0.0              # mean |stamp - predicted| (low-passed)
        self.n_far = 0                  # stamps in a row more than 3 periods off the prediction
        self.n = 0

    def _time(self, st: float) -> float:
        """The sample time of a frame stamped st (the stamp filter; st itself when it is off)."""
        if self.g1 <= 0.0:
            return st
        d = st - self.ts
        P = self.period
        k = 1.0
        if P > 0.0 and d > 2.5 * P:
            k = float(int(d / P + 0.5))
            if k > GAP_PERIODS:
                return self._restart(st)
            if self.scatter > 0.25 * P:     # stamps that scatter by periods: a late frame, not a lost one
                k = 1.0
        self.k_tot += k
        if self.k_tot < 3.0:
            self.period = (st - self.raw0) / self.k_tot
            return st
        pred = self.ts + k * P
        e = st - pred
        a = e if e >= 0.0 else -e
        self.scatter += 0.05 * (a - self.scatter)
        self.n_far = self.n_far + 1 if a > 3.0 * P else 0
        if self.n_far >= 3:                 # the sender's rate changed: learnt afresh
            return self._restart(st)
        t = pred + self.g1 * e
        self.period = (st - self.raw0) / self.k_tot
        if t > st:
            t = st
        if t < self.ts:
            t = self.ts
        return t

    def _restart(self, st: float) -> float:
        self.raw0, self.k_tot, self.n_far, self.scatter = st, 0.0, 0, 0.0
        return st

    def add(self, st: float, y: float) -> None:
        if self.n:
            if st < self.raw:
                return
            ts = self._time(st) if self.g1 > 0.0 else st      # (the stamp filter off: the stamp itself)
            h = ts - self.ts
            if h >= self.h_min and h > 0.0:
                s = (y - self.y) / h
                self.tb, self.yb = ts, y
            elif self.n > 1 and ts - self.ts0 >= self.h_min:
                s = (y - self.y0) / (ts - self.ts0)
                self.tb, self.yb = ts, y
            elif ts - self.tb >= self.h_min and ts > self.tb:
                # samples faster than h_min / 2 (1 ms): over the last sample a slope was taken at
                s = (y - self.yb) / (ts - self.tb)
                self.tb, self.yb = ts, y
            else:
                s = self.slope
            self.slope += self.alpha * (s - self.slope) if self.n > 1 else s
            self.ts0, self.y0 = self.ts, self.y
        else:
            ts = st
            self.raw0 = st
            self.tb, self.yb = st, y
        self.raw = st
        self.ts, self.y = ts, y
        self.n += 1

    def at(self, t: float) -> float:
        return self.y + self.slope * (t - self.ts + self.delay)


class ImprovedObserver(Observer):
    variant = "improved"

    def __init__(self, cal, dt: float):
        Observer.__init__(self)
        d, im = cal.driveline, cal.improved
        self.ratios = [float(r) for r in d.gear_ratios]
        self.n_gears = len(self.ratios)
        self.i_f, self.r_w, self.k_o, self.b_o = d.i_f, d.r_w, d.k_o, d.b_o
        self.J_e, self.J_t, self.J_v = d.J_e, d.J_t, cal.J_v
        self.J_o = [cal.J_o_gear(g) for g in range(1, self.n_gears + 1)]
        self.wheel_a, self.wheel_b = wheel_indices(cal)
        if not cython.compiled:
            self.touch = [0] * N_MEAS
        for i in range(N_MEAS):
            self.touch[i] = 0
        self.touch[OMEGA_E] = TOUCH_TRACK
        self.touch[OMEGA_T] = TOUCH_TRACK | TOUCH_TURB | TOUCH_MODE
        self.touch[OMEGA_S1] = TOUCH_TRACK | TOUCH_MODE
        self.touch[OMEGA_S2] = TOUCH_TRACK | TOUCH_MODE
        self.touch[OMEGA_OUT] = TOUCH_TRACK | TOUCH_OUT
        self.touch[GEAR_ACTUAL] = TOUCH_MODE
        self.touch[GEAR_TARGET] = TOUCH_MODE
        self.touch[self.wheel_a] = TOUCH_WHEEL
        self.touch[self.wheel_b] = TOUCH_WHEEL
        self.required = (OMEGA_E, OMEGA_T, OMEGA_S1, OMEGA_S2, OMEGA_OUT, self.wheel_a, self.wheel_b,
                         GEAR_ACTUAL, GEAR_TARGET)
        # designed settling of the UIO pair (2 % settling 4/(zeta w)); the twist loop's settling is not a
        # timer but its own residual (ok_o, _validity_o)
        self.settle_time = max(cal.validity.settle_time, 4.0 / (im.zeta_c * im.omega_n_c))
        va = cal.validity
        self.res_abs, self.res_rel = va.residual_T_o, va.residual_T_o_rel
        self.w_res = va.omega_residual
        self.open_max = va.open_loop_max
        self.beta_settle = va.scale_bias_settle
        # what "valid" claims of the split (_validity): |error| of each clutch's torque <= claim_fraction x the
        # largest of it claimed so far (its scale), at least claim_floor
        self.claim_frac, self.claim_floor = va.claim_fraction, va.claim_floor
        self.peak_1 = self.peak_2 = 0.0
        # ... and in a shift the split's own 1-sigma (_split_sigma): T_c's lag against T_o's, the shaft stiffness
        self.split_tau, self.stiff_tol = va.split_timing_uncertainty, va.stiffness_tolerance
        # what a valid T_L claims (_validity, ok_L): eq. (22)'s J_v domega_w with the car's mass known only to
        # load_mass_tolerance (passengers, cargo) must stay within the claim of T_L's own scale
        self.load_mass_tol = va.load_mass_tolerance
        self.peak_L = 0.0
        # what a valid T_c claims (_validity, ok_m): the 1-sigma of T_t from the converter map's tolerances at
        # the operating point (sig_t, _map_sigma) times claim_sigmas stays within the claim of T_c's scale (the
        # largest |T_c| with the UIO converged so far), at least claim_floor; 0: not checked
        self.claim_sigmas = va.claim_sigmas
        self.tol_map, self.tol_map_c = va.converter_tolerance, va.converter_tolerance_coast
        self.peak_c = self.peak_o = 0.0
        self.n_uio_min = 3          # UIO corrections after (re)initialisation before T_c is claimed
        # from a start or reset T_o is claimed no earlier than the twist loop's designed 2 % settling: its
        # residual cannot see an error of the reference itself (T_c_hat, J_o domega_o at a launch), which
        # the loop averages only over its own time constant; after a gap the residual alone decides
        self.settle_o = 4.0 / (im.zeta_o * im.omega_n_o)
        self.tc = ConverterMap(cal)
        self.uio = LumpedClutchUIO(d.J_t, im.omega_n_c, im.zeta_c)
        self.w_c, self.z_c = im.omega_n_o, im.zeta_o     # twist PI loop
        self.w_L = im.omega_n_L
        self.e_clip = im.twist_error_clip
        self.w_beta = im.omega_n_beta
        self.w_low = im.omega_low
        self.w_low_loop = im.omega_low_loop
        self.freeze_in_shift = im.freeze_twist_loop_in_shift
        self.slip_lock = im.slip_lock
        self.beta_max = im.scale_bias_limit
        self.use_ecu = im.use_engine_torque
        self.ecu_rate = im.ecu_rate
        self.kappa_lim = im.kappa_limit
        self.sr_max_ecu = im.ecu_max_speed_ratio
        s_m, s_e = im.map_uncertainty, im.ecu_uncertainty
        self.w_ecu = s_m * s_m / (s_m * s_m + s_e * s_e) if s_m + s_e > 0 else 0.0
        s_c = im.map_uncertainty_coast
        self.w_ecu_c = s_c * s_c / (s_c * s_c + s_e * s_e) if s_c + s_e > 0 else 0.0
        self.ecu_rate_coast = im.ecu_rate_coast
        self.kappa_lim_c = im.kappa_limit_coast
        # engine-side balance fused with the map (eq. 1 with eq. 8), each weighted by its own variance
        self.fusion = bool(im.ecu_fusion)
        self.fusion_c = self.fusion or bool(im.ecu_fusion_coast)     # ... on the coast branch (SR > 1) only
        self.s_map, self.s_map_c = im.fusion_map_uncertainty, im.fusion_map_uncertainty_coast
        self.s_gain = s_e
        self.s_bias = im.ecu_bias_uncertainty
        self.s_inertia = im.ecu_inertia_uncertainty
        self.ecu_lag = im.ecu_lag
        self.s_lag = im.ecu_lag_uncertainty
        self.s_sr = im.map_speed_ratio_uncertainty
        self.s_time = im.map_timing_uncertainty
        self.fuse_rate = im.ecu_fusion_rate
        # coast-branch scale learnt per speed-ratio node (the map's error there is one of shape, not a
        # single scale): the calibration's SR nodes >= 1, continued at its last spacing up to SR 2
        sr_c = [s for s in self.tc.nodes() if s >= 1.0] or [1.0]
        step = (sr_c[-1] - sr_c[-2]) if len(sr_c) > 1 else 0.1
        while sr_c[-1] < 2.0:
            sr_c.append(sr_c[-1] + step)
        self.sr_c = sr_c
        self.coast_iw2 = 0.5 / COAST_SR_WIDTH ** 2
        # ---- online adaptation (issue 13; estimator/kernel/adaptation.py, docs/observers.md "Adaptation"):
        #      kappa(SR) per node of both branches from the output side, the ECU torque's gain and bias
        ad = cal.adaptation
        self.adapt_on = ad.enabled
        self.adapt_kappa = ad.enabled and ad.apply_converter     # the learnt kappa used in T_t
        self.conv = ConverterScales([s for s in self.tc.nodes() if s < 1.0] + sr_c, ad.kappa_sigma,
                                    ad.kappa_walk, ad.offset_walk, ad.kappa_limit, ad.wheel_scale_sigma,
                                    im.scale_bias_limit, SKEW_SIGMA)
        self.ecu_ad = EngineTorqueBias(ad.ecu_gain_sigma, ad.ecu_bias_sigma, ad.ecu_gain_walk, ad.ecu_bias_walk)
        self.ad_interval, self.ad_r_abs, self.ad_r_rel = ad.min_interval, ad.noise_abs, ad.noise_rel
        self.ad_ecu_accel, self.ad_ecu_r = ad.ecu_max_engine_accel, ad.ecu_noise
        self.ad_s_gain, self.ad_s_map, self.ad_s_stiff = ad.ecu_gain_sigma, ad.map_level_sigma, ad.stiffness_sigma
        ve = cal.vehicle
        self.road = RoadLoad(ve.m_v, ad.mass_sigma * ve.m_v, ve.K_rr, ad.grade_sigma, ad.grade_walk,
                             ad.grade_accel_filter, ad.road_filter, ad.road_interval)
        self.J_w, self.c_aero = d.J_w, 0.5 * ve.rho_air * ve.C_d * ve.A_f
        self.rl_r_abs, self.rl_r_rel, self.rl_brake = ad.road_noise_abs, ad.road_noise_rel, ad.brake_pressure_max
        # clutch friction scales against the TCU's commanded torque (optional input: _adapt_clutch)
        self.fric = ClutchFriction(ad.clutch_sigma, ad.clutch_walk, ad.clutch_limit, ad.clutch_lag,
                                   ad.clutch_noise_abs, ad.clutch_noise_rel, ad.clutch_min_torque, ad.clutch_settle)
        self.fric_slip = ad.clutch_slip_min
        self.fric_on = False        # the bus carries both clutch commands (configure)
        self.fric_split_cal = ad.clutch_split_prior     # ... and they are a source of the split (_split_prior)
        self.fric_split = False
        self.T_c1_eq = 0.0
        self.d_pt = self.d_w = 0.0          # the bus's sensor latencies: configure()
        self.track_mask = (1 << N_TRACKS) - 1   # the speed channels the bus carries (bit per track)
        self.settle_uio = max(cal.validity.settle_time, 4.0 / (im.zeta_c * im.omega_n_c))
        self.slope_alpha_pt, self.slope_alpha_w = im.slope_filter_powertrain, im.slope_filter_wheels
        self.h_min = im.slope_min_interval
        self.g_stamp = im.stamp_filter
        self.reset()

    def configure(self, bus, has_out: bool, has_gears: bool) -> None:
        """The bus's sensor latencies (signal map [delays]) and what it carries: without the output side
        the twist state is not run (T_o, T_L, the split stay 0) and the settling is the UIO's alone; the
        input-shaft speeds, when absent, are not waited for (slips unknown: a shift is split by eqs. 16-17)."""
        Observer.configure(self, bus, has_out, has_gears)
        self.d_pt, self.d_w = bus.delay_powertrain, bus.delay_wheels
        mask = 0
        for j in range(N_TRACKS - 1):
            if j in bus.available and (has_out or j != OMEGA_OUT):
                mask |= 1 << j
        if has_out:
            mask |= 1 << TR_WHEEL
        self.track_mask = mask
        self.fric_on = self.adapt_on and CLUTCH_CMD1 in bus.available and CLUTCH_CMD2 in bus.available
        self.fric_split = self.fric_on and self.fric_split_cal
        if not has_out:
            self.settle_time = self.settle_uio
        self.reset()

    @classmethod
    def from_calibration(cls, cal, dt: float) -> "ImprovedObserver":
        return cls(cal, dt)

    def reset(self) -> None:
        self.uio.reset()
        self.conv.restart()         # adaptation: the open-loop twist restarts, what was learnt is kept
        self.road.restart()
        self.fric.restart()
        self.tr = [Track(self.slope_alpha_pt, self.d_pt, self.h_min, self.g_stamp) for _ in range(N_TRACKS - 1)]
        self.tr.append(Track(self.slope_alpha_w, self.d_w, self.h_min, self.g_stamp))
        self.tr_e, self.tr_t, self.tr_s1, self.tr_s2 = self.tr[OMEGA_E], self.tr[OMEGA_T], self.tr[OMEGA_S1], \
            self.tr[OMEGA_S2]
        self.tr_o, self.tr_w = self.tr[OMEGA_OUT], self.tr[TR_WHEEL]
        self.init = False
        self.t_uio = 0.0          # time of the UIO's last correction (its state refers to it)
        self.T_t = 0.0            # turbine torque held since then
        # twist state at anchor time t_a: dtheta (rad), speeds a_* and slopes b_* (time-aligned)
        self.t_a = 0.0
        self.dth = 0.0
        self.a_o = self.b_oo = self.a_w = self.b_ww = 0.0
        self.beta = 0.0           # wheel-speed scale bias: omega_w,meas = (1 + beta) omega_w
        self.t_beta = 0.0         # time the bias has been learning (s)
        self.b_sxx = self.b_sxy = 0.0   # its forgetting least-squares sums
        self.t_L = 0.0            # time the load torque has been averaging (s)
        self.a_L = 0.0            # domega_w as it is in T_L (the same filter): its inertia term is J_v a_L
        self.n_uio = 0            # UIO corrections since initialisation
        self.res_o = 0.0          # low-passed twist-loop residual T_ref - T_o_hat (N m), signed
        self.res_mag = 0.0        # ... and its magnitude (with res_o: gates the wheel-speed bias)
        self.res_lim = 0.0        # its validity band at the last reference
        self.t_closed = 0.0       # time of the last closed-loop twist update
        self.t_init = 0.0         # time of the (re)initialisation
        self.ok_o_state = False   # T_o converged (hysteresis state)
        self.need_ref = False     # an input of T_o had a gap: the loop must confirm T_o first
        self.n_reseed = 0         # twist re-seeded from the reference (diagnostics)
        self.drift = 0.0          # residual twist-rate drift (rad/s) learnt by the PI loop
        self.tw_rate = self.tw_slope = 0.0
        self.low = False
        self._t_beta_last = 0.0
        self.kappa = 1.0          # converter capacity correction used (fused)
        self.kappa_ecu = 1.0      # what the ECU torque alone says
        self.kappa_c = self.kappa_ecu_c = 1.0   # the same for the coast branch (SR > 1), at the last point
        self.kappa_ecu_cn = [1.0] * len(self.sr_c)   # ... per coast SR node (what the ECU says there)
        self.prior_cn = [1.0] * len(self.sr_c)       # ... and the map's share left in it (1: not learnt yet)
        self.sig_t = 0.0          # 1-sigma of T_t from the converter map's tolerances (N m): _map_sigma
        self.sig_p = 0.0          # ... of the fused pump torque (_fused_pump)
        self.ok_m = True          # T_c's claim holds against sig_t (_validity)
        self.sig_ref = 0.0        # 1-sigma of the twist loop's reference i_f i T_c from sig_t, at the loop's bandwidth
        self.a_lag = 0.0          # the map's engine torque T_p,map + J_e domega_e through the ECU's lag
        self.d_p = 0.0            # the ECU's view of the map's pump-torque error (low-passed)
        self.w_fuse = 0.0         # the ECU's weight at the last point
        self.q_ecu = 0.0          # ... and the share of the live balance's variance that is the ECU's own
        self.n_fuse = 0           # ECU samples fused since the (re)start
        self.T_L = 0.0
        self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = MODE_UNKNOWN, 0.0, 0.0, False
        self.pair_ia = self.pair_ib = 0.0   # the shift's pair (clutch 1's, clutch 2's ratio) while one is pending
        self.pending = False      # a shift pending and the current gear's clutch carrying all of T_c (_set_mode)
        self.rate_c = 0.0         # dT_c_hat/dt, low-passed at SPLIT_RATE_TAU (N m/s)
        self.T_c_cl = self.u_cl = 0.0   # T_c_hat and (T_o_hat + J_o domega_o)/i_f where the twist loop last closed
        self.sig_s = 0.0          # the split's 1-sigma at the last step (_split_sigma; diagnostics)
        self._J_o_now = self.J_o[0]
        self.shifting = False
        self._t_ref_last = self._t_L_last = 0.0
        self.clear_output()

    # ------------------------------------------------------------------ events
    def _set_mode(self, v) -> None:
        """Which clutch carries T_c: mode_kind MODE_CLUTCH1 / MODE_CLUTCH2 (all of it), MODE_SPLIT (torque
        phase), MODE_UNKNOWN (no gear known); mode_ia the carrier's (or clutch 1's) ratio, mode_ib clutch 2's
        in a split."""
        ga, gt = v[GEAR_ACTUAL], v[GEAR_TARGET]
        n = self.n_gears
        g_a = int(ga) if ga == ga else 0
        g_t = int(gt) if gt == gt else 0
        if not 1 <= g_a <= n:
            if 1 <= g_t <= n:
                g_a = g_t
            else:
                self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = MODE_UNKNOWN, 0.0, 0.0, False
                self.pair_ia = self.pair_ib = 0.0
                self.pending = False
                return
        if not 1 <= g_t <= n:
            g_t = g_a
        self.pending = False
        w_t = self.tr_t.y
        slip1, slip2 = w_t - self.tr_s1.y, w_t - self.tr_s2.y
        c_off = 1 if g_a % 2 else 2
        i = self.ratios
        if g_t == g_a or g_t % 2 == g_a % 2:
            self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = c_off, i[g_a - 1], 0.0, True
            self.pair_ia = self.pair_ib = 0.0
            return
        c_on = 3 - c_off
        g1, g2 = (g_a, g_t) if c_off == 1 else (g_t, g_a)
        self.pair_ia, self.pair_ib = i[g1 - 1], i[g2 - 1]
        lock = self.slip_lock
        sgn_c = 1.0 if self.uio.T_c_hat >= 0.0 else -1.0
        # a clutch can carry T_c if it is locked or slips in the direction of T_c (a slipping clutch's
        # torque has the sign of its slip); a released one carries nothing
        s_off = slip1 if c_off == 1 else slip2
        s_on = slip1 if c_on == 1 else slip2
        off_can = abs(s_off) < lock or s_off * sgn_c > 0.0
        on_can = abs(s_on) < lock or s_on * sgn_c > 0.0
        if on_can and not off_can:
            self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = c_on, i[g_t - 1], 0.0, True
            return
        if off_can and not on_can:
            # the on-coming clutch slips against T_c. With the off-going one still locked (before the torque
            # phase) it may be filling, and in an upshift against T_c (a coast upshift) it is applied to pull
            # the input shaft down to the new gear: either way it carries torque of its own slip's sign, and
            # that it carries nothing is claimed only as far as the split can tell (_validity: the split's
            # 1-sigma within the claim). A downshift's on-coming clutch against T_c (the inertia phase of a
            # power-on downshift) is released until it synchronises.
            self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = c_off, i[g_a - 1], 0.0, True
            self.pending = abs(s_off) < lock or g_t > g_a
            return
        # both can (torque phase of an up- or downshift) or neither (transient): eqs. (16)-(17)
        self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = MODE_SPLIT, i[g1 - 1], i[g2 - 1], True

    def _J_o_of(self, v) -> float:
        g = v[GEAR_ACTUAL]
        gi = int(g) if g == g else 0
        return self.J_o[gi - 1] if 1 <= gi <= self.n_gears else self.J_o[0]

    def _set_twist_rate(self) -> None:
        """Twist rate of eq. (23) from the aligned speeds; below w_low (ABS speeds unreliable near
        standstill) the twist is held and only the PI loop moves it."""
        self.low = abs(self.a_o) < self.w_low or abs(self.a_w) < self.w_low
        if self.low:
            self.tw_rate = self.tw_slope = 0.0
        else:
            self.tw_rate, self.tw_slope = self.a_o - self.a_w, self.b_oo - self.b_ww

    def _twist_angle(self, t: float) -> float:
        """dtheta at time t from the anchor (closed form: constant slopes up to TWIST_HORIZON, then the
        rate reached there)."""
        tau = t - self.t_a
        ts = tau if tau < TWIST_HORIZON else TWIST_HORIZON
        r = self.tw_rate + self.drift
        return self.dth + ts * (r + 0.5 * self.tw_slope * ts) + (tau - ts) * (r + self.tw_slope * ts)

    def _events(self, meas: Measurements) -> None:
        v, st = meas.value, meas.stamp
        t = meas.t
        tr = self.tr
        mask = 0
        for j in range(meas.n_new):
            i = meas.new[j]
            c = self.touch[i]
            if c & TOUCH_TRACK:
                tk = tr[i]              # (compiled: a Track, so add() is a C call)
                tk.add(st[i], v[i])
            mask |= c
        w_new = mask & TOUCH_WHEEL
        o_new = mask & TOUCH_OUT
        t_new = mask & TOUCH_TURB
        if self.init and not mask & RELEVANT:
            return                  # engine/chassis frame only: the trackers are all that changes
        a, b = self.wheel_a, self.wheel_b
        if w_new:
            self.tr_w.add(max(st[a], st[b]), 0.5 * (v[a] + v[b]) / self.r_w)
        if not self.init:
            if self._all_tracked() and (v[GEAR_ACTUAL] == v[GEAR_ACTUAL] or not self.has_gears):
                self._initialise(meas)
            return
        to, tw = self.tr_o, self.tr_w
        inv_fd = 1.0 / self.i_f
        if o_new or w_new:
            # ---- move the twist anchor to t, then take the new speeds
            d_th = self._twist_angle(t)
            if self.adapt_on:
                self._open_twist(t, d_th)
            self.dth = d_th
            self.t_a = t
            self.a_o, self.b_oo = to.at(t) * inv_fd, to.slope * inv_fd
            scale = 1.0 / (1.0 + self.beta)
            self.a_w, self.b_ww = tw.at(t) * scale, tw.slope * scale
            self._set_twist_rate()
            if self.low and self.adapt_on:
                self.conv.restart()         # the twist is held near standstill: theta_ol restarts
        # ---- UIO on a turbine-speed sample (eq. 14), at the sample's own (delay-compensated) time
        if t_new:
            tt = self.tr_t
            ts = tt.ts - tt.delay
            h = ts - self.t_uio
            if h > 0.0:
                tc0 = self.uio.T_c_hat
                self.uio.predict(h, self.T_t)
                self.uio.correct(tt.y, h)
                # dT_c_hat/dt low-passed (the split's timing term, _split_sigma)
                g = h / SPLIT_RATE_TAU
                self.rate_c += (g if g < 1.0 else 1.0) * ((self.uio.T_c_hat - tc0) / h - self.rate_c)
                # after a gap (inputs back within the hold) T_c is claimed again after n_uio_min corrections
                h_t = meas.h_avg[OMEGA_T]
                self.n_uio = 1 if h_t > 0.0 and h > GAP_FACTOR * h_t else self.n_uio + 1
                self.t_uio = ts
                self.T_t = self._turbine_torque(ts, v, h)
                if self.fric_on:
                    self._adapt_clutch(meas, ts)
        if mask & TOUCH_MODE:       # gears, slips or the sign of T_c may have changed
            self._set_mode(v)
            self._J_o_now = self._J_o_of(v)
            self.shifting = v[GEAR_ACTUAL] != v[GEAR_TARGET]
        carrier = self.mode_kind == MODE_CLUTCH1 or self.mode_kind == MODE_CLUTCH2
        # ---- wheel-speed scale bias straight from the time-aligned speed ratio, outside shifts (the
        #      twist rate then averages to zero; in a shift it is dT_o/dt / k_o, not a bias)
        #      and not while the shaft oscillates against eq. (21)'s steady reference (a start in motion,
        #      winding up): the loop residual is then large in magnitude (over twice its band) but not
        #      in its mean; a bias shows as a residual of one sign
        if (w_new and self.a_o > 5.0 and carrier and not self.shifting
                and (self.res_mag <= 2.0 * self.res_lim or abs(self.res_o) >= 0.7 * self.res_mag)):
            h = tw.ts - self._t_beta_last
            self._t_beta_last = tw.ts
            if 0.0 < h < 0.2:
                # least squares of omega_w,meas = (1 + beta) omega_o with exponential forgetting at
                # w_beta, from the first locked-gear sample on (no single ratio sets the bias: in a start
                # in motion the shaft may still be winding up; issue 11 cause 2), weighted by omega_o^2
                # (the ratio is noisiest at low speed)
                x = to.at(t) * inv_fd
                lam = 1.0 - h * self.w_beta
                lam = lam if lam > 0.0 else 0.0
                self.b_sxx = lam * self.b_sxx + h * x * x
                self.b_sxy = lam * self.b_sxy + h * x * (tw.at(t) - x)
                self.t_beta += h
                r = self.b_sxy / self.b_sxx
                bm = self.beta_max
                self.beta = -bm if r < -bm else (bm if r > bm else r)
        else:
            self._t_beta_last = tw.ts
        # ---- PI loop on the twist offset and a residual twist-rate drift, when T_in is known (eq. 21)
        if o_new and carrier and not (self.shifting and self.freeze_in_shift) and self._ref_fresh(meas):
            T_in = self.i_f * self.mode_ia * self.uio.T_c_hat
            T_ref = T_in - self._J_o_now * self.b_oo
            T_o = self.k_o * self.dth + self.b_o * self.tw_rate
            e = T_ref - T_o
            # where the loop last closed: the split's errors common to T_c and T_o cancel against these
            self.T_c_cl, self.u_cl = self.uio.T_c_hat, (T_o + self._J_o_now * self.b_oo) * inv_fd
            h = max(1e-4, min(0.05, to.ts - self._t_ref_last))
            self._t_ref_last = to.ts
            # the reference's own uncertainty (T_c's map sigma through the gear), followed at the loop's bandwidth:
            # the loop makes T_o agree with T_ref, its residual cannot see an error of T_ref (ok_o, _validity)
            g = h * self.w_c
            self.sig_ref += (g if g < 1.0 else 1.0) * (self.i_f * self.mode_ia * self.sig_t - self.sig_ref)
            if self._validity_o(e, T_ref, h, t):
                e = 0.0             # re-seeded from the reference
            lim = self.e_clip + 0.2 * abs(T_ref)        # Huber clip: T_c_hat lags in transients
            e = -lim if e < -lim else (lim if e > lim else e)
            if self.low:       # near standstill: the reference alone, faster
                self.dth += min(1.0, h * self.w_low_loop) * e / self.k_o
                self.drift = 0.0
            else:
                self.dth += h * 2.0 * self.z_c * self.w_c * e / self.k_o
                self.drift += h * self.w_c ** 2 * e / self.k_o
        if o_new and carrier and self.adapt_on:
            self._adapt(meas, t)
        # ---- load torque, eq. (22)
        if w_new:
            T_o = self.k_o * self.dth + self.b_o * self.tw_rate
            h = tw.ts - self._t_L_last
            self._t_L_last = tw.ts
            if 0.0 < h < 0.2:
                target = T_o - self.J_v * self.b_ww
                # growing-memory mean over the first 1/w_L of samples (its start value, the steady
                # assumption, is wrong when the drive starts accelerating), then the low-pass
                self.t_L += h
                g = h / self.t_L
                g2 = h * self.w_L
                g = min(1.0, g if g > g2 else g2)
                self.T_L += g * (target - self.T_L)
                self.a_L += g * (self.b_ww - self.a_L)
            if self.adapt_on:
                self._adapt_road(meas, t, h)

    def _ref_fresh(self, meas: Measurements) -> bool:
        """The eq. (21) reference's inputs are not overdue: T_c (engine, turbine), the clutch structure
        (input shafts, gears); otherwise the twist runs open loop (coasting through a short gap)."""
        return not (meas.late(OMEGA_T) or meas.late(OMEGA_E) or meas.late(OMEGA_S1) or meas.late(OMEGA_S2)
                    or meas.late(GEAR_ACTUAL))

    def _validity_o(self, e: float, T_ref: float, h: float, t: float) -> bool:
        """T_o's convergence from the twist loop's own residual e = T_ref - T_o_hat (eq. 21 vs eq. 23):
        low-passed (signed: the shaft's oscillation, which T_ref's steady form does not see, averages
        out), inside res_abs + res_rel |T_ref| to become valid, outside twice that to become invalid; the
        wheel-speed bias must have learnt for scale_bias_settle first (a start in motion).

        A residual beyond RESEED_FACTOR bands, low-passed and instantaneous, means the twist has lost its
        integration constant (a glitch of the speeds, a start far from the steady assumption): the twist
        is re-seeded from the reference as at initialisation (eq. 21 steady form) and has to show its
        convergence again. Returns True when it re-seeded."""
        lim = self.res_abs + self.res_rel * abs(T_ref)
        big = RESEED_FACTOR * lim
        if abs(e) > big and abs(self.res_o) > big:
            self.dth = (T_ref - self.b_o * self.tw_rate) / self.k_o     # (the learnt drift is kept)
            self.res_o = self.res_mag = 4.0 * lim
            self.res_lim = lim
            self.ok_o_state = False
            self.need_ref = False
            self.n_reseed += 1
            self.t_closed = t
            return True
        g = min(1.0, h * self.w_res)
        self.res_mag += g * (abs(e) - self.res_mag)
        if self.need_ref:               # after a gap: the filter restarts at the residual seen now
            self.need_ref = False
            self.res_o = e
            self.ok_o_state = False
        else:
            self.res_o += g * (e - self.res_o)
        self.res_lim = lim
        a = abs(self.res_o)
        if self.ok_o_state:
            self.ok_o_state = a <= 2.0 * lim
        else:
            self.ok_o_state = (a <= lim and (self.t_beta >= self.beta_settle or self.low)
                               and t - self.t_init >= self.settle_o)
        self.t_closed = t
        return False

    def _all_tracked(self) -> bool:
        """Every speed channel the bus carries has had a sample."""
        for j in range(N_TRACKS):
            if self.track_mask >> j & 1 and not self.tr[j].n:
                return False
        return True

    def _turbine_torque(self, t: float, v, h: float) -> float:
        """T_t of eq. (8) at time t: TR times the pump torque fused from the map and the engine balance
        (eq. 1, _fused_pump), the map being the learnt kappa(SR) C n_e^2 where the adaptation has learnt it;
        ecu_fusion = false: the former capacity scale kappa learnt slowly from the ECU torque."""
        te, tt = self.tr_e, self.tr_t
        w_e, w_t = te.at(t), tt.at(t)       # t is a physical (delay-compensated) time
        dsr = (tt.slope * w_e - w_t * te.slope) / (w_e * w_e) if w_e > 1.0 else 0.0    # dSR/dt
        self.tc.point(w_e, w_t)
        T_p_map, TR, sr = self.tc.T_p, self.tc.TR, self.tc.SR
        coast = sr > 1.0
        fuse = self.fusion or (coast and self.fusion_c)
        if not fuse and self.use_ecu and abs(te.slope) < 400.0 and (self.mode_kind == MODE_CLUTCH1
                                                       or self.mode_kind == MODE_CLUTCH2):
            T_ecu = v[T_E_ECU]
            T_p_ecu = T_ecu - self.J_e * te.slope          # eq. (1)
            lim = self.kappa_lim
            if coast:
                # coast branch (turbine drives the pump): its map is a guess, the ECU's drag estimate
                # is the better source -> separate scale, its own weight, learnt per SR node: the map's
                # error there is one of shape (a scale learnt at idle, SR 1.4, is not the one of a
                # rev-matching blip at SR 1.1-1.3); each node moves towards the ECU's ratio with a
                # Gaussian weight of its SR distance, the scale used is interpolated between the nodes
                if T_ecu == T_ecu:
                    self._learn_coast(sr, T_p_map, T_p_ecu, h * self.ecu_rate_coast)
            elif T_ecu == T_ecu and T_ecu > 30.0 and T_p_map > 30.0 and sr < self.sr_max_ecu:
                r = max(1.0 - lim, min(1.0 + lim, T_p_ecu / T_p_map))
                self.kappa_ecu += min(1.0, h * self.ecu_rate) * (r - self.kappa_ecu)
                # fuse map (prior 1 +- s_map) and ECU (kappa_ecu +- s_ecu): inverse-variance weight
                self.kappa = 1.0 + self.w_ecu * (self.kappa_ecu - 1.0)
        s_m = self.s_map_c if coast else self.s_map
        adapted = False
        if self.adapt_kappa:        # adaptation: kappa(SR) learnt from the output side, applied only where
            s_k = self.conv.sigma_at(sr)            # its node has learnt (elsewhere as without adaptation)
            if s_k < LEARNT_SHARE * self.conv.sigma0:
                k = self.conv.kappa(sr)
                if not fuse:
                    # T_c's validity (ok_m): the learnt kappa's sigma and its level, at most the map's tolerance
                    s_k = sqrt(s_k * s_k + self.ad_s_map * self.ad_s_map)
                    s_t = self.tol_map_c if coast else self.tol_map
                    self._map_sigma(k * T_p_map, TR, s_k if s_k < s_t else s_t, k, dsr)
                    return k * T_p_map * TR
                # the learnt map, as uncertain as kappa there and its level (the output side reads torque
                # through the shaft's stiffness: ConverterScales.level), at most the map's prior
                T_p_map = k * T_p_map
                s_k = sqrt(s_k * s_k + self.ad_s_map * self.ad_s_map)
                s_m = s_k if s_k < s_m else s_m
                adapted = True
        if fuse:
            if coast and not self.fusion and not adapted:
                # coast (ecu_fusion_coast): the map is the per-node coast scale learnt from the ECU's drag at a
                # steady engine, k(SR) C n_e^2, whose error is the map's share r left at this SR plus (1 - r)
                # of the ECU's own gain/bias error, common with the live balance's (_fused_pump)
                r = self._coast_scale(sr)
                k = self.kappa_c = self.kappa_ecu_c
                T_ecu = v[T_E_ECU]
                T_p = self._fused_pump(k * T_p_map, te.slope, T_ecu, h, s_m, dsr, r, k)
                if (T_ecu == T_ecu and self.use_ecu and (self.mode_kind == MODE_CLUTCH1
                                                         or self.mode_kind == MODE_CLUTCH2)):
                    # each drag sample weighted by the share of its variance that is the ECU's own (a steady
                    # engine): J_e's error times domega_e and the lag do not enter the learnt scale
                    self._learn_coast(sr, T_p_map, T_ecu - self.J_e * te.slope, h * self.ecu_rate_coast * self.q_ecu)
            else:
                T_p = self._fused_pump(T_p_map, te.slope, v[T_E_ECU], h, s_m, dsr, 1.0, 1.0)
            self.sig_t = TR * self.sig_p if TR >= 0.0 else -TR * self.sig_p
            return TR * T_p
        if self.fusion_c:           # the balance's filter runs on the drive branch too (ready when SR crosses 1)
            self._fused_pump(T_p_map, te.slope, v[T_E_ECU], h, s_m, dsr, 1.0, 1.0)
        if coast:                   # the coast scale at this operating point
            # the map's share left at this SR (its tolerance) and the ECU's learnt one (gain and offset)
            r = self._coast_scale(sr)
            self.kappa_c = 1.0 + self.w_ecu_c * (self.kappa_ecu_c - 1.0)
            k = self.kappa_c * T_p_map
            k = k if k >= 0.0 else -k
            s_e = self.s_bias / k if k > 1.0 else self.s_bias
            s_e = sqrt(self.s_gain * self.s_gain + s_e * s_e)
            s_k = sqrt((r * self.tol_map_c) ** 2 + ((1.0 - r) * s_e) ** 2)
            self._map_sigma(self.kappa_c * T_p_map, TR, s_k, self.kappa_c, dsr)
            return self.kappa_c * T_p_map * TR
        self._map_sigma(self.kappa * T_p_map, TR, self.tol_map, self.kappa, dsr)
        return self.kappa * T_p_map * TR

    def _learn_coast(self, sr: float, T_p_map: float, T_p_ecu: float, g: float) -> None:
        """One ECU drag sample (eq. 1: T_p = T_e,ecu - J_e domega_e) for the coast scale's SR nodes: each node moves
        towards T_p_ecu / T_p_map with a Gaussian weight of its SR distance (COAST_SR_WIDTH), and the map's share
        left in it (prior_cn) falls by the same weight. g: the gain of this sample (rate x interval)."""
        if not (T_p_map < -10.0 and T_p_ecu < -5.0 and sr > 1.02):
            return
        lc = self.kappa_lim_c
        r = T_p_ecu / T_p_map
        r = 1.0 - lc if r < 1.0 - lc else (1.0 + lc if r > 1.0 + lc else r)
        kn = self.kappa_ecu_cn
        pn = self.prior_cn
        g = g if g < 1.0 else 1.0
        iw2 = self.coast_iw2
        for j in range(len(self.sr_c)):
            d = sr - self.sr_c[j]
            phi = exp(-d * d * iw2)
            if phi > 1e-3:
                kn[j] += g * phi * (r - kn[j])
                pn[j] *= 1.0 - g * phi

    def _map_sigma(self, T_p: float, TR: float, s_rel: float, k: float, dsr: float) -> None:
        """sig_t: the 1-sigma of T_t = TR T_p from the converter map's tolerances at this point (T_c's
        validity, ok_m): the capacity's relative tolerance s_rel ([validity] converter_tolerance, _coast; on the
        coast branch as much of it as the ECU's scale has not yet replaced at this SR, prior_cn, the rest the ECU's
        own gain and offset tolerance; where the adaptation has learnt kappa its sigma) and the speed ratio's error
        from the speeds' relative timing ([improved] map_timing_uncertainty x |dSR/dt|, a bias while SR moves)
        through the map's slope dT_p/dSR (steep near coupling). Not the SR's quantisation (the fusion's
        map_speed_ratio_uncertainty): that is zero-mean noise which does not persist as an error. dsr: dSR/dt."""
        e_sr = self.s_time * (dsr if dsr >= 0.0 else -dsr)
        a = s_rel * T_p
        b = e_sr * k * self.tc.dT_p
        s = sqrt(a * a + b * b)
        self.sig_t = TR * s if TR >= 0.0 else -TR * s

    def _fused_pump(self, T_p_map: float, acc_e: float, T_ecu: float, h: float, s_m: float, dsr: float,
                    r: float, k: float) -> float:
        """T_p from the converter map (eq. 8) and the engine-side balance (eq. 1, J_e domega_e = T_e - T_p with
        the ECU's T_e), each weighted by the inverse of its variance at this operating point.

        The ECU's torque lags the engine (its filter and the frame's latency), the speeds do not: the map's
        engine torque a = T_p,map + J_e domega_e goes through the same first-order lag (ecu_lag) before it
        is compared, so d = T_e,ecu - lag(a) is the ECU's view of the map's error (plus the ECU's own gain
        and bias, and J_e's error times domega_e), low-passed at fuse_rate. T_p = T_p,map + w d with
          var_map = (r s_map T_p,map)^2 + ((s_sr + s_time |dSR/dt|) k dT_p/dSR)^2
                    (the car's own curve; the speed ratio's error from the speeds' timing, steep near coupling)
          var_c   = (s_gain T_e,ecu)^2 + s_bias^2          (the ECU's gain and offset)
          var_j   = (s_J J_e domega_e)^2 + (s_lag (a - lag(a)))^2   (J_e's error, the lag: the live balance's own)
        The map may be a scale k learnt from the same ECU (the coast nodes): then it carries (1 - r) of the ECU's
        gain/bias error, common with the live balance's, and r of its prior (r = 1, k = 1: the map as such).
        Errors map = T + (1 - r) c + m, live = T + c + j; F = (1 - w) map + w live minimises
          var(F - T) = (1 - r (1 - w))^2 var_c + (1 - w)^2 var_map + w^2 var_j
        at w = (var_map - r (1 - r) var_c) / (var_map + var_j + r^2 var_c), in [0, 1] (r = 1: var_map / (var_map
        + var_ecu), var_ecu = var_c + var_j; r = 0: the learnt map alone, as uncertain as the ECU's gain/bias).
        So the ECU leads where the engine is steady and the map is steep or uncertain (near coupling, coast),
        the map where the engine accelerates fast (inertia phases: J_e's error) or the torque moves (lag).
        sig_p: that 1-sigma; q_ecu = var_c / (var_c + var_j), the share of the live balance's variance that is the
        ECU's own (1: a steady engine)."""
        if not (self.use_ecu and T_ecu == T_ecu):
            self.w_fuse = 0.0
            self.q_ecu = 0.0
            e_sr = self.s_sr + self.s_time * (dsr if dsr >= 0.0 else -dsr)
            self.sig_p = sqrt((r * s_m * T_p_map) ** 2 + (e_sr * k * self.tc.dT_p) ** 2 +
                              ((1.0 - r) * self.s_gain * T_p_map) ** 2 + (1.0 - r) ** 2 * self.s_bias * self.s_bias)
            return T_p_map
        je = self.J_e * acc_e
        a = T_p_map + je
        if self.n_fuse == 0:
            self.a_lag = a
            self.d_p = T_ecu - a
        else:
            g = 1.0 - exp(-h / self.ecu_lag) if self.ecu_lag > 0.0 else 1.0
            self.a_lag += g * (a - self.a_lag)
            g = h * self.fuse_rate
            self.d_p += (g if g < 1.0 else 1.0) * (T_ecu - self.a_lag - self.d_p)
        self.n_fuse += 1
        e_sr = self.s_sr + self.s_time * (dsr if dsr >= 0.0 else -dsr)
        vm = r * r * s_m * s_m * T_p_map * T_p_map + (e_sr * k * self.tc.dT_p) ** 2
        dl = a - self.a_lag
        vc = (self.s_gain * T_ecu) ** 2 + self.s_bias * self.s_bias
        vj = (self.s_inertia * je) ** 2 + (self.s_lag * dl) ** 2
        self.q_ecu = vc / (vc + vj) if vc + vj > 0.0 else 1.0
        if r >= 1.0:
            ve = vc + vj
            w = vm / (vm + ve) if vm + ve > 0.0 else 0.0
            self.sig_p = sqrt(vm * ve / (vm + ve)) if vm + ve > 0.0 else 0.0   # the fused estimate's 1-sigma
        else:
            den = vm + vj + r * r * vc
            w = (vm - r * (1.0 - r) * vc) / den if den > 0.0 else 0.0
            w = 0.0 if w < 0.0 else (1.0 if w > 1.0 else w)
            c = 1.0 - r * (1.0 - w)
            self.sig_p = sqrt(c * c * vc + (1.0 - w) * (1.0 - w) * vm + w * w * vj)
        self.w_fuse = w
        return T_p_map + w * self.d_p

    def _open_twist(self, t: float, d_th: float) -> None:
        """The adaptation's open-loop twist on the raw wheel speed, from the anchor to t: d_th - dth less
        the PI loop's drift, and the wheel speed's integral W (same closed form as _twist_angle)."""
        tau = t - self.t_a
        ts = tau if tau < TWIST_HORIZON else TWIST_HORIZON
        W = ts * (self.a_w + 0.5 * self.b_ww * ts) + (tau - ts) * (self.a_w + self.b_ww * ts)
        conv = self.conv
        conv.th_ol += d_th - self.dth - self.drift * tau - self.beta * W
        conv.omega_int += (1.0 + self.beta) * W

    def _adapt(self, meas: Measurements, t: float) -> None:
        """One step of the adaptation laws (docs/observers.md "Adaptation"): with the carrier clutch locked
        outside a shift and the eq. (21) inputs fresh, kappa(SR) from y = k_o theta_ol + b_o domega +
        J_o domega_o + i J_t domega_t = kappa(SR) i TR C n_e^2 + c; with the engine steady as well and
        kappa learnt at this SR, the ECU torque's gain and bias (eq. 1). Frozen otherwise."""
        if self.shifting or self.low or not self._ref_fresh(meas):
            return
        conv = self.conv
        if conv.offset_known and t - conv.t_last < self.ad_interval:
            return
        tt, te = self.tr_t, self.tr_e
        if self.mode_kind == MODE_CLUTCH1:
            j = OMEGA_S1
        else:
            j = OMEGA_S2
        if self.track_mask >> j & 1 and abs(tt.y - self.tr[j].y) >= self.slip_lock:
            return                  # the carrier slips: T_c is its friction, not T_t
        self.tc.point(te.at(t), tt.at(t))
        sr = self.tc.SR
        i = self.i_f * self.mode_ia
        u = i * self.tc.T_p * self.tc.TR
        y = (self.k_o * conv.th_ol + self.b_o * self.tw_rate + self._J_o_now * self.b_oo
             + i * self.J_t * tt.slope)
        r = self.ad_r_abs + self.ad_r_rel * abs(y)
        conv.update(t, sr, u, y, r * r, self.k_o, self.tr_w.at(t))
        T_ecu = meas.value[T_E_ECU]
        if (T_ecu == T_ecu and abs(te.slope) < self.ad_ecu_accel
                and conv.sigma_at(sr) < LEARNT_SHARE * conv.sigma0):
            r = self.ad_ecu_r
            self.ecu_ad.update(t, conv.scale(sr) * self.tc.T_p, T_ecu - self.J_e * te.slope, r * r)
        ekf = self.ecu_ad.kf
        conv.level(ekf.x[0], ekf.P[0] if ekf.n_upd else 0.0, self.ad_s_gain, self.ad_s_map, self.ad_s_stiff)

    def _adapt_clutch(self, meas: Measurements, t: float) -> None:
        """Clutch friction (docs/observers.md "Adaptation"; adaptation.ClutchFriction), on a turbine sample
        (the UIO's T_c at t): with both clutch commands fresh, the UIO converged and both clutches slipping
        (|slip| >= clutch_slip_min: neither carries an unknown locked torque), T_c = c_1 sgn(slip_1) L(cmd_1)
        + c_2 sgn(slip_2) L(cmd_2). Frozen otherwise (the settling restarts)."""
        fr = self.fric
        v = meas.value
        if (not meas.valid[CLUTCH_CMD1] or not meas.valid[CLUTCH_CMD2] or meas.late(CLUTCH_CMD1)
                or meas.late(CLUTCH_CMD2)):
            fr.t_u = -1.0               # the lag restarts from the next fresh command
            fr.restart()
            return
        fr.command(t, v[CLUTCH_CMD1], v[CLUTCH_CMD2])
        if self.n_uio < self.n_uio_min or (self.track_mask >> OMEGA_S1 & 3) != 3:
            fr.restart()
            return
        w_t = self.tr_t.y
        s1, s2 = w_t - self.tr_s1.y, w_t - self.tr_s2.y
        lim = self.fric_slip
        if abs(s1) < lim or abs(s2) < lim:
            fr.restart()
            return
        T_c = self.uio.T_c_hat
        a = T_c if T_c >= 0.0 else -T_c
        rel = self.sig_t * self.sig_t / (a * a) if a > self.sig_t else 1.0     # the map's share of T_c's variance
        fr.observe(t, T_c, 1.0 if s1 > 0.0 else -1.0, 1.0 if s2 > 0.0 else -1.0, rel)

    def _split_prior(self, t: float, T_c: float, T_c1: float, T_o: float) -> float:
        """T_c1 of a torque phase (eqs. 16-17) fused with the TCU's command (issue 13; docs/observers.md
        "Adaptation" item 5): a slipping clutch k carries c_k sgn(slip_k) L(cmd_k) (the friction law's learnt
        scale and lag), so with one of the pair slipping its torque is known from the command to the scale's
        1-sigma; eqs. 16-17 know it to T_o's and T_c's errors through 1/|i_1 - i_2| (their ill-conditioning).
        Fused by inverse variance; T_c1 unchanged without a fresh command or with neither clutch slipping."""
        fr = self.fric
        if fr.t_u < 0.0 or t - fr.t_u > 0.05:
            return T_c1
        w_t = self.tr_t.y
        s1, s2 = w_t - self.tr_s1.y, w_t - self.tr_s2.y
        lim = self.fric_slip
        if s1 >= lim or s1 <= -lim:
            u = fr.u1 if s1 > 0.0 else -fr.u1
            x = fr.kf.x[0] * u
            sc = fr.sigma(0)
        elif s2 >= lim or s2 <= -lim:
            u = fr.u2 if s2 > 0.0 else -fr.u2
            x = T_c - fr.kf.x[1] * u
            sc = fr.sigma(1)
        else:
            return T_c1
        r = fr.r_abs + fr.r_rel * (u if u >= 0.0 else -u)
        v_cmd = sc * sc * u * u + r * r
        d = self.mode_ia - self.mode_ib
        e_o = (self.res_abs + self.res_rel * (T_o if T_o >= 0.0 else -T_o)) / self.i_f
        e_c = self.mode_ib * (self.sig_t + fr.r_abs)
        v_split = (e_o * e_o + e_c * e_c) / (d * d)
        return T_c1 + v_split / (v_split + v_cmd) * (x - T_c1)

    def _adapt_road(self, meas: Measurements, t: float, h: float) -> None:
        """Road load (docs/observers.md "Adaptation"): on a wheel sample, with T_o converged, outside a
        shift, not braking (the brake pressure on the bus and below brake_pressure_max: a brake torque is
        not in eq. 22) and not near standstill, y = T_o - J_w domega_w - r_w F_aero = m r_w a_w + p r_w g.
        Frozen (its low-pass restarted) otherwise."""
        v = meas.value
        road = self.road
        pb = v[P_BRAKE]
        if (self.low or self.shifting or not self.ok_o_state or self.need_ref or not pb == pb
                or pb > self.rl_brake or meas.late(P_BRAKE) or not 0.0 < h < 0.2):
            road.restart()
            return
        a = self.r_w * self.b_ww
        vv = self.r_w * self.a_w
        y = self.k_o * self.dth + self.b_o * self.tw_rate - self.J_w * self.b_ww - self.r_w * self.c_aero * vv * abs(vv)
        r = self.rl_r_abs + self.rl_r_rel * abs(y)
        road.observe(t, y, vv, self.r_w, G, r * r)
        ax = v[A_X]
        if ax == ax and not meas.late(A_X):
            road.update_accel(h, ax, a, G)

    def _coast_scale(self, sr: float) -> float:
        """The coast scale the ECU's drag says at sr (kappa_ecu_c, interpolated between the SR nodes) and the
        returned share of the map's prior left in it there (prior_cn; 1: not learnt yet)."""
        i, w = self._coast_node(sr)
        kn, pn = self.kappa_ecu_cn, self.prior_cn
        self.kappa_ecu_c = kn[i] + w * (kn[i + 1] - kn[i])
        return pn[i] + w * (pn[i + 1] - pn[i])

    def _coast_node(self, sr: float) -> tuple:
        """Segment i and weight w of sr between the coast SR nodes (clamped at the ends)."""
        n = self.sr_c
        m = len(n)
        if sr <= n[0]:
            return 0, 0.0
        if sr >= n[m - 1]:
            return m - 2, 1.0
        i = 0                                   # bisect_right(n, sr) - 1
        while i + 1 < m and n[i + 1] <= sr:
            i += 1
        return i, (sr - n[i]) / (n[i + 1] - n[i])

    def _initialise(self, meas: Measurements) -> None:
        v = meas.value
        t = meas.t
        tt = self.tr_t
        self.t_uio = tt.ts - tt.delay
        self.mode_kind, self.mode_ia, self.mode_ib, self.mode_ok = MODE_CLUTCH1, self.ratios[0], 0.0, True
        self.T_t = self._turbine_torque(self.t_uio, v, 0.0)
        self.uio.init(tt.y, self.T_t)
        self._set_mode(v)
        self.t_a = t
        to, tw = self.tr_o, self.tr_w
        self.a_o, self.b_oo = to.at(t) / self.i_f, to.slope / self.i_f
        # the wheel-speed bias starts at 0 and is learnt from the first locked-gear samples on (a single
        # ratio at the start is not a bias: in motion the shaft may still be winding up; issue 11 cause 2);
        # the prior beta = 0 weighs as BETA_PRIOR_TIME s of samples at the current speed (forgotten as data)
        w0 = self.a_o if self.a_o > 10.0 else 10.0
        self.b_sxx = BETA_PRIOR_TIME * w0 * w0
        self.b_sxy = 0.0
        self.a_w, self.b_ww = tw.at(t) / (1.0 + self.beta), tw.slope / (1.0 + self.beta)
        self._set_twist_rate()
        # initial twist from the engine side, steady assumption
        kind = self.mode_kind
        T_in = self.i_f * self.mode_ia * self.uio.T_c_hat if kind == MODE_CLUTCH1 or kind == MODE_CLUTCH2 \
            else 0.0
        self.dth = (T_in - self.b_o * self.tw_rate) / self.k_o
        self.T_L = T_in
        self.a_L = 0.0
        self.res_o = 4.0 * (self.res_abs + self.res_rel * abs(T_in))   # not converged until shown
        self.sig_ref = self.i_f * self.mode_ia * self.sig_t if kind == MODE_CLUTCH1 or kind == MODE_CLUTCH2 \
            else 0.0
        self.res_mag = self.res_o
        self.ok_o_state = False
        self.t_closed = t
        self.t_init = t
        self._t_ref_last = to.ts
        self._t_L_last = self._t_beta_last = tw.ts
        self.init = True

    # ------------------------------------------------------------------ outputs
    def _output(self, t: float) -> None:
        """Estimates at step time t, from the state at the last event (closed form in t)."""
        uio = self.uio
        T_c = uio.T_c_hat
        g_t = (self.T_t - T_c) / self.J_t
        tau = t - self.t_a
        ts = tau if tau < TWIST_HORIZON else TWIST_HORIZON
        dw0, db = self.tw_rate, self.tw_slope
        dth = self._twist_angle(t)
        T_o = self.k_o * dth + self.b_o * (dw0 + db * ts)
        kind = self.mode_kind
        if kind == MODE_CLUTCH1:
            T_c1, T_c2 = T_c, 0.0
        elif kind == MODE_CLUTCH2:
            T_c1, T_c2 = 0.0, T_c
        elif kind == MODE_SPLIT:
            T_c1, T_c2 = split_pair(T_c, T_o, self.mode_ia, self.mode_ib, self.i_f, self._J_o_now,
                                    self.b_oo)   # eqs. (16)-(17) + J_o
            lo, hi = (0.0, T_c) if T_c >= 0.0 else (T_c, 0.0)
            T_c1 = lo if T_c1 < lo else (hi if T_c1 > hi else T_c1)
            self.T_c1_eq = T_c1     # (eqs. 16-17's, clipped: the split's validity, ok_s)
            if self.fric_split:     # the TCU's command as a second source (issue 13: _split_prior)
                T_c1 = self._split_prior(t, T_c, T_c1, T_o)
                T_c1 = lo if T_c1 < lo else (hi if T_c1 > hi else T_c1)
            T_c2 = T_c - T_c1
        else:
            T_c1 = T_c2 = 0.0
        self.T_c, self.T_c1, self.T_c2, self.T_o = T_c, T_c1, T_c2, T_o
        self.omega_t_hat = uio.omega_t_hat + (t - self.t_uio) * g_t
        self.omega_o_hat = self.a_o + self.b_oo * ts
        self.omega_w_hat = self.a_w + self.b_ww * ts
        self.ok = self.mode_ok or not self.has_gears

    def _split_sigma(self) -> float:
        """1-sigma (N m) of either clutch's torque from eqs. (16)-(17) over the shift's pair at this step
        (split.split_sigma: T_c's and u's errors through split.condition). Errors common to T_c and T_o cancel:
        the twist loop made T_o agree with i_f i T_c where it last closed (T_c_cl, u_cl; an error common to both
        moves only the clutch that carried T_c then, not the split between them), so of the converter map's
        relative error s_rel = sig_t/|T_t| only its share of T_c's change since then is left, of the shaft
        stiffness's (stiffness_tolerance) only u's change since then (T_o integrated open loop), and the loop's
        own residual there (res_o, the disagreement it had not yet removed). T_c_hat and T_o_hat lag the truth
        by different amounts (sensor latencies, the UIO's poles): a timing difference dtau puts dtau dT_c/dt onto
        T_c's side (the lag common to both only delays each clutch's torque); dtau's 1-sigma is
        split_timing_uncertainty:

            e_c^2 = (s_rel (T_c - T_c_cl))^2 + (dtau dT_c/dt)^2,   e_u^2 = (s_k (u - u_cl))^2 + (res_o/i_f)^2
        """
        a = self.T_t if self.T_t >= 0.0 else -self.T_t
        s_rel = self.sig_t / a if a > 1.0 else self.tol_map
        x = s_rel * (self.T_c - self.T_c_cl)
        y = self.split_tau * self.rate_c
        u = (self.T_o + self._J_o_now * self.b_oo) / self.i_f
        z = self.stiff_tol * (u - self.u_cl)
        r = self.res_o / self.i_f
        return split_sigma(self.pair_ia, self.pair_ib, sqrt(x * x + y * y), sqrt(z * z + r * r))

    def _claim(self, scale: float) -> float:
        """What a valid estimate of that scale claims of its error: claim_fraction x scale, at least claim_floor."""
        c = self.claim_frac * scale
        return c if c > self.claim_floor else self.claim_floor

    def _validity(self, meas: Measurements) -> None:
        """ok_c / ok_o / ok_s of the current step: the observer's own convergence, and no input it leans on
        overdue (Measurements.late: well before the core's timeout); the split's constraint (ok_s)."""
        g = GAP_FACTOR
        late_o, late_w = meas.late(OMEGA_OUT), meas.late(self.wheel_a)
        late_t, late_e = meas.late(OMEGA_T), meas.late(OMEGA_E)
        # a gap (late by GAP_FACTOR > LATE_FACTOR intervals) is late first: late_by(g) only where late
        if ((late_o and meas.late_by(OMEGA_OUT, g)) or (late_w and meas.late_by(self.wheel_a, g))
                or (late_t and meas.late_by(OMEGA_T, g)) or (late_e and meas.late_by(OMEGA_E, g))):
            self.need_ref = True
        self.ok_o = (self.ok_o_state and not self.need_ref and meas.t - self.t_closed <= self.open_max
                     and not late_o and not late_w and not meas.late(self.wheel_b))
        # ... and the eq. (21) reference's own uncertainty (sig_ref: T_c's converter-map sigma through the gear,
        # at the loop's bandwidth): claim_sigmas x sig_ref within the claim of T_o's scale (its largest |T_o|
        # claimed so far), at least claim_floor
        if self.ok_o and self.claim_sigmas > 0.0:
            a = self.T_o if self.T_o >= 0.0 else -self.T_o
            if a > self.peak_o:
                self.peak_o = a
            self.ok_o = self.claim_sigmas * self.sig_ref <= self._claim(self.peak_o)
        # the clutch frame: T_c once the UIO has corrected a few times since (re)start or a turbine gap;
        # in a split, T_c1/T_c2 lean on T_o too
        self.ok_c = (self.n_uio >= self.n_uio_min and not late_t and not late_e
                     and (self.mode_kind != MODE_SPLIT or self.ok_o or not self.has_out))
        # ... and the converter map's own uncertainty at this operating point (ok_m): claim_sigmas x sig_t
        # within the claim of T_c's scale (the largest |T_c| since the UIO converged), at least claim_floor
        if self.ok_c and self.claim_sigmas > 0.0:
            a = self.T_c if self.T_c >= 0.0 else -self.T_c
            if a > self.peak_c:
                self.peak_c = a
            self.ok_m = self.claim_sigmas * self.sig_t <= self._claim(self.peak_c)
            self.ok_c = self.ok_m
        # the split (ok_s, on top of ok_c): in a torque phase both clutches carry torque of T_c's sign, each
        # within [0, T_c] (_output clips eqs. 16-17 to it). A solution outside by more than the claim means
        # that T_c and T_o disagree by more than that through the split's equations (a residual of the
        # structure, which moves both clutches by the same amount: the smaller clutch's claim applies); the
        # split is not claimed while it lasts
        # ... and in a shift (a torque phase, or one pending with the current gear's clutch carrying T_c) the
        # split's own 1-sigma (_split_sigma) times claim_sigmas within the claim of the clutches' scale: the
        # smaller clutch's, at least |T_c| (each clutch of the pair carries all of T_c before or after the shift)
        # With one clutch carrying all of T_c its torque is T_c's and as uncertain (sig_t), but claimed against
        # that clutch's own scale (the largest torque claimed of it, taken from T_c's own claim: a clutch idle so
        # far has no scale yet)
        self.ok_s = True
        self.sig_s = 0.0
        kind = self.mode_kind
        a = self.T_c if self.T_c >= 0.0 else -self.T_c
        if self.ok_c and kind == MODE_CLUTCH1 and a > self.peak_1:
            self.peak_1 = a
        elif self.ok_c and kind == MODE_CLUTCH2 and a > self.peak_2:
            self.peak_2 = a
        if kind == MODE_SPLIT:
            sc = self.peak_1 if self.peak_1 < self.peak_2 else self.peak_2
            u1, u2 = split_pair(self.T_c, self.T_o, self.mode_ia, self.mode_ib, self.i_f, self._J_o_now,
                                self.b_oo)
            self.ok_s = abs(u1 - self.T_c1_eq) <= self._claim(sc)    # (eqs. 16-17's own, before _split_prior)
            claim = self._claim(sc if sc > a else a)
        elif self.pending:          # claimed: the on-coming clutch carries nothing, on its own scale
            claim = self._claim(self.peak_2 if kind == MODE_CLUTCH1 else self.peak_1)
        elif kind == MODE_CLUTCH1 or kind == MODE_CLUTCH2:
            claim = self._claim(self.peak_1 if kind == MODE_CLUTCH1 else self.peak_2)
        else:
            claim = 0.0
        if self.claim_sigmas > 0.0 and kind != MODE_UNKNOWN:
            if kind == MODE_SPLIT or self.pending:
                self.sig_s = self._split_sigma()
            else:
                self.sig_s = self.sig_t
            self.ok_s = self.ok_s and self.claim_sigmas * self.sig_s <= claim
        # the load torque (ok_L, on top of ok_o): T_L = T_o - J_v domega_w (eq. 22) with J_v = m r_w^2 of the
        # calibration's mass; the car's may differ by load_mass_tolerance, so the inertia term's share of
        # T_L is uncertain by that much: T_L is claimed only while that stays within the claim of its scale
        # (the largest |T_L| with T_o converged so far), at least claim_floor
        a = self.T_L if self.T_L >= 0.0 else -self.T_L
        if self.ok_o and a > self.peak_L:
            self.peak_L = a
        a = self.a_L if self.a_L >= 0.0 else -self.a_L
        self.ok_L = self.ok_o and self.load_mass_tol * self.J_v * a <= self._claim(self.peak_L)
        if self.ok_c and self.ok_s:     # the scale of each clutch: the largest torque claimed of it so far
            a = abs(self.T_c1)
            if a > self.peak_1:
                self.peak_1 = a
            a = abs(self.T_c2)
            if a > self.peak_2:
                self.peak_2 = a

    def step(self, meas: Measurements, dt: float) -> None:
        if meas.n_new:
            self._events(meas)
        if not self.init:
            self.clear_output()
            return
        self._output(meas.t)
        self._validity(meas)

    def coast(self, meas: Measurements, dt: float, n: int) -> None:
        """n steps without samples: the state does not change between events, only the closed-form
        outputs of the last step are computed."""
        meas.k = meas.k + n
        meas.t = meas.t0 + meas.k * meas.dt
        if not self.init:
            self.clear_output()
            return
        self._output(meas.t)
        self._validity(meas)
