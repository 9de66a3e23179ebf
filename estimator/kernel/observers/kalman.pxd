cimport cython
from estimator.kernel._contract cimport *
from .base cimport Measurements, Observer
from .turbine cimport ConverterMap

cdef class KalmanObserver(Observer):
    cdef public object cal, tuning, x, P, P_out, _cache
    cdef public double nis_c, nis_o, dt, i_f, J_e, J_t, J_v, k_o, b_o, r_w, m_v, c_roll, c_aero
    cdef public dict _nz, innovations
    cdef public list ratios
    cdef public tuple wheels
    cdef public ConverterMap conv
    cdef public bint initialised, record_innovations, pin_dp, cons_c, cons_o
    cpdef void reset(self)
    @cython.locals(v=cython.p_double)
    cdef bint _init(self, Measurements meas)
    cpdef object _wheel_speed(self, Measurements meas)
    cpdef tuple gear_state(self, Measurements meas)
    @cython.locals(v=cython.p_double)
    cpdef void step(self, Measurements meas, double dt)
