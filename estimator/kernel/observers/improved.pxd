cimport cython
from libc.math cimport exp, sqrt
from estimator.kernel._contract cimport *
from estimator.kernel.adaptation cimport (LEARNT_SHARE, SKEW_SIGMA, ClutchFriction, ConverterScales, EngineTorqueBias,
                                         RoadLoad, ScalarKF)
from .base cimport Measurements, Observer
from .split cimport split_pair, split_sigma
from .turbine cimport ConverterMap
from .uio cimport LumpedClutchUIO

cdef double TWIST_HORIZON, GAP_FACTOR, BETA_PRIOR_TIME, RESEED_FACTOR, G, GAP_PERIODS
cdef int TOUCH_TRACK, TOUCH_WHEEL, TOUCH_OUT, TOUCH_TURB, TOUCH_MODE, RELEVANT, TR_WHEEL, N_TRACKS
cdef int MODE_UNKNOWN, MODE_CLUTCH1, MODE_CLUTCH2, MODE_SPLIT
cdef double SPLIT_RATE_TAU

cdef class Track:
    cdef public double alpha, delay, h_min, ts, y, slope, ts0, y0, tb, yb, g1, raw, raw0, period, k_tot, scatter
    cdef public long long n, n_far
    @cython.locals(P=double, d=double, k=double, pred=double, e=double, a=double, t=double)
    cdef double _time(self, double st)
    cdef double _restart(self, double st)
    @cython.locals(s=double, h=double, ts=double)
    cpdef void add(self, double st, double y)
    cpdef double at(self, double t)

cdef class ImprovedObserver(Observer):
    cdef public list ratios, J_o, tr, sr_c, kappa_ecu_cn
    cdef public int n_gears, wheel_a, wheel_b, mode_kind
    cdef public double i_f, r_w, k_o, b_o, J_e, J_t, J_v
    cdef int touch[N_MEAS]
    cdef public ConverterMap tc
    cdef public LumpedClutchUIO uio
    cdef public double w_c, z_c, w_L, e_clip, w_beta, w_low, w_low_loop, slip_lock, beta_max, ecu_rate
    cdef public double kappa_lim, sr_max_ecu, w_ecu, w_ecu_c, ecu_rate_coast, kappa_lim_c, coast_iw2
    cdef public double d_pt, d_w, slope_alpha_pt, slope_alpha_w, settle_uio, h_min, g_stamp
    cdef public int track_mask
    cdef public bint freeze_in_shift, use_ecu, init, low, shifting, mode_ok
    cdef public Track tr_e, tr_t, tr_s1, tr_s2, tr_o, tr_w
    cdef public double t_uio, T_t, t_a, dth, a_o, b_oo, a_w, b_ww, beta, drift, tw_rate, tw_slope
    cdef public double _t_beta_last, kappa, kappa_ecu, kappa_c, kappa_ecu_c, mode_ia, mode_ib, _J_o_now
    cdef public double _t_ref_last, _t_L_last
    cdef public double b_sxx, b_sxy, t_L, res_mag, settle_o, t_init, res_abs, res_rel, w_res, open_max, beta_settle, t_beta, res_o, res_lim, t_closed
    cdef public int n_uio_min
    cdef public double claim_frac, claim_floor, peak_1, peak_2, load_mass_tol, peak_L, a_L
    cdef public double claim_sigmas, tol_map, tol_map_c, peak_c, peak_o, sig_t, sig_p, sig_ref
    cdef public bint ok_m, pending
    cdef public double split_tau, stiff_tol, pair_ia, pair_ib, rate_c, T_c_cl, u_cl, sig_s
    cdef public list prior_cn
    cdef public long long n_uio, n_reseed
    cdef public bint ok_o_state, need_ref
    # adaptation (issue 13)
    cdef public bint adapt_on, adapt_kappa
    cdef public ConverterScales conv
    cdef public EngineTorqueBias ecu_ad
    cdef public double ad_interval, ad_r_abs, ad_r_rel, ad_ecu_accel, ad_ecu_r, ad_s_gain, ad_s_map, ad_s_stiff
    cdef public RoadLoad road
    # engine-side balance fused with the map (_fused_pump)
    cdef public bint fusion, fusion_c
    cdef public double s_map, s_map_c, s_gain, s_bias, s_inertia, ecu_lag, s_lag, s_sr, s_time, fuse_rate
    cdef public double a_lag, d_p, w_fuse, q_ecu
    cdef public long long n_fuse
    @cython.locals(je=double, a=double, g=double, e_sr=double, vm=double, dl=double, ve=double, w=double,
                   vc=double, vj=double, den=double, c=double)
    cdef double _fused_pump(self, double T_p_map, double acc_e, double T_ecu, double h, double s_m, double dsr,
                            double r, double k)
    @cython.locals(lc=double, r=double, kn=list, pn=list, iw2=double, j=int, d=double, phi=double)
    cdef void _learn_coast(self, double sr, double T_p_map, double T_p_ecu, double g)
    cdef public double J_w, c_aero, rl_r_abs, rl_r_rel, rl_brake
    cdef public ClutchFriction fric
    cdef public double fric_slip
    cdef public bint fric_on, fric_split, fric_split_cal
    cdef public double T_c1_eq
    @cython.locals(fr=ClutchFriction, w_t=double, s1=double, s2=double, lim=double, u=double, x=double, sc=double,
                   r=double, v_cmd=double, d=double, e_o=double, e_c=double, v_split=double)
    cdef double _split_prior(self, double t, double T_c, double T_c1, double T_o)
    @cython.locals(fr=ClutchFriction, v=cython.p_double, w_t=double, s1=double, s2=double, lim=double, T_c=double,
                   a=double, rel=double)
    cdef void _adapt_clutch(self, Measurements meas, double t)
    @cython.locals(v=cython.p_double, road=RoadLoad, pb=double, a=double, vv=double, y=double, r=double, ax=double)
    cdef void _adapt_road(self, Measurements meas, double t, double h)
    @cython.locals(tau=double, ts=double, W=double, conv=ConverterScales)
    cdef void _open_twist(self, double t, double d_th)
    @cython.locals(conv=ConverterScales, tt=Track, te=Track, j=int, sr=double, i=double, u=double, y=double,
                   r=double, T_ecu=double, ekf=ScalarKF)
    cdef void _adapt(self, Measurements meas, double t)

    @cython.locals(ga=double, gt=double, n=int, g_a=int, g_t=int, w_t=double, slip1=double, slip2=double,
                   c_off=int, c_on=int, i=list, lock=double, sgn_c=double, s_off=double, s_on=double,
                   off_can=bint, on_can=bint, g1=int, g2=int)
    cdef void _set_mode(self, double* v)
    @cython.locals(g=double, gi=int)
    cdef double _J_o_of(self, double* v)
    cdef void _set_twist_rate(self)
    @cython.locals(tau=double, ts=double, r=double)
    cdef double _twist_angle(self, double t)
    @cython.locals(lim=double, a=double, g=double, big=double)
    cdef bint _validity_o(self, double e, double T_ref, double h, double t)
    @cython.locals(v=cython.p_double, st=cython.p_double, t=double, mask=int, j=int, i=int, c=int,
                   w_new=int, o_new=int, t_new=int, a=int, b=int, to=Track, tw=Track, tt=Track,
                   inv_fd=double, scale=double, ts=double, h=double, carrier=bint, r=double, bm=double,
                   x=double, lam=double, T_in=double, T_ref=double, T_o=double, e=double, lim=double,
                   target=double, h_t=double, g=double, g2=double, d_th=double, tk=Track, tc0=double)
    cdef void _events(self, Measurements meas)
    @cython.locals(j=int, tk=Track)
    cdef bint _all_tracked(self)
    @cython.locals(te=Track, tt=Track, w_e=double, w_t=double, T_p_map=double, TR=double, sr=double,
                   coast=bint, fuse=bint, adapted=bint, T_ecu=double, T_p_ecu=double, lim=double, lc=double, r=double, kn=list, pn=list, T_p=double, s_e=double, s_t=double, dsr=double, s_m=double, k=double, s_k=double,
                   g=double, iw2=double, j=int, d=double, phi=double, i=int, w=double)
    cdef double _turbine_torque(self, double t, double* v, double h)
    @cython.locals(te=Track, tt=Track, dsr=double, e_sr=double, a=double, b=double, s=double)
    cdef void _map_sigma(self, double T_p, double TR, double s_rel, double k, double dsr)
    @cython.locals(n=list, m=int, i=int)
    cdef double _coast_scale(self, double sr)
    cdef tuple _coast_node(self, double sr)
    @cython.locals(v=cython.p_double, t=double, tt=Track, to=Track, tw=Track, kind=int, T_in=double, w0=double)
    cdef void _initialise(self, Measurements meas)
    @cython.locals(uio=LumpedClutchUIO, T_c=double, g_t=double, tau=double, ts=double, dw0=double, db=double,
                   dth=double, T_o=double, kind=int, T_c1=double, T_c2=double, lo=double, hi=double)
    cdef void _output(self, double t)
    @cython.locals(a=double, s_rel=double, x=double, y=double, u=double, z=double, r=double)
    cdef double _split_sigma(self)
    @cython.locals(c=double)
    cdef double _claim(self, double scale)
    @cython.locals(g=double, late_o=bint, late_w=bint, late_t=bint, late_e=bint, a=double, u1=double, u2=double,
                   kind=int, sc=double, claim=double)
    cdef void _validity(self, Measurements meas)
    cdef bint _ref_fresh(self, Measurements meas)
    cpdef void step(self, Measurements meas, double dt)
    cpdef void coast(self, Measurements meas, double dt, long long n)
