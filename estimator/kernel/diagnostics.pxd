cimport cython
from libc.math cimport exp
from estimator.kernel._contract cimport *
from estimator.kernel.core cimport EstimatorCore

cdef class ClutchDiagnostics:
    cdef public int n_gears
    cdef public double slip_min, max_gap, p_end, end_hold, max_event, C_th, tau_th, theta_ref, thermal_settle
    cdef public bint has_last, last_ok, in_shift, ev_ok, last_shift_ok, has_shift
    cdef public double t_last, P1, P2, E1_total, E2_total, theta1, theta2, t_observed, t_open, t_quiet
    cdef public double E1, E2, last_E1, last_E2, last_dur
    cdef public long long shift_count, gaps

    cpdef void reset(self)
    @cython.locals(v=cython.p_double)
    cpdef void update_from(self, EstimatorCore core, bint valid)
    @cython.locals(p=double)
    cpdef double power(self, double T, double slip)
    @cython.locals(ok=bint, P1=double, P2=double, h=double, observed=bint, m1=double, m2=double, e1=double,
                   e2=double, a=double, r=double, n=int, shifting=bint, engaged=bint, P_on=double)
    cpdef void update(self, double t, bint valid, double T_c1, double T_c2, double slip1, double slip2,
                      double g_a, double g_t)
    cdef void _close(self, double t)
    cpdef bint thermal_valid(self)
    cpdef double load1(self)
    cpdef double load2(self)
