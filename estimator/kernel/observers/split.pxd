cimport cython

@cython.locals(T_in=double, d=double)
cpdef tuple split_pair(double T_c, double T_o, double i_a, double i_b, double i_f, double J_o=*, double domega_o=*)
@cython.locals(g=int, tg=int)
cpdef object active_pair(double gear_actual, double gear_target, int n_gears)
