cimport cython

cdef class ConverterMap:
    cdef public list sr, tr, cap
    cdef public int n
    cdef public double scale, omega_min, T_p, T_t, TR, SR
    @cython.locals(lo=int, hi=int, mid=int)
    cpdef int index(self, double s)
    @cython.locals(i=int, w=double)
    cpdef double interp(self, list table, double s)
    cpdef double speed_ratio(self, double omega_e, double omega_t)
    cpdef double torque_ratio(self, double s)
    @cython.locals(n_e=double)
    cpdef double pump_torque(self, double omega_e, double omega_t)
    @cython.locals(s=double, n_e=double, i=int, w=double)
    cpdef void point(self, double omega_e, double omega_t)
    @cython.locals(s=double, n_e=double)
    cpdef void turbine(self, double omega_e, double omega_t)
