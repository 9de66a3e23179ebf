cimport cython
from estimator.kernel._contract cimport *

cdef class ConverterMap:
    cdef double sr[MAX_NODES]
    cdef double tr[MAX_NODES]
    cdef double cap[MAX_NODES]
    cdef public int n
    cdef public double scale, omega_min, T_p, T_t, TR, SR, dT_p
    @cython.locals(lo=int, hi=int, mid=int, sr=cython.p_double)
    cpdef int index(self, double s)
    @cython.locals(i=int, w=double, sr=cython.p_double)
    cdef double interp(self, double* table, double s)
    cpdef double speed_ratio(self, double omega_e, double omega_t)
    cpdef double torque_ratio(self, double s)
    @cython.locals(n_e=double)
    cpdef double pump_torque(self, double omega_e, double omega_t)
    @cython.locals(s=double, n_e=double, i=int, w=double, sr=cython.p_double, cap=cython.p_double,
                   tr=cython.p_double)
    cpdef void point(self, double omega_e, double omega_t)
    @cython.locals(s=double, n_e=double)
    cpdef void turbine(self, double omega_e, double omega_t)
