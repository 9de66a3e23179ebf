cimport cython
from estimator.kernel._contract cimport *

cdef class Measurements:
    cdef public double t, t0, dt
    cdef public long long k
    cdef public int n_new
    cdef double value[N_MEAS]
    cdef double stamp[N_MEAS]
    cdef bint valid[N_MEAS]
    cdef bint is_new[N_MEAS]
    cdef int new[4 * N_MEAS]
    cpdef void add_new(self, int i)
    @cython.locals(j=int)
    cpdef void clear_new(self)
    cpdef bint fresh(self, int i, double timeout)
    cpdef double get(self, str name)
    cpdef bint is_valid(self, str name)

cdef class Observer:
    cdef public tuple required
    cdef public double settle_time
    cdef public double T_c, T_c1, T_c2, T_o, T_L, omega_t_hat, omega_o_hat, omega_w_hat
    cdef public bint ok, has_out, has_gears
    cpdef void clear_output(self)
    cpdef void reset(self)
    cpdef void step(self, Measurements meas, double dt)
    @cython.locals(k0=cython.longlong, j=cython.longlong)
    cpdef void coast(self, Measurements meas, double dt, long long n)
