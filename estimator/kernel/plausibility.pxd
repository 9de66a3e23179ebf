# Types of estimator/kernel/plausibility.py for the Cython build (declarations only).
cimport cython
from libc.math cimport fabs
from estimator.kernel._contract cimport *

cdef double RATE_SLACK, DUE_MARGIN, INF
cdef int X_LOCK, X_RATIO, X_WHEELS, B_LOCK, B_RATIO, B_WHEELS, B_ALL, M_OTHER, M_GEAR, M_SPEED
cdef int X_QUIET, X_FAILING, X_FLAGGED

cdef class Plausibility:
    cdef public bint on
    cdef public double stale, frozen_time, debounce, lock_settle, lock_min_speed, lock_tol
    cdef public double ratio_min_speed, ratio_tol, wheel_min_speed, wheel_tol, i_f, r_w, gear_t
    cdef public double x_due, x_t
    cdef public long long n_events
    cdef public str last_text
    cdef public int n_new, n_gears, wheel_a, wheel_b, mapped_mask, dirty
    cdef double rate_max[N_MEAS]
    cdef double move[N_MEAS]
    cdef double still[N_MEAS]
    cdef int partner[N_MEAS]
    cdef int kind[N_MEAS]
    cdef int dep[N_MEAS]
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
    cdef long long kind_total[N_PLAUS]
    cdef int newly[3 * N_CROSS]
    cdef double x_fail_t[N_CROSS]
    cdef int x_state[N_CROSS]
    cdef int x_inv[3 * N_CROSS]
    cdef int x_n_inv[N_CROSS]
    cdef long long x_counts[N_CROSS]
    cdef double ratios[17]

    cpdef void restart(self)
    cpdef void not_available(self, int i, double t)
    @cython.locals(kind=int, fresh=bint, p=int, last=double, dt=double, rate=double, frozen=bint,
                   val=cython.p_double, vt=cython.p_double)
    cpdef int sample(self, int i, double t, double v) except? -2     # (-1, plausible: no error check)
    cpdef bint implausible(self, int i)
    @cython.locals(d=int, full=bint, n=int, g=int, shaft=int, r=int, u_out=bint, a=int, b=int, expect=double,
                   v_out=double, v_w=double, top=double, stale=double, good=cython.p_bint,
                   vt=cython.p_double, val=cython.p_double)
    cpdef int cross(self, double t)
    @cython.locals(st=int, j=int, m=int)
    cdef int _verdict(self, int c, int r, double t, int n, int a, int b, int m3) except? -1
    cdef void _due_by(self, double x)
    @cython.locals(due=double, stale=double, i=int, c=int)
    cdef void _set_due(self, double t)
    cdef void _count(self, int i, int kind)
    cpdef long long total(self, int kind)
