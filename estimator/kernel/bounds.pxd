cimport cython
from libc.math cimport exp, sqrt
from estimator.kernel._contract cimport *
from estimator.kernel.core cimport EstimatorCore

cdef class EstimateBounds:
    cdef public double s0_c, rel_c, lag_c, rel_k, lag_k, rel_split, s0_o, rel_o, lag_o, s0_L, rel_L, lag_L, rate_decay
    cdef public double k_o, b_o
    cdef public int n_gears
    cdef public bint kalman, has_last
    cdef public double t_last, x_c, x_c1, x_c2, x_o, x_L, r_c, r_c1, r_c2, r_o, r_L
    cdef public double sigma_c, sigma_c1, sigma_c2, sigma_o, sigma_L

    cpdef void reset(self)
    @cython.locals(v=cython.p_double)
    cpdef void update_from(self, EstimatorCore core, bint valid)
    @cython.locals(d=double)
    cdef double _env(self, double r, double x, double x_last, double h, double a)
    @cython.locals(h=double, a=double, n=int, shifting=bint, s0c2=double, split2=double)
    cpdef void update(self, double t, bint valid, double T_c, double T_c1, double T_c2, double T_o, double T_L,
                      double g_a, double g_t, object observer)
    @cython.locals(p11=double, p22=double, p12=double, s0c2=double, k=double, b=double, v=double)
    cdef void _kalman(self, object observer, double split2)
