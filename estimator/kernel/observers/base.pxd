cimport cython

cdef double LATE_FACTOR
cdef int RELEARN_AFTER
from estimator.kernel._contract cimport *

cdef class Measurements:
    cdef public double t, t0, dt, timeout
    cdef public long long k
    cdef public int n_new
    cdef double value[N_MEAS]
    cdef double stamp[N_MEAS]
    cdef bint valid[N_MEAS]
    cdef bint is_new[N_MEAS]
    cdef double h_avg[N_MEAS]
    cdef int n_odd[N_MEAS]
    cdef bint absent[N_MEAS]
    cdef int new[4 * N_MEAS]
    cpdef void add_new(self, int i)
    @cython.locals(h=double, a=double)
    cpdef void note_interval(self, int i, double ts)
    @cython.locals(a=double, lim=double)
    cpdef bint late(self, int i, double factor=*)
    cpdef bint late_by(self, int i, double factor)
    @cython.locals(j=int)
    cpdef void clear_new(self)
    cpdef bint fresh(self, int i, double timeout)
    cpdef double get(self, str name)
    cpdef bint is_valid(self, str name)

cdef class Observer:
    cdef public tuple required
    cdef public double settle_time
    cdef public double T_c, T_c1, T_c2, T_o, T_L, omega_t_hat, omega_o_hat, omega_w_hat
    cdef public bint ok, ok_c, ok_o, ok_s, ok_L, has_out, has_gears
    cpdef void clear_output(self)
    cpdef void reset(self)
    cpdef void step(self, Measurements meas, double dt)
    @cython.locals(k0=cython.longlong, j=cython.longlong)
    cpdef void coast(self, Measurements meas, double dt, long long n)
