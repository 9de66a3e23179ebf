cimport cython
from libc.math cimport sqrt

@cython.locals(T_in=double, d=double)
cpdef tuple split_pair(double T_c, double T_o, double i_a, double i_b, double i_f, double J_o=*, double domega_o=*)
@cython.locals(g=int, tg=int)
cpdef object active_pair(double gear_actual, double gear_target, int n_gears)
@cython.locals(d=double, a=double, b=double, c_c=double, x=double, y=double)
cpdef double split_sigma(double i_a, double i_b, double e_c, double e_u)
