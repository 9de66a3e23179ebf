cimport cython
from estimator.kernel._contract cimport *
from .base cimport Measurements, Observer
from .common cimport RoadLoad
from .smo cimport OutputShaftSMO
from .turbine cimport ConverterMap
from .uio cimport LumpedClutchUIO
from .split cimport active_pair, split_pair

cdef class PaperObserver(Observer):
    cdef public double i_f, r_w, J_v
    cdef public int wheel_a, wheel_b, n_gears
    cdef public ConverterMap tc
    cdef public LumpedClutchUIO uio
    cdef public OutputShaftSMO smo
    cdef public RoadLoad load
    cdef public list ratios
    cdef public double settle_c, settle_o, t_ok_c, t_ok_o
    cdef public bint late_c, late_o
    @cython.locals(w_e=double, w_t=double, w_o=double, w_w=double, T_t=double, uio=LumpedClutchUIO,
                   smo=OutputShaftSMO, T_c=double, T_L=double, T_o=double, out_w_o=double, out_w_w=double,
                   T_c1=double, T_c2=double, ok=bint, g1=int, g2=int, t=double,
                   late_c=bint, late_o=bint, out=bint)
    cpdef void step(self, Measurements meas, double dt)
