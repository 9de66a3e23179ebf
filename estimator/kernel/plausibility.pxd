# Types of estimator/kernel/plausibility.py for the Cython build (declarations only).
cimport cython
from libc.math cimport fabs
from estimator.kernel._contract cimport *

cdef double RATE_SLACK
cdef int X_LOCK, X_RATIO, X_WHEELS

cdef class Plausibility:
    cdef public bint on
    cdef public double stale, frozen_time, debounce, lock_settle, lock_min_speed, lock_tol
    cdef public double ratio_min_speed, ratio_tol, wheel_min_speed, wheel_tol, i_f, r_w, gear_t
    cdef public long long n_events
    cdef public str last_text
    cdef public int n_new, n_gears, wheel_a, wheel_b, mapped_mask
    cdef double rate_max[N_MEAS]
    cdef double move[N_MEAS]
    cdef double still[N_MEAS]
    cdef int partner[N_MEAS]
    cdef double val[N_MEAS]
    cdef double vt[N_MEAS]
    cdef double same_t[N_MEAS]
    cdef double ref0[N_MEAS]
    cdef bint has[N_MEAS]
    cdef bint has_ref0[N_MEAS]
    cdef bint frozen[N_MEAS]
    cdef bint good[N_MEAS]
    cdef bint na[N_MEAS]
    cdef int incons[N_MEAS]
    cdef long long counts[N_MEAS * N_PLAUS]
    cdef int newly[3 * N_CROSS]
    cdef double x_fail_t[N_CROSS]
    cdef bint x_failing[N_CROSS]
    cdef bint x_flag[N_CROSS]
    cdef int x_inv[3 * N_CROSS]
    cdef int x_n_inv[N_CROSS]
    cdef long long x_counts[N_CROSS]
    cdef double ratios[17]

    cpdef void restart(self)
    cpdef void not_available(self, int i, double t)
    @cython.locals(fresh=bint, p=int, last=double, t_last=double, rate=double, frozen=bint, ref=bint)
    cpdef int sample(self, int i, double t, double v) except? -2     # (-1, plausible: no error check)
    cpdef bint implausible(self, int i)
    @cython.locals(n=int, c=int, r=int, j=int, m=int, g=int, u_out=bint)
    cpdef int cross(self, double t)
    cdef bint _usable(self, int i, double t)
    @cython.locals(g=int)
    cdef int _steady_gear(self, double t)
    @cython.locals(a=int, b=int, v_out=double, v_w=double, top=double, shaft=int, expect=double)
    cdef int _check(self, int c, double t, int g, bint u_out) except? -2     # (-1: does not apply)
    cdef void _involve(self, int c, int a, int b, int d)
    cdef void _count(self, int i, int kind)
    @cython.locals(n=cython.longlong, c=int, i=int)
    cpdef long long total(self, int kind)
