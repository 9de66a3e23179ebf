cimport cython
from libc.math cimport sqrt

cdef class SMOGains:
    cdef public double l1, l2, l3, l4, lam, alpha, L

cdef class OutputShaftSMO:
    cdef public SMOGains g
    cdef public double J_v, k_o, b_o, omega_o_hat, omega_w_hat, T_o_hat
    cdef public bint initialised
    cpdef void reset(self)
    cpdef void init(self, double omega_o, double omega_w, double T_o)
    @cython.locals(g=SMOGains, e_o=double, e_w=double, To=double, d_o=double, s=double, d_w=double, d_T=double)
    cpdef void step(self, double omega_o, double omega_w, double T_L_hat, double dt)

cpdef double _sgn(double x)
