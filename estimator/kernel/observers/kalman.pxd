cimport cython
from estimator.kernel._contract cimport *
from .base cimport Measurements, Observer
from .turbine cimport ConverterMap

cdef class Consistency:
    cdef public double nis, on, off
    cdef public bint cons, cons_pre, gap, failed
    cdef public int left0, left1
    cpdef void reset(self)
    cpdef void add(self, double p, int which)
    cpdef bint seen(self, int which)
    cpdef bint hold(self, bint late0, bint late1)

cdef class KalmanObserver(Observer):
    cdef public object cal, tuning, x, P, P_out, _cache
    cdef public double dt, i_f, J_e, J_t, J_v, k_o, b_o, r_w, m_v, c_roll, c_aero
    cdef public dict _nz, innovations
    cdef public list ratios
    cdef public tuple wheels
    cdef public ConverterMap conv
    cdef public Consistency con_c, con_o
    cdef public bint initialised, record_innovations, pin_dp
    cpdef void reset(self)
    @cython.locals(v=cython.p_double)
    cdef bint _init(self, Measurements meas)
    cpdef object _wheel_speed(self, Measurements meas)
    cpdef tuple gear_state(self, Measurements meas)
    @cython.locals(v=cython.p_double, late_e=bint, late_t=bint)
    cpdef void step(self, Measurements meas, double dt)
