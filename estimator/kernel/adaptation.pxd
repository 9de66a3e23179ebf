cimport cython
from libc.math cimport exp, log, sqrt

cdef double LEARNT_SHARE, OFFSET_PRIOR, FILTER_SETTLE, REPORT_SHARE, SKEW_LIMIT, SKEW_SIGMA
cdef double CLAIM_MASS, CLAIM_GRADE, CLAIM_KAPPA, CLAIM_GAIN, CLAIM_BIAS, CLAIM_WHEEL, CLAIM_Z, CLAIM_FRICTION
cdef double TO_LEVEL_SIGMA, RADIUS_SIGMA, ACCEL_GRADE_SIGMA, ROLLING_SIGMA, KAPPA_SHAPE_SIGMA
cdef int SPREAD_N, N_PARAMS

cdef class ScalarKF:
    cdef public int m
    cdef public list x0, p0, q, lo, hi, x, P, ph
    cdef public long long n_upd
    @cython.locals(i=int, j=int)
    cpdef void reset(self)
    @cython.locals(j=int)
    cpdef void restart(self, int i, double value, double var)
    @cython.locals(i=int, p=double)
    cpdef void walk(self, double h)
    cpdef double sigma(self, int i)
    @cython.locals(m=int, P=list, x=list, ph=list, j=int, k=int, s=double, e=double, v=double, pj=double)
    cpdef double update5(self, int i0, double h0, int i1, double h1, int i2, double h2, int i3, double h3,
                         int i4, double h4, double y, double r)

cdef class ConverterScales:
    cdef public list nodes
    cdef public int n, i
    cdef public double sigma0, sigma_beta, w, th_ol, omega_int, t_last, rho, var_rho, var_rho_ref, drive_level, drive_info
    cdef public ScalarKF kf
    cdef public bint offset_known
    cpdef void reset(self)
    cpdef void restart(self)
    cpdef double beta(self)
    cpdef double skew(self)
    @cython.locals(nd=list, n=int, i=int)
    cpdef void segment(self, double sr)
    @cython.locals(x=list)
    cpdef double scale(self, double sr)
    cpdef double kappa(self, double sr)
    @cython.locals(kf=ScalarKF, num=double, den=double, p0=double, sw=double, swx=double, j=int, p=double,
                   w=double, v=double, sd=double, sdx=double)
    cpdef void level(self, double gamma, double var_gamma, double s_gain, double s_map, double s_stiff)
    cpdef double sigma_at(self, double sr)
    @cython.locals(kf=ScalarKF, n=int, k=double, s=double, h=double, x=list)
    cpdef void update(self, double t, double sr, double u, double y, double r, double k_o, double omega_w)

cdef class EngineTorqueBias:
    cdef public double sigma_gain, sigma_bias, t_last, T_p_mean
    cdef public ScalarKF kf
    cpdef void reset(self)
    @cython.locals(kf=ScalarKF, h=double)
    cpdef void update(self, double t, double T_p, double y, double r)
    cpdef double corrected(self, double T_ecu)

cdef class ClutchFriction:
    cdef public double sigma0, tau, r_abs, r_rel, min_torque, settle, u1, u2, t_u, t_in, t_last
    cdef public list info, sys
    cdef public ScalarKF kf
    cpdef void reset(self)
    cpdef void restart(self)
    @cython.locals(k=double)
    cpdef void command(self, double t, double c1, double c2)
    @cython.locals(kf=ScalarKF, h1=double, h2=double, h=double, r=double, i1=double, i2=double)
    cpdef bint observe(self, double t, double T_c, double s1, double s2, double rel_var)
    cpdef double scale(self, int k)
    @cython.locals(P=double, c=double)
    cpdef double sigma(self, int k)

cdef class RoadLoad:
    cdef public double m0, f_r, w_grade, sigma_m, sigma_s, t_last, grade_ax, t_ax, w_filter, interval, y_f, v_f, t_f, t_start
    cdef public double var_grade
    cdef public ScalarKF kf
    cpdef void reset(self)
    cpdef void restart(self)
    @cython.locals(kf=ScalarKF, h=double, k=double, a_f=double)
    cpdef void observe(self, double t, double y, double v, double r_w, double g, double r)
    @cython.locals(k=double, k2=double)
    cpdef void update_accel(self, double h, double a_x, double a_w, double g)
    cpdef double mass(self)
    cpdef double slope(self)
    cpdef double grade(self, bint have_accel)
    @cython.locals(s_s=double, v_r=double, g_r=double, v_a=double)
    cpdef double grade_fused(self, bint have_accel)
    @cython.locals(s_s=double, v_r=double, v_a=double)
    cpdef double var_grade_claim(self, bint have_accel, double c)
    cpdef double sigma_mass(self)
    @cython.locals(m=double, p=double, P=list, v=double)
    cpdef double sigma_slope(self)

cdef class ParameterEstimates:
    cdef public double m_nominal, f_r, mass, grade, kappa, gain, bias, wheel_scale
    cdef public double sigma_mass, sigma_grade, sigma_kappa, sigma_gain, sigma_bias, sigma_wheel
    cdef public double friction1, friction2, sigma_f1, sigma_f2
    cdef public bint mass_ok, grade_ok, kappa_ok, gain_ok, bias_ok, wheel_ok, f1_ok, f2_ok
    cdef public list spread, mean, n_pe
    cdef public long long n_rep
    cpdef void clear(self)
    @cython.locals(a=double, d=double)
    cpdef double _spread(self, int k, double v)
    cpdef bint _excited(self, int k, bint learnt, int n)
    @cython.locals(conv=ConverterScales, ecu=EngineTorqueBias, road=RoadLoad, rs=double, z=double,
                   ekf=ScalarKF, ckf=ScalarKF, have_ax=bint, v=double, gam=double, s0=double, d=double,
                   m=double, sm=double, sb=double, c=double, sw=double, fr=ClutchFriction, fkf=ScalarKF,
                   sf=double)
    cpdef void update_from(self, object observer)
