cimport cython
from dbc.layout cimport round_half_even

cdef class LumpedClutchUIO:
    cdef public double J_t, omega_n, zeta, omega_t_hat, T_c_hat, k1, k2
    cdef public bint initialised
    cdef dict _cache
    cpdef void reset(self)
    cpdef void init(self, double omega_t, double T_c)
    @cython.locals(key=cython.longlong, g=tuple)
    cpdef void gains(self, double h)
    @cython.locals(k1=double, k2=double, e=double)
    cpdef double correct(self, double y, double h)
    cpdef void predict(self, double tau, double T_t)
